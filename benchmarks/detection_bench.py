"""Laser line detection speed: time per frame against the time to copy the frame (targets: <= 5x without a mask, <= 3x with it).

Run: ``.venv/bin/python -m benchmarks detection_bench`` (prints figures; no assertion). "with crop
mask" is how :class:`~lasersurf.triangulation.grid_builder.GridBuilder` calls it (the laser's footprint in
the crop cylinder, so only that bounding box is read). Each figure is the best of 20 calls, in
:data:`ROUNDS` rounds (the machine is shared: the range over the rounds, each ratio against the
frame copy of its own round). The default detector is also timed against Horus 0.2's scan
segmentation (:func:`benchmarks.detection_truth.horus_defaults`, its steps rewritten with
numpy/OpenCV, not Horus itself) on the same frames.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks.detection_truth import horus_defaults
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, vase
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.triangulation.laser_line import DetectionConfig, detect_line
from lasersurf.triangulation.triangulate import Cylinder, laser_mask

ROUNDS = 5
CONFIGS = {"gaussian": DetectionConfig(), "com": DetectionConfig(method="com"), "parabolic": DetectionConfig(method="parabolic"),
           "gaussian fixed 12 DN": DetectionConfig(noise_factor=0.0)}
"""The defaults with each sub-pixel method, and with the fixed threshold instead of the noise threshold
(``noise_factor = 0``: the default before issue 15)."""


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _span(values: list[float]) -> list[float]:
    return [min(values), max(values)]


def main() -> dict:
    figures: dict = {"targets": {"no_mask": 5.0, "mask": 3.0}, "load": os.getloadavg()[0], "rounds": ROUNDS}
    for name, sim in (("480x640", ciclop_small()), ("960x1280", ciclop())):
        renderer = Renderer(Scene(object=vase()), sim)
        rng = np.random.default_rng(0)
        background = renderer.render(30.0, (), rng)
        frame = renderer.render(30.0, {1}, rng)
        mask = laser_mask(sim.rig, 1, Cylinder())
        runs: dict[str, dict[str, list[float]]] = {}
        for _ in range(ROUNDS):
            copy = _best(lambda: frame.copy(), 50)
            for method, cfg in CONFIGS.items():
                run = runs.setdefault(method, {"copy": [], "t": [], "tm": [], "horus": [], "horus_mask": []})
                run["copy"].append(copy)
                run["t"].append(_best(lambda: detect_line(frame, background, config=cfg), 20))
                run["tm"].append(_best(lambda: detect_line(frame, background, config=cfg, mask=mask), 20))
                if method == "gaussian":
                    run["horus"].append(_best(lambda: horus_defaults(frame, background, None), 10))
                    run["horus_mask"].append(_best(lambda: horus_defaults(frame, background, mask), 10))
        for method, run in runs.items():
            ratio = [t / c for t, c in zip(run["t"], run["copy"])]
            mask_ratio = [t / c for t, c in zip(run["tm"], run["copy"])]
            entry = {"seconds": min(run["t"]), "mask_seconds": min(run["tm"]), "copy_seconds": min(run["copy"]),
                     "ratio": min(ratio), "mask_ratio": min(mask_ratio), "ratio_range": _span(ratio), "mask_ratio_range": _span(mask_ratio)}
            line = (f"{name} {method:20s}: detect {entry['seconds'] * 1e3:6.2f} ms ({min(ratio):4.1f}-{max(ratio):4.1f}x copy), with crop mask "
                    f"{entry['mask_seconds'] * 1e3:6.2f} ms ({min(mask_ratio):4.1f}-{max(mask_ratio):4.1f}x); frame copy {entry['copy_seconds'] * 1e3:.3f} ms")
            if run["horus"]:
                faster = [h / t for h, t in zip(run["horus"], run["t"])]
                faster_mask = [h / t for h, t in zip(run["horus_mask"], run["tm"])]
                entry.update(horus_seconds=min(run["horus"]), horus_mask_seconds=min(run["horus_mask"]),
                             horus_speedup_range=_span(faster), horus_mask_speedup_range=_span(faster_mask))
                line += (f"; Horus 0.2 segmentation {entry['horus_seconds'] * 1e3:.2f} ms / {entry['horus_mask_seconds'] * 1e3:.2f} ms "
                         f"with mask ({min(faster):.1f}-{max(faster):.1f}x / {min(faster_mask):.1f}-{max(faster_mask):.1f}x slower)")
            print(line)
            figures[f"{name} {method}"] = entry
    return figures


if __name__ == "__main__":
    main()
