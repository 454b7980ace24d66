"""Laser line detection speed: time per frame against the time to copy the frame (targets: <= 5x without a mask, <= 3x with it).

Run: ``.venv/bin/python -m benchmarks.detection_bench`` (prints figures; no assertion). "with crop
mask" is how :class:`~lasersurf.triangulation.grid_builder.GridBuilder` calls it (the laser's footprint in
the crop cylinder, so only that bounding box is read); best of 50 calls, the machine is shared.
"""

from __future__ import annotations

import os
import time

import numpy as np

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, vase
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.triangulation.laser_line import DetectionConfig, detect_line
from lasersurf.triangulation.triangulate import Cylinder, laser_mask


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> dict:
    figures: dict = {"targets": {"no_mask": 5.0, "mask": 3.0}, "load": os.getloadavg()[0]}
    for name, sim in (("480x640", ciclop_small()), ("960x1280", ciclop())):
        renderer = Renderer(Scene(object=vase()), sim)
        rng = np.random.default_rng(0)
        background = renderer.render(30.0, (), rng)
        frame = renderer.render(30.0, {1}, rng)
        mask = laser_mask(sim.rig, 1, Cylinder())
        copy = _best(lambda: frame.copy(), 100)
        for method in ("gaussian", "com", "parabolic"):
            cfg = DetectionConfig(method=method)
            t = _best(lambda: detect_line(frame, background, config=cfg), 50)
            tm = _best(lambda: detect_line(frame, background, config=cfg, mask=mask), 50)
            print(f"{name} {method:9s}: detect {t * 1e3:7.2f} ms ({t / copy:5.1f}x copy), with crop mask "
                  f"{tm * 1e3:7.2f} ms ({tm / copy:5.1f}x); frame copy {copy * 1e3:.3f} ms")
            figures[f"{name} {method}"] = {"seconds": t, "mask_seconds": tm, "copy_seconds": copy,
                                           "ratio": t / copy, "mask_ratio": tm / copy}
    return figures


if __name__ == "__main__":
    main()
