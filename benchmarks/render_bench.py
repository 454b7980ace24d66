"""Renderer speed: the frames of a simulated scan step, and single frames at new angles.

Run: ``.venv/bin/python -m benchmarks render_bench``. The scene of ``make demo`` (the 80 mm vase on
the platform, sensor noise on). A scan step reads five frames at one table angle: the background,
laser 1 and the frame discarded after switching it on, laser 2 and its discarded frame
(:data:`STEP`), each with its noise seeded by the table state as ``scan --simulate`` seeds it. Now:
through the simulated camera, where the frames of one angle share its cast, ambient layer and
laser layers, and a discarded frame's exposure is the kept frame's (same light, same noise seed).
Baseline in the same run: the renderer as it was before that (``simulators/renderer.py`` of commit
:data:`COMMIT`, read from the repository's git history and imported beside today's), rendering and
exposing every frame as the camera then did; the frames of both must be bit-identical (they are
counted). Times are CPU seconds of this thread
(render and noise run on it; steadier than wall time on a shared machine), best of
:data:`REPEATS`, with the range.

Single frames at a new angle each (no sharing possible): laser frames, background frames and
ground truth per second, at the 480 x 640 test preset and the 960 x 1280 Ciclop preset. Target:
>= 50 fps at 480 x 640 on the 2-core development machine.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.camera import SimulatedCamera
from lasersurf.simulators.mock_device import TableState
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import SimulatedRig, ciclop, ciclop_small

#: Main before the frames of one angle shared their cast.
COMMIT = "22b97a7"
ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3
STEP: tuple[tuple[int, ...], ...] = ((), (1,), (1,), (2,), (2,))
"""Lasers on in the frames a scan step reads (``discard_frames = 1`` after each change)."""


def baseline_renderer(folder: Path) -> ModuleType | None:
    """``simulators/renderer.py`` of :data:`COMMIT` imported as ``baserenderer`` (None, with the
    reason printed, when the checkout's history does not hold it)."""
    try:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{COMMIT}:simulators/renderer.py"],
                              capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        print(f"baseline: commit {COMMIT} is not in this checkout's git history (git fetch --unshallow gives it)")
        return None
    path = folder / "baserenderer.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("baserenderer", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["baserenderer"] = module
    spec.loader.exec_module(module)
    return module


@dataclass
class _Table:
    """A turntable at rest at ``angle_deg`` with ``lasers_on`` (a :class:`TableSource`)."""

    clock: VirtualClock
    angle_deg: float = 0.0
    lasers_on: frozenset[int] = frozenset()

    def table_state(self, t: float | None = None) -> TableState:
        return TableState(self.clock.now() if t is None else t, self.angle_deg, False, self.lasers_on, True)


def _seed(step: int, lasers: tuple[int, ...]) -> list[int]:
    return [0, step, sum(1 << i for i in lasers)]  # as StateSeededCamera seeds a read


def _camera_steps(renderer: Renderer, angles: np.ndarray) -> tuple[float, list[np.ndarray]]:
    """Thread CPU seconds for the simulated camera to read the steps at ``angles``, and the frames."""
    table = _Table(VirtualClock())
    camera = SimulatedCamera(renderer, table, rng=0)
    camera.open()
    frames = []
    start = time.thread_time()
    for step, angle in enumerate(angles):
        table.angle_deg = float(angle)
        for lasers in STEP:
            table.lasers_on = frozenset(lasers)
            camera.rng = np.random.default_rng(_seed(step, lasers))
            frames.append(camera.read().image)
    return time.thread_time() - start, frames


def _baseline_steps(renderer: Any, angles: np.ndarray) -> tuple[float, list[np.ndarray]]:
    """The same frames rendered and exposed one by one (the camera before), and their CPU seconds."""
    frames = []
    start = time.thread_time()
    for step, angle in enumerate(angles):
        for lasers in STEP:
            linear = renderer.render_radiance(float(angle), frozenset(lasers))
            frames.append(renderer.expose(linear, np.random.default_rng(_seed(step, lasers)),
                                          exposure=renderer.sim.params.exposure))
    return time.thread_time() - start, frames


def scan_steps(rig: SimulatedRig, steps: int, base: ModuleType | None) -> dict[str, Any]:
    """Both renderers on ``steps`` steps of a 120-step turn; ms per step, ratio, identical frames."""
    scene = Scene(object=make_object("vase", 80.0))
    angles = np.arange(steps) * 3.0
    out: dict[str, Any] = {"steps": steps, "frames_per_step": len(STEP)}
    now = Renderer(scene, rig)
    old = base.Renderer(scene, rig) if base is not None else None
    times: dict[str, list[float]] = {"now": [], "before": []}
    identical = 0
    for _ in range(REPEATS):
        t_now, f_now = _camera_steps(now, angles)
        times["now"].append(t_now)
        if old is not None:
            t_old, f_old = _baseline_steps(old, angles)
            times["before"].append(t_old)
            identical = sum(np.array_equal(a, b) for a, b in zip(f_now, f_old))
    for key, values in times.items():
        if values:
            out[f"{key}_ms_per_step"] = round(1000 * min(values) / steps, 1)
            out[f"{key}_ms_per_step_range"] = [round(1000 * v / steps, 1) for v in (min(values), max(values))]
    if old is not None:
        out["ratio_before_over_now"] = round(min(times["before"]) / min(times["now"]), 2)
        out["frames_identical"] = f"{identical} of {steps * len(STEP)}"
    return out


def _fps(fn: Callable[[int], object], frames: int) -> float:
    fn(frames)  # warm up (at an angle the timed frames do not use)
    start = time.perf_counter()
    for k in range(frames):
        fn(k)
    return frames / (time.perf_counter() - start)


def single_frames(name: str, rig: SimulatedRig, frames: int) -> dict[str, Any]:
    start = time.perf_counter()
    renderer = Renderer(Scene(object=make_object("vase", 80.0)), rig)
    build = time.perf_counter() - start
    rng = np.random.default_rng(0)
    laser = _fps(lambda k: renderer.render(k * 1.8, {1 + k % 2}, rng), frames)
    dark = _fps(lambda k: renderer.render(k * 1.8 + 0.9, (), rng), frames)
    gt = _fps(lambda k: renderer.lit_points(k * 1.8, 1), max(frames // 10, 5))
    pixels = rig.rig.camera.width * rig.rig.camera.height
    print(f"{name}: build {build:.2f} s, laser frame {laser:.1f} fps, background frame {dark:.1f} fps, "
          f"ground truth {gt:.1f} per s ({renderer.cast_per_frame} of {pixels} pixels cast per angle)")
    return {"build_s": round(build, 2), "laser_fps": round(laser, 1), "background_fps": round(dark, 1),
            "ground_truth_per_s": round(gt, 1)}


def main() -> dict[str, Any]:
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as folder:
        base = baseline_renderer(Path(folder))
        for name, rig, steps in (("960 x 1280", ciclop(), 12), ("480 x 640", ciclop_small(), 24)):
            step = scan_steps(rig, steps, base)
            print(f"{name} scan step ({len(STEP)} frames at one angle): now {step['now_ms_per_step']} ms "
                  f"(range {step['now_ms_per_step_range']})" + (
                      f", before {step['before_ms_per_step']} ms (range {step['before_ms_per_step_range']}): "
                      f"{step['ratio_before_over_now']}x; frames identical {step['frames_identical']}" if base else ""))
            figures[f"{name} scan step"] = step
    for name, rig, frames in (("480 x 640", ciclop_small(), 100), ("960 x 1280", ciclop(), 30)):
        figures[f"{name} single frames"] = single_frames(name, rig, frames)
    return figures


if __name__ == "__main__":
    main()
