"""The fast decoder of the recorder's unfiltered PNG frames gives OpenCV's pixels, or declines."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lasersurf.acquisition.png_frames import decode_unfiltered
from lasersurf.acquisition.session import encode_frame

FUZZ = settings(max_examples=300, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])


def _opencv(data: bytes) -> np.ndarray | None:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png(width: int, height: int, rows: bytes, *, ihdr: tuple[int, ...] = (8, 2, 0, 0, 0),
         extra: bytes = b"", stream: bytes | None = None) -> bytes:
    """A PNG written by hand: IHDR, ``extra`` chunks, one IDAT of ``stream`` (default ``zlib(rows)``), IEND."""
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">II5B", width, height, *ihdr)) + extra
            + _chunk(b"IDAT", zlib.compress(rows) if stream is None else stream) + _chunk(b"IEND", b""))


@pytest.mark.parametrize("shape", [(1, 1), (6, 8), (7, 13), (480, 640), (1280, 960)])
@pytest.mark.parametrize("noise", [True, False])
def test_recorded_frames_decode_to_opencvs_pixels(shape: tuple[int, int], noise: bool) -> None:
    rng = np.random.default_rng(shape[0])
    h, w = shape
    ramp = (np.arange(h * w * 3, dtype=np.int64).reshape(h, w, 3) * 7 % 256).astype(np.uint8)
    image = (ramp.astype(np.int16) + rng.integers(-4, 5, ramp.shape)).clip(0, 255).astype(np.uint8) if noise else ramp
    png, _ = encode_frame(image)
    got = decode_unfiltered(png)
    assert got is not None, "the recorder's frames are the kind the fast decoder takes"
    assert got.dtype == np.uint8 and got.flags.c_contiguous
    assert np.array_equal(got, image) and np.array_equal(got, _opencv(png))


def test_frames_with_filtered_rows_are_left_to_opencv() -> None:
    """Sessions recorded before the recorder wrote unfiltered rows (libpng's choice per row)."""
    image = np.random.default_rng(1).integers(0, 256, (40, 30, 3), np.uint8)
    for strategy in (cv2.IMWRITE_PNG_FILTER_SUB, cv2.IMWRITE_PNG_FILTER_PAETH, cv2.IMWRITE_PNG_ALL_FILTERS):
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, strategy])
        assert ok and decode_unfiltered(buf.tobytes()) is None
    rows = b"".join(b"\x00" + image[r, :, ::-1].tobytes() for r in range(40))
    one_filtered = bytearray(rows)
    one_filtered[5 * (1 + 90)] = 1  # row 5 with the Sub filter: the rest of it decodes differently
    assert decode_unfiltered(_png(30, 40, bytes(one_filtered))) is None
    assert np.array_equal(decode_unfiltered(_png(30, 40, rows)), image)  # the same file unfiltered: taken


@pytest.mark.parametrize("case", ["grey", "rgba", "16-bit", "interlaced", "palette chunk", "text chunk",
                                  "gamma chunk", "short rows", "long rows", "after IEND", "IDAT CRC",
                                  "IHDR CRC", "adler32", "stream not ended", "bytes after the stream",
                                  "truncated", "not a PNG"])
def test_anything_else_is_declined(case: str) -> None:
    """Declined (None): the reader then asks OpenCV, which decodes it its way or refuses it."""
    w, h = 5, 4
    rows = b"".join(b"\x00" + bytes(range(r, r + 3 * w)) for r in range(h))
    good = _png(w, h, rows)
    assert decode_unfiltered(good) is not None
    unended = zlib.compressobj()
    unended_stream = unended.compress(rows) + unended.flush(zlib.Z_SYNC_FLUSH)  # every row, no final block
    data = {
        "grey": _png(w, h, rows, ihdr=(8, 0, 0, 0, 0)),
        "rgba": _png(w, h, rows, ihdr=(8, 6, 0, 0, 0)),
        "16-bit": _png(w, h, rows, ihdr=(16, 2, 0, 0, 0)),
        "interlaced": _png(w, h, rows, ihdr=(8, 2, 0, 0, 1)),
        "palette chunk": _png(w, h, rows, extra=_chunk(b"PLTE", bytes(range(9)))),
        "text chunk": _png(w, h, rows, extra=_chunk(b"tEXt", b"a\x00b")),
        "gamma chunk": _png(w, h, rows, extra=_chunk(b"gAMA", struct.pack(">I", 45455))),
        "short rows": _png(w, h, rows[:-1]),
        "long rows": _png(w, h, rows + b"\x00"),
        "after IEND": good + b"\x00",
        "IDAT CRC": good[:-13] + bytes([good[-13] ^ 1]) + good[-12:],  # the IDAT's CRC, just before IEND
        "IHDR CRC": good[:29] + bytes([good[29] ^ 1]) + good[30:],
        "adler32": _png(w, h, rows).replace(zlib.compress(rows), zlib.compress(rows)[:-1]
                                            + bytes([zlib.compress(rows)[-1] ^ 1])),
        "stream not ended": _png(w, h, rows, stream=unended_stream),
        "bytes after the stream": _png(w, h, rows, stream=zlib.compress(rows) + b"\x00\x00"),
        "truncated": good[:-5],
        "not a PNG": b"GIF89a" + good[6:],
    }[case]
    assert data != good and decode_unfiltered(data) is None


@FUZZ
@given(st.data())
def test_a_damaged_frame_is_declined_or_decoded_as_opencv_decodes_it(data: st.DataObject) -> None:
    """Bytes flipped anywhere (CRCs then recomputed or not): never pixels other than OpenCV's."""
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    image = rng.integers(0, 256, (data.draw(st.integers(1, 12)), data.draw(st.integers(1, 12)), 3), np.uint8)
    png = bytearray(encode_frame(image)[0])
    for _ in range(data.draw(st.integers(1, 4))):
        png[data.draw(st.integers(0, len(png) - 1))] ^= data.draw(st.integers(1, 255))
    if data.draw(st.booleans()):  # fix every chunk's CRC: the damage reaches the header and the zlib stream
        pos = 8
        while pos + 12 <= len(png):
            length = struct.unpack_from(">I", png, pos)[0]
            if pos + 12 + length > len(png):
                break
            struct.pack_into(">I", png, pos + 8 + length, zlib.crc32(png[pos + 4 : pos + 8 + length]))
            pos += 12 + length
    got = decode_unfiltered(bytes(png))
    if got is not None:
        want = _opencv(bytes(png))
        assert want is not None and np.array_equal(got, want)
