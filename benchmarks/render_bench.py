"""Renderer speed: frames per second for a typical scan frame (vase on the platform, one laser on).

Figures: scene build time (pixel rays + static cast), laser frames (render + noise + uint8) and
background frames (lasers off), at the 480 x 640 test preset and the 960 x 1280 Ciclop preset.
Target: >= 50 fps at 480 x 640 on the 2-core development machine.
"""

from __future__ import annotations

import time

import numpy as np

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, vase
from lasersurf.simulators.simrig import ciclop, ciclop_small


def _fps(fn, frames: int) -> float:
    fn(0)  # warm up
    start = time.perf_counter()
    for k in range(frames):
        fn(k)
    return frames / (time.perf_counter() - start)


def main() -> None:
    for name, rig, frames in (("480 x 640", ciclop_small(), 200), ("960 x 1280", ciclop(), 50)):
        start = time.perf_counter()
        renderer = Renderer(Scene(object=vase()), rig)
        build = time.perf_counter() - start
        rng = np.random.default_rng(0)
        laser = _fps(lambda k: renderer.render(k * 1.8, {1 + k % 2}, rng), frames)
        dark = _fps(lambda k: renderer.render(k * 1.8, (), rng), frames)
        gt = _fps(lambda k: renderer.lit_points(k * 1.8, 1), max(frames // 10, 5))
        print(f"{name}: build {build:.2f} s, laser frame {laser:.1f} fps, background frame {dark:.1f} fps, "
              f"ground truth {gt:.1f} per s ({renderer.cast_per_frame} of {rig.rig.camera.width * rig.rig.camera.height} "
              "pixels cast per frame)")


if __name__ == "__main__":
    main()
