"""A fast decoder for the PNG files the recorder writes: 8-bit RGB, every row unfiltered.

The recorder (:func:`lasersurf.acquisition.session.encode_frame`) writes every row with PNG
filter type 0 (None): on a camera's noisy frames the other filters save 1-3 % (noise has no
neighbour to predict it from), and then the image data is the zlib stream of the raw rows, which
ISA-L's inflate decodes ~3.5x faster than the zlib that OpenCV's libpng uses
(``benchmarks/frames_bench.py``). :func:`decode_unfiltered` does only that case and gives the
pixels :func:`cv2.imdecode` gives; for anything else (other filters, interlacing, other chunks,
a bad CRC or zlib stream) it returns None and the caller decodes with OpenCV, which decodes or
refuses as before: sessions recorded with other filters read unchanged.
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
from isal import isal_zlib

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# IHDR of an 8-bit RGB (colour type 2) image, deflate compression, filter method 0, no interlace
_RGB8 = (8, 2, 0, 0, 0)


def decode_unfiltered(data: bytes) -> np.ndarray | None:
    """The BGR pixels of a PNG with only IHDR, IDAT and IEND chunks, 8-bit RGB, every row unfiltered.

    Parameters
    ----------
    data : bytes
        The PNG file.

    Returns
    -------
    (H, W, 3) uint8 or None
        BGR, as ``cv2.imdecode(data, cv2.IMREAD_UNCHANGED)`` gives it; None when the file is not of
        that kind or not intact (chunk CRC, zlib stream, its length): decode it another way.
    """
    if data[:8] != _SIGNATURE:
        return None
    view = memoryview(data)
    pos, width, height = 8, 0, 0
    idat: list[memoryview] = []
    previous = b""
    while True:
        if pos + 12 > len(data):
            return None
        length, kind = struct.unpack_from(">I4s", data, pos)
        end = pos + 12 + length
        if end > len(data) or isal_zlib.crc32(view[pos + 4 : end - 4]) != struct.unpack_from(">I", data, end - 4)[0]:
            return None
        body = view[pos + 8 : end - 4]
        if pos == 8:  # the first chunk
            if kind != b"IHDR" or length != 13:
                return None
            width, height, *fields = struct.unpack(">IIBBBBB", body)
            if tuple(fields) != _RGB8 or not width or not height:
                return None
        elif kind == b"IDAT" and previous in (b"IHDR", b"IDAT"):  # one run of IDAT chunks
            idat.append(body)
        elif kind == b"IEND" and idat:
            if end != len(data):
                return None
            break
        else:  # a palette, transparency, gamma or any other chunk: OpenCV decides what it means
            return None
        previous = kind
        pos = end
    stride = 1 + 3 * width
    inflater = isal_zlib.decompressobj()
    try:  # the first row alone first: a file with filtered rows is told (and declined) before it is inflated
        first = inflater.decompress(b"".join(idat), stride)
        if len(first) != stride or first[0] != 0:
            return None
        rest = inflater.decompress(inflater.unconsumed_tail, (height - 1) * stride + 1)
    except isal_zlib.error:  # type: ignore[misc]  # isal's stub declares the class an Exception instance
        return None
    if len(rest) != (height - 1) * stride or not inflater.eof or inflater.unused_data:
        return None
    rows = np.frombuffer(rest, np.uint8).reshape(height - 1, stride)
    if rows[:, 0].any():  # a row with a filter
        return None
    image = np.empty((height, width, 3), np.uint8)
    for target, raw in ((image[:1], np.frombuffer(first, np.uint8)[None]), (image[1:], rows)):
        if len(raw):
            cv2.cvtColor(raw[:, 1:].reshape(len(raw), width, 3), cv2.COLOR_RGB2BGR, dst=target)
    return image
