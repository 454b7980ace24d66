"""Wiring of ``lasersurf calibrate``: capture (real or simulated) -> recorded session -> calibration.

Every calibration is computed from its recorded session (``OUTDIR/session``), so a live run and a
later ``--replay`` of the recording give the same result.

Intrinsics
    Views of the pattern held at varied poses (photos given with ``--frames``, or rendered by the
    simulator out to the image corners, boards tilted 15..45 deg, at 4x the scan exposure as a
    calibration shot would be), recorded as a session of laser-off captures (view ``i`` is step
    ``i``, commanded angle 0), then :func:`lasersurf.triangulation.calibration.calibrate_intrinsics`.
    Writes ``camera.toml`` (the ``[camera]`` table of the rig model: a rig model needs its lasers).

Lasers and platform
    The pattern stands on the platform, its printed face ~25 mm in front of the axis; the table
    turns through :func:`lasersurf.acquisition.calibration_plan.turntable_plan` (background + each laser per
    angle) under :class:`lasersurf.acquisition.runner.ScanRunner`, then
    :func:`lasersurf.triangulation.calibration.calibrate_rig` with the camera intrinsics. Both procedures
    come out of one capture; ``lasers`` keeps the platform and ``platform`` keeps the laser planes
    of a full rig given as ``--camera-calibration``, otherwise both are the new ones.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lasersurf.acquisition.calibration_plan import KINDS, turntable_plan
from lasersurf.acquisition.documents import Event
from lasersurf.acquisition.runner import ScanRunner
from lasersurf.acquisition.session import SessionReader, SessionRecorder, record_held_views
from lasersurf.config import ConfigError, ScannerConfig
from lasersurf.devices import open_rig
from lasersurf.fitting_outputs import write_report
from lasersurf.output_folder import claim, scan_owner
from lasersurf.triangulation.calibration import (
    CharucoPattern,
    ChessboardPattern,
    IntrinsicsResult,
    Pattern,
    RigCalibration,
    TurntableView,
    calibrate_intrinsics,
    calibrate_rig,
    intrinsics_errors,
    rig_errors,
)
from lasersurf.triangulation.rig import CameraModel, read_calibration

log = logging.getLogger("lasersurf")

STAND_OFFSET_MM = 25.0
"""The simulated pattern's printed face stands this far in front of the axis (toward the camera)."""
STAND_LIFT_MM = 2.0
"""Height of the simulated plate's bottom edge above the platform (its stand), mm."""
DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


class CalibrationSessionError(ConfigError):
    """A session that is not a calibration recording of the kind asked for."""


# ---------------------------------------------------------------------------------------------- pattern


@dataclass(frozen=True)
class PatternSpec:
    """A pattern given on the command line: ``chessboard[:COLSxROWS[:SQUARE]]`` or
    ``charuco[:XxY[:SQUARE[:MARKER[:DICT]]]]`` (inner corners or squares, sizes in mm).
    """

    kind: str
    size: tuple[int, int]
    square: float
    marker: float | None = None
    dictionary: str | None = None

    @classmethod
    def parse(cls, text: str) -> PatternSpec:
        parts = text.split(":")
        kind = parts[0]
        usage = "chessboard[:COLSxROWS[:SQUARE_MM]] or charuco[:XxY[:SQUARE_MM[:MARKER_MM[:DICT_...]]]]"
        if kind not in ("chessboard", "charuco") or len(parts) > (3 if kind == "chessboard" else 5):
            raise ConfigError(f"--pattern: expected {usage}, got {text!r}")
        chess = kind == "chessboard"
        size, square, marker, dictionary = ((9, 6), 12.0, None, None) if chess else ((7, 5), 15.0, 11.0, "DICT_5X5_100")
        try:
            if len(parts) > 1:
                a, b = parts[1].lower().split("x")
                size = (int(a), int(b))
            if len(parts) > 2:
                square = float(parts[2])
            if len(parts) > 3:
                marker = float(parts[3])
        except ValueError:
            raise ConfigError(f"--pattern: expected {usage}, got {text!r}") from None
        if len(parts) > 4:
            dictionary = parts[4].upper()
            if dictionary not in DICTIONARIES:
                raise ConfigError(f"--pattern: expected an ArUco dictionary such as DICT_5X5_100, got {parts[4]!r}")
        if min(size) < 2 or not (math.isfinite(square) and square > 0):
            raise ConfigError(f"--pattern: expected at least 2x2 and a positive square size, got {text!r}")
        if marker is not None and not (math.isfinite(marker) and 0 < marker < square):
            raise ConfigError(f"--pattern: expected a marker smaller than the square ({square:g} mm), got {marker:g}")
        return cls(kind, size, square, marker, dictionary)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "size": list(self.size), "square_mm": self.square}
        if self.kind == "charuco":
            out.update(marker_mm=self.marker, dictionary=self.dictionary)
        return out

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> PatternSpec:
        return cls(doc["kind"], tuple(doc["size"]), float(doc["square_mm"]), doc.get("marker_mm"), doc.get("dictionary"))

    def pattern(self, *, origin_height: float | None = None) -> Pattern:
        """The calibration library's pattern."""
        if self.kind == "chessboard":
            return ChessboardPattern(self.size, self.square, origin_height=origin_height)
        assert self.marker is not None and self.dictionary is not None
        return CharucoPattern(self.size, self.square, self.marker, DICTIONARIES[self.dictionary], origin_height=origin_height)

    def target(self) -> Any:
        """The simulator's printed board of this pattern (:mod:`lasersurf.simulators.targets`)."""
        from lasersurf.simulators.targets import charuco, chessboard

        if self.kind == "chessboard":
            return chessboard(self.size, self.square)
        assert self.marker is not None and self.dictionary is not None
        return charuco(self.size, self.square, self.marker, dictionary=DICTIONARIES[self.dictionary])


# ---------------------------------------------------------------------------------------------- sessions


def _held(spec: PatternSpec) -> dict[str, Any]:
    """The start document's calibration facts of a held-views (intrinsics) recording."""
    return {"procedure": "intrinsics", "pattern": spec.to_dict()}


def _procedure(reader: SessionReader, want: str) -> PatternSpec:
    cal = reader.start.calibration or {}
    if cal.get("procedure") != want:
        got = cal.get("procedure", "a scan")
        raise CalibrationSessionError(f"{reader.directory}: expected a recorded {want} calibration, got {got}")
    if not reader.complete:
        raise CalibrationSessionError(f"{reader.directory}: the calibration recording is incomplete (no successful stop)")
    return PatternSpec.from_dict(cal["pattern"])


def _frame(reader: SessionReader, event: Event) -> np.ndarray:
    image = reader.load(event).image
    assert image is not None  # a loaded event has its frame
    return image


def held_views_from_session(session: Path) -> tuple[list[np.ndarray], PatternSpec]:
    """The views of a recorded intrinsics session, in view order, and its pattern."""
    reader = SessionReader(session)
    spec = _procedure(reader, "intrinsics")
    return [_frame(reader, e) for e in reader.events], spec


def turntable_views_from_session(session: Path) -> tuple[list[TurntableView], PatternSpec, dict[str, Any]]:
    """One :class:`TurntableView` per recorded step (confirmed table angle), its pattern and stand."""
    reader = SessionReader(session)
    spec = _procedure(reader, "turntable")
    steps: dict[int, dict[int, Event]] = {}
    for event in reader.events:
        steps.setdefault(event.step, {})[event.laser] = event
    views = []
    for step in sorted(steps):
        captures = steps[step]
        if 0 not in captures:
            continue
        lasers = {k: _frame(reader, e) for k, e in captures.items() if k != 0}
        views.append(TurntableView(captures[0].angle_deg, _frame(reader, captures[0]), lasers))
    return views, spec, dict(reader.start.calibration or {})


# ---------------------------------------------------------------------------------------------- captures


def photo_views(pattern: str) -> tuple[list[np.ndarray], list[float], list[str]]:
    """Photos matching a glob (sorted by name): BGR frames, file times, names."""
    import glob

    names = sorted(glob.glob(pattern))
    if not names:
        raise ConfigError(f"--frames: expected images matching {pattern!r}, found none")
    frames, stamps = [], []
    for name in names:
        image = cv2.imread(name, cv2.IMREAD_COLOR)
        if image is None:
            raise ConfigError(f"--frames: {name}: not an image OpenCV can read")
        frames.append(image)
        stamps.append(Path(name).stat().st_mtime)
    return frames, stamps, names


def capture_turntable(config: ScannerConfig, session: Path, *, spec: PatternSpec, stand: dict[str, Any],
                      board: Any, camera: Any, clock: Any, progress: bool | None) -> None:
    """Run the turntable calibration plan with the configuration's lasers and timing, recorded."""
    p = config.plan
    plan = turntable_plan(lasers=p.lasers, settle_s=p.settle_s, discard_frames=p.discard_frames, exposure_s=p.exposure_s)
    calibration = {"procedure": "turntable", "pattern": spec.to_dict(), **stand}
    runner = ScanRunner(plan, board=board, camera=camera, clock=clock, recorder=SessionRecorder(session),
                        calibration=calibration, progress=progress)
    runner.run()


def real_turntable(config: ScannerConfig, session: Path, *, spec: PatternSpec, stand: dict[str, Any],
                   progress: bool | None) -> None:
    """Capture the turntable calibration with the configured board and camera."""
    with open_rig(config) as devices:
        capture_turntable(config, session, spec=spec, stand=stand, board=devices.board, camera=devices.camera,
                          clock=devices.clock, progress=progress)


def simulated_turntable(config: ScannerConfig, sim: Any, session: Path, *, spec: PatternSpec, lift: float,
                        progress: bool | None) -> None:
    """Capture the turntable calibration on the simulated rig: the pattern standing on the platform."""
    from lasersurf.simulators.rig_session import simulated_scanner
    from lasersurf.simulators.scene import Scene
    from lasersurf.simulators.targets import standing

    target = spec.target()
    scene = Scene(object=None, extras=(standing(target, offset=STAND_OFFSET_MM, lift=lift),))
    scanner = simulated_scanner(rig=sim, scene=scene, seed=config.simulation.seed)
    stand = {"origin_height_mm": lift + target.bottom, "stand": {"offset_mm": STAND_OFFSET_MM, "lift_mm": lift}}
    try:
        capture_turntable(config, session, spec=spec, stand=stand, board=scanner.board, camera=scanner.camera,
                          clock=scanner.clock, progress=progress)
    finally:
        scanner.close()


# ---------------------------------------------------------------------------------------------- the command


@dataclass(frozen=True)
class CalibrateOptions:
    """What ``lasersurf calibrate`` was asked to do (see the command's help)."""

    kind: str
    pattern: PatternSpec
    simulate: bool = False
    camera_calibration: Path | None = None
    origin_height: float | None = None
    frames: str | None = None
    views: int = 20
    replay: Path | None = None
    progress: bool | None = None
    overwrite: bool = False
    inputs: tuple[Path | str | None, ...] = ()


def calibrate(config: ScannerConfig, outdir: Path, options: CalibrateOptions) -> dict[str, Any]:
    """Run a calibration into ``outdir``; returns the report (also written as ``report.json``)."""
    kind = options.kind
    if kind not in KINDS:
        raise ConfigError(f"calibrate: expected one of {', '.join(KINDS)}, got {kind!r}")
    sim = None
    if options.simulate:
        if options.replay is not None or options.frames is not None:
            raise ConfigError("--simulate: renders its own views; do not give --replay or --frames with it")
        from lasersurf.simulators.simrig import ciclop, ciclop_small
        from lasersurf.simulators.webcam import simulation_effects

        sim = ciclop() if config.simulation.preset == "ciclop" else ciclop_small()
        if config.simulation.noise == "none":
            sim = sim.with_params(noise_sigma=0.0)
        sim = sim.with_params(effects=simulation_effects(config.simulation.noise, config.simulation.effects))
    base = options.camera_calibration
    if kind == "all" and base is not None:
        raise ConfigError("calibrate all: calibrates the camera itself; do not give --camera-calibration")
    if kind == "all" and options.replay is not None:
        raise ConfigError("--replay: a recording holds one procedure; replay it with intrinsics, lasers or platform")
    owner = None if options.replay is None else scan_owner(SessionReader(options.replay).start.uid)
    inputs = (options.camera_calibration, options.replay, *options.inputs)
    claim(outdir, owner, overwrite=options.overwrite, inputs=inputs).prepare()
    report: dict[str, Any] = {"kind": kind, "simulated": sim is not None}
    seconds: dict[str, float] = {}
    camera: CameraModel | None = None
    if sim is not None:
        truth = outdir / "ground_truth"
        truth.mkdir(exist_ok=True)
        sim.rig.to_toml(truth / "rig.toml")
        report["simulation"] = {"preset": config.simulation.preset, "noise": config.simulation.noise,
                                "effects": list(config.simulation.effects),
                                "seed": config.simulation.seed}

    if kind in ("intrinsics", "all"):
        session = outdir / ("session" if kind == "intrinsics" else "session-intrinsics")
        intr, spec = _intrinsics(config, session, options, sim, seconds)
        camera = intr.camera
        camera.to_toml(outdir / "camera.toml")
        report["intrinsics"] = {**intr.report(), "pattern": spec.to_dict(), "session": str(options.replay or session)}
        if sim is not None:
            report.setdefault("errors", {})["intrinsics"] = intrinsics_errors(camera, sim.rig.camera)
    if kind != "intrinsics":
        base_rig = None
        if camera is None:
            if base is not None:
                camera, base_rig = read_calibration(base)
                report["camera_source"] = str(base)
            elif sim is not None:
                camera = sim.rig.camera
                report["camera_source"] = "true intrinsics of the simulated rig"
            elif options.replay is None:
                raise ConfigError("a real rig's laser and platform calibration needs the camera intrinsics: give "
                                  "--camera-calibration camera.toml (lasersurf calibrate intrinsics)")
        else:
            report["camera_source"] = "intrinsics calibrated in this run"
        cal, spec = _turntable(config, outdir / "session", options, sim, camera, seconds)
        rig = cal.rig
        if base_rig is not None and kind == "lasers":
            rig = replace(rig, platform=base_rig.platform)
            report["kept"] = f"platform from {base}"
        elif base_rig is not None and kind == "platform":
            rig = replace(rig, lasers=base_rig.lasers)
            report["kept"] = f"laser planes from {base}"
        rig.to_toml(outdir / "rig.toml")
        report["rig"] = {**cal.report, "pattern": spec.to_dict(), "session": str(options.replay or outdir / "session")}
        if sim is not None:
            report.setdefault("errors", {}).update(rig_errors(rig, sim.rig))
    report["seconds"] = seconds
    write_report(outdir, report)
    return report


def _intrinsics(config: ScannerConfig, session: Path, options: CalibrateOptions, sim: Any,
                seconds: dict[str, float]) -> tuple[IntrinsicsResult, PatternSpec]:
    spec = options.pattern
    t0 = time.perf_counter()
    if options.replay is not None:
        session = options.replay
    else:
        if sim is not None:
            from lasersurf.simulators.targets import held_views

            log.info("rendering %d held views of the %s", options.views, spec.kind)
            frames = held_views(sim, spec.target(), options.views, rng=config.simulation.seed)
            record_held_views(frames, session, camera={"type": "SimulatedCamera"}, calibration=_held(spec))
        elif options.frames is not None:
            frames, stamps, names = photo_views(options.frames)
            record_held_views(frames, session, camera={"type": "photos", "source": options.frames},
                              calibration=_held(spec), timestamps=stamps)
            log.info("%d photos recorded", len(names))
        else:
            raise ConfigError("calibrate intrinsics: give --frames 'photos/*.png' (views of the pattern) or --simulate")
    seconds["capture_intrinsics"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    frames, recorded = held_views_from_session(session)
    result = calibrate_intrinsics(frames, recorded.pattern())
    seconds["intrinsics"] = time.perf_counter() - t1
    log.info("intrinsics: %d views, RMS reprojection %.3f px", len(result.used), result.rms)
    return result, recorded


def _turntable(config: ScannerConfig, session: Path, options: CalibrateOptions, sim: Any,
               camera: CameraModel | None, seconds: dict[str, float]) -> tuple[RigCalibration, PatternSpec]:
    spec = options.pattern
    t0 = time.perf_counter()
    if options.replay is not None:
        session = options.replay
    elif sim is not None:
        target = spec.target()
        lift = STAND_LIFT_MM if options.origin_height is None else options.origin_height - target.bottom
        if lift < 0:
            raise ConfigError(f"--origin-height: the simulated {spec.kind}'s origin is {target.bottom:g} mm above "
                              f"its plate's bottom edge; expected at least that, got {options.origin_height:g}")
        simulated_turntable(config, sim, session, spec=spec, lift=lift, progress=options.progress)
    else:
        if options.origin_height is None:
            raise ConfigError("--origin-height: expected the height (mm) of the pattern origin above the platform "
                              "(chessboard: its first inner corner; ChArUco: its outer top-left corner)")
        stand = {"origin_height_mm": options.origin_height}
        real_turntable(config, session, spec=spec, stand=stand, progress=options.progress)
    seconds["capture_turntable"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    views, recorded, facts = turntable_views_from_session(session)
    height = options.origin_height if options.origin_height is not None and sim is None else facts.get("origin_height_mm")
    if height is None:
        raise ConfigError("--origin-height: the recording does not say the pattern origin's height; give it (mm)")
    if camera is None:
        raise ConfigError("--replay of a turntable recording needs the intrinsics: give --camera-calibration FILE")
    cal = calibrate_rig(camera, views, recorded.pattern(origin_height=float(height)), detection=config.detection)
    seconds["turntable"] = time.perf_counter() - t1
    lasers = ", ".join(f"{k}: spread {v['spread_mm']:.3f} mm" for k, v in cal.report["lasers"].items())
    log.info("turntable: %d views, circle RMS %.3f mm; lasers %s", cal.report["views"],
             cal.report["turntable"]["circle_rms_mm"], lasers)
    return cal, recorded
