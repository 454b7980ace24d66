"""Session benchmark: wall time of a recorded scan against the hardware-bound time.

A simulated scan with realistic, real-clock board timing (the mock firmware on the system clock:
trapezoidal moves at 180 deg/s and 180 deg/s^2), recorded to disk with the crash-safe recorder.
The hardware-bound time is what the devices themselves need: every move (trapezoid time of its
whole-step distance, then the firmware's stepper idle delay before its ``ok``: horus-fw's
``st_go_idle`` waits ``$1`` ms, 25 by default, which the mock follows), every settle, every
exposure (including the frames discarded after laser changes). The ratio wall / hardware-bound is
the runner's overhead (target <= 1.05).

Two cameras:

- ``replay``: frames of a scan recorded beforehand (at virtual time) served by a
  :class:`~lasersurf.acquisition.session.ReplayCamera` that waits each exposure on the real clock, as a
  real camera does; this is the runner's own overhead (encoding, hashing, fsync, polling).
- ``render``: the simulated camera rendering every frame after its exposure; the rendering
  time (the simulator's cost, not the runner's) comes on top and is reported separately.

Run: ``.venv/bin/python -m benchmarks session_bench`` (or ``python benchmarks/session_bench.py
--steps 20 --scale 0.5``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from lasersurf import simulators  # noqa: F401 - registers sim://
from lasersurf.acquisition.board import move_time
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.runner import ScanRunner, table_position
from lasersurf.acquisition.session import ReplayCamera, SessionReader, SessionRecorder
from lasersurf.simulators.firmware import MockFirmware
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop


def hardware_seconds(plan: ScanPlan, frames_read: int, exposure: float, speed: float, acceleration: float,
                     idle_delay: float) -> float:
    """Moves (each followed by the firmware's ``idle_delay``, s) + settles + exposures of a scan
    of ``plan`` that read ``frames_read`` frames."""
    moves, here = 0.0, 0.0
    for step in range(plan.step_count):
        target = table_position(plan.angle(step))
        if target != here:
            moves += move_time(abs(target - here), speed, acceleration) + idle_delay
        here = target
    return moves + plan.step_count * plan.settle_s + frames_read * exposure


def timed_scan(renderer: Renderer, plan: ScanPlan, out: Path, *, source: Path | None) -> dict[str, float]:
    """One real-clock scan; with ``source`` the frames come from that recording."""
    scanner = simulated_scanner(renderer=renderer, url="sim://horus?clock=system", poll_interval=0.005)
    firmware = scanner.firmware
    assert isinstance(firmware, MockFirmware)  # horus-fw's mock: its stepper idle delay after each move
    camera = scanner.camera if source is None else ReplayCamera(source, scanner.firmware, preload=True)
    camera.open()
    runner = ScanRunner(plan, board=scanner.board, camera=camera, clock=scanner.clock,
                        recorder=SessionRecorder(out), rig=scanner.rig_dict(), progress=False)
    start = time.perf_counter()
    runner.run()
    wall = time.perf_counter() - start
    scanner.close()
    exposure = float(camera.settings().exposure)
    bound = hardware_seconds(plan, camera.frames_read, exposure, scanner.board.speed, scanner.board.acceleration,
                             firmware.idle_delay())
    events = len(SessionReader(out).events)
    return {"wall": wall, "bound": bound, "frames": camera.frames_read, "events": events}


def render_seconds(renderer: Renderer, plan: ScanPlan, frames: int) -> float:
    """Time to render ``frames`` frames like the simulated camera does (no motion)."""
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for i in range(frames):
        renderer.render(plan.angle(i % plan.step_count), [1] if i % 2 else [], rng)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="steps of the scan (default 20)")
    parser.add_argument("--scale", type=float, default=0.5, help="camera scale: 0.5 = 480x640, 1 = 960x1280")
    args = parser.parse_args([] if argv is None else argv)
    plan = ScanPlan(steps_per_revolution=200, end_deg=1.8 * args.steps, lasers=(1, 2), settle_s=0.2,
                    discard_frames=1)
    renderer = Renderer(Scene(object=make_object("sphere", 60.0)), ciclop(args.scale))
    cam = renderer.camera
    with tempfile.TemporaryDirectory(prefix="session_bench_") as tmp:
        tmp_path = Path(tmp)
        virtual = simulated_scanner(renderer=renderer)
        ScanRunner(plan, board=virtual.board, camera=virtual.camera, clock=virtual.clock,
                   recorder=SessionRecorder(tmp_path / "source"), progress=False).run()
        replayed = timed_scan(renderer, plan, tmp_path / "replay", source=tmp_path / "source")
        rendered = timed_scan(renderer, plan, tmp_path / "render", source=None)
        render = render_seconds(renderer, plan, int(rendered["frames"]))
        size = sum(p.stat().st_size for p in (tmp_path / "replay" / "frames").iterdir())
    print(f"scan: {plan.step_count} steps x {len(plan.captures)} captures, {cam.width}x{cam.height} px, "
          f"settle {plan.settle_s} s, discard {plan.discard_frames}, real-clock mock board (180 deg/s, 180 deg/s^2)")
    print(f"{'camera':<8} {'events':>6} {'frames':>6} {'hardware s':>10} {'wall s':>8} {'ratio':>6}")
    for name, r in (("replay", replayed), ("render", rendered)):
        print(f"{name:<8} {r['events']:>6.0f} {r['frames']:>6.0f} {r['bound']:>10.2f} {r['wall']:>8.2f} "
              f"{r['wall'] / r['bound']:>6.3f}")
    print(f"render: {render:.2f} s for {rendered['frames']:.0f} frames is the simulator's share; "
          f"render-run ratio without it: {(rendered['wall'] - render) / rendered['bound']:.3f}")
    print(f"frames on disk: {size / 2**20:.1f} MiB ({size / replayed['events'] / 2**10:.0f} KiB per PNG)")
    print(f"target: replay ratio <= 1.05 -> {'met' if replayed['wall'] / replayed['bound'] <= 1.05 else 'NOT met'}")
    return {"steps": plan.step_count, "frame_size": [cam.width, cam.height], "settle_s": plan.settle_s,
            "target_ratio": 1.05, "render_s": render, "kib_per_png": size / replayed["events"] / 2**10,
            **{name: {**r, "ratio": r["wall"] / r["bound"]} for name, r in (("replay", replayed), ("render", rendered))}}


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
