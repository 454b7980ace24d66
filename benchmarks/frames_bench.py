"""Recorded frames: size, encode and decode time of the lossless choices, and the frame hashes.

Run: ``.venv/bin/python -m benchmarks frames_bench``. Three 960 x 1280 frames of the demo's
simulated Ciclop (laser off, laser 1, laser 2 at 30 deg; sensor noise as in ``make demo``), each
choice round-tripped (the decoded pixels must equal the frame: lossless) and timed in CPU
seconds of this thread (OpenCV's PNG and WebP coders are single-threaded; CPU time is steadier than
wall time on a shared machine), best of ``REPEATS``; baseline in the same run: a copy of the frame. ``crop`` is the bounding box of both
lasers' footprints in the crop cylinder (what a recording cropped to the laser's reach would
keep). Decoding is what :class:`~lasersurf.acquisition.session.SessionReader` does: the recorder's
unfiltered PNG by :func:`~lasersurf.acquisition.png_frames.decode_unfiltered`, anything else by
``cv2.imdecode``. ``noise_floor`` is the size no lossless coder can beat on this sensor noise:
estimated from the entropy of a frame-to-frame difference halved per sample (two independent
noise draws), and computed exactly (``noise_floor_exact``): the entropy of each value given the
noiseless light it was exposed from (Gaussian noise of ``noise_sigma``, rounded and clipped as the
renderer does), summed over the frame. Sizes only (no timing): the laser-1 frame by lzma at its
strongest preset (a general coder far slower than any image codec), and the laser frames stored as
their difference from the step's laser-off frame (mod 256, lossless), by the chosen PNG encoding.
"""

from __future__ import annotations

import hashlib
import lzma
import os
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from scipy.special import ndtr

from lasersurf.acquisition.png_frames import decode_unfiltered
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, vase
from lasersurf.simulators.simrig import ciclop
from lasersurf.triangulation.triangulate import Cylinder, laser_mask

REPEATS = 5
PNG = cv2.IMWRITE_PNG_COMPRESSION
STRATEGY = cv2.IMWRITE_PNG_STRATEGY
CHOICES: dict[str, tuple[str, list[int]]] = {
    "png level 0": (".png", [PNG, 0]),
    "png level 1 (today)": (".png", [PNG, 1]),
    "png level 3": (".png", [PNG, 3]),
    "png level 6": (".png", [PNG, 6]),
    "png level 1 rle (before)": (".png", [PNG, 1, STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]),
    "png level 1 rle unfiltered (chosen)": (".png", [PNG, 1, STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                                                     cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]),
    "png level 1 huffman": (".png", [PNG, 1, STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]),
    "png level 1 huffman paeth": (".png", [PNG, 1, STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
                                           cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_PAETH]),
    "webp lossless": (".webp", [cv2.IMWRITE_WEBP_QUALITY, 101]),
}


def _best(fn: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, Any]:
    """Least thread CPU time of ``repeats`` calls, and the result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        start = time.thread_time()
        out = fn()
        best = min(best, time.thread_time() - start)
    return best, out


def _entropy_bits(values: np.ndarray) -> float:
    _, counts = np.unique(values, return_counts=True)
    p = counts / counts.sum()
    return float(-(p * np.log2(p)).sum())


def _decode(buf: np.ndarray) -> np.ndarray | None:
    """As the session reader decodes a frame file."""
    image = decode_unfiltered(buf.tobytes())
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if image is None else image


def _noise_floor_bits(clean: np.ndarray, sigma: float) -> float:
    """Entropy, bits, of ``uint8(clip(clean + sigma * Z, 0, 255) + 0.5)`` (Z standard normal per value)."""
    grid = np.arange(-10 * sigma - 1, 256 + 10 * sigma, 1 / 64)  # the entropy of one value, on a 1/64 DN grid
    k = np.arange(256)[:, None]
    upper = np.where(k == 255, np.inf, (k + 0.5 - grid) / sigma)
    lower = np.where(k == 0, -np.inf, (k - 0.5 - grid) / sigma)
    p = ndtr(upper) - ndtr(lower)
    bits = -(p * np.log2(np.where(p > 0, p, 1.0))).sum(axis=0)
    return float(np.interp(clean.ravel(), grid, bits).sum())


def main() -> dict:
    sim = ciclop()
    renderer = Renderer(Scene(object=vase()), sim)
    rng = np.random.default_rng(0)
    frames = [renderer.render(30.0, (), rng), renderer.render(30.0, {1}, rng), renderer.render(30.0, {2}, rng)]
    reach = laser_mask(sim.rig, 1, Cylinder()) | laser_mask(sim.rig, 2, Cylinder())
    x, y, w, h = cv2.boundingRect(reach.view(np.uint8))
    raw = frames[0].nbytes
    load = os.getloadavg()[0]
    copy, _ = _best(lambda: [f.copy() for f in frames], 10)
    copy /= len(frames)
    again = renderer.render(30.0, (), np.random.default_rng(1))
    noise = _entropy_bits(frames[0].astype(np.int16) - again.astype(np.int16)) - 0.5  # one draw: -1/2 bit
    if sim.params.blur_sigma or sim.params.effects.active:
        raise AssertionError("the exact noise floor assumes the demo's sensor: Gaussian noise on the light, no blur, "
                             "no webcam effects")
    light = [r.ambient + r.laser for r in (renderer.render_radiance(30.0, lasers) for lasers in ((), {1}, {2}))]
    exact = sum(_noise_floor_bits(c, sim.params.noise_sigma) for c in light) / 8 / len(light)
    figures: dict[str, Any] = {"load": load, "raw_mb": raw / 1e6, "copy_s": copy, "crop_box": [x, y, w, h],
                               "crop_fraction": w * h / reach.size, "noise_floor_fraction": noise / 8,
                               "noise_floor_exact_fraction": exact / raw, "target_fraction": 0.45e6 / raw,
                               "choices": {}}
    print(f"load {load:.1f}; frame {frames[0].shape} {raw / 1e6:.2f} MB, copy {copy * 1e3:.2f} ms; crop box "
          f"{w}x{h} ({w * h / reach.size:.0%} of the frame); noise floor ~{noise / 8:.3f} of raw (estimate), "
          f"{exact / raw:.3f} ({exact / 1e6:.2f} MB, exact); the target 0.45 MB is {0.45e6 / raw:.3f} of raw")
    for name, (ext, params) in CHOICES.items():
        for crop in (False, True):
            images = [f[y:y + h, x:x + w] if crop else f for f in frames]
            enc, bufs = _best(lambda: [cv2.imencode(ext, im, params)[1] for im in images])
            dec, out = _best(lambda: [_decode(b) for b in bufs])
            if not all(np.array_equal(a, b) for a, b in zip(images, out)):
                raise AssertionError(f"{name}: not lossless")
            size = sum(b.nbytes for b in bufs) / len(frames)
            key = f"{name}{' crop' if crop else ''}"
            figures["choices"][key] = {"mb": size / 1e6, "fraction_of_raw": size / raw, "encode_s": enc / len(frames),
                                       "decode_s": dec / len(frames), "decode_ratio": dec / len(frames) / copy}
            print(f"  {key:32s} {size / 1e6:5.2f} MB ({size / raw:.2f} raw)  encode {enc / len(frames) * 1e3:6.1f} ms"
                  f"  decode {dec / len(frames) * 1e3:5.1f} ms ({dec / len(frames) / copy:4.0f}x copy)")
    chosen = CHOICES["png level 1 rle unfiltered (chosen)"][1]
    sizes = {"lzma preset 9e, laser 1": len(lzma.compress(frames[1].tobytes(), preset=9 | lzma.PRESET_EXTREME)),
             "laser frames as a difference from laser off, chosen png": np.mean([
                 cv2.imencode(".png", (f.astype(np.int16) - frames[0]).astype(np.uint8), chosen)[1].nbytes
                 for f in frames[1:]])}
    figures["sizes_only"] = {key: {"mb": size / 1e6, "fraction_of_raw": size / raw} for key, size in sizes.items()}
    for key, size in sizes.items():
        print(f"  {key:58s} {size / 1e6:5.2f} MB ({size / raw:.3f} raw)")
    data = cv2.imencode(".png", frames[1], [PNG, 1])[1].tobytes()
    figures["hash_s"] = {}
    for algo in ("sha256", "blake2b", "sha1"):
        t, _ = _best(lambda: hashlib.new(algo, data).hexdigest(), 10)
        figures["hash_s"][algo] = t
        print(f"  hash {algo:8s} {t * 1e3:5.2f} ms for {len(data) / 1e6:.2f} MB ({t / copy:.1f}x copy)")
    return figures


if __name__ == "__main__":
    main()
