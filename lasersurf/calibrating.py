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
import tomllib
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lasersurf.acquisition.board import open_board
from lasersurf.acquisition.calibration_plan import held_views_plan, turntable_plan
from lasersurf.acquisition.camera import CameraSettings, OpenCVCamera
from lasersurf.acquisition.documents import Event, Start, Stop
from lasersurf.acquisition.runner import SOFTWARE, ScanRunner, software_version
from lasersurf.acquisition.session import SessionReader, SessionRecorder, encode_frame, frame_name
from lasersurf.config import ConfigError, ScannerConfig
from lasersurf.fitting_outputs import write_report
from lasersurf.triangulation.calibration import (
    CharucoPattern,
    ChessboardPattern,
    IntrinsicsResult,
    Pattern,
    RigCalibration,
    TurntableView,
    calibrate_intrinsics,
    calibrate_rig,
)
from lasersurf.triangulation.rig import CameraModel, RigModel, RigModelError

log = logging.getLogger("lasersurf")

KINDS = ("intrinsics", "lasers", "platform", "all")
STAND_OFFSET_MM = 25.0
"""The simulated pattern's printed face stands this far in front of the axis (toward the camera)."""
STAND_LIFT_MM = 2.0
"""Height of the simulated plate's bottom edge above the platform (its stand), mm."""
HELD_EXPOSURE = 4.0
"""Simulated held views are exposed this many times longer than scan frames."""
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


# ---------------------------------------------------------------------------------------------- files


def load_camera(path: Path) -> CameraModel:
    """The ``[camera]`` table of a rig model or camera TOML (``rig.toml``, ``camera.toml``)."""
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    if not isinstance(doc.get("camera"), dict):
        raise ConfigError(f"{path}: expected a [camera] table (a rig.toml or camera.toml of lasersurf calibrate)")
    try:
        return CameraModel.from_dict(doc["camera"])
    except RigModelError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_rig(path: Path) -> RigModel | None:
    """The whole rig model in a TOML file, or None when it holds only a camera."""
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    if "laser" not in doc and "platform" not in doc:
        return None
    try:
        return RigModel.from_dict(doc)
    except RigModelError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def camera_toml(camera: CameraModel) -> str:
    """The ``[camera]`` table of the rig model's TOML format."""
    d = camera.to_dict()

    def value(v: Any) -> str:
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(int(v))

    lines = ["# lasersurf camera intrinsics (the [camera] table of a rig model)", "", "[camera]"]
    lines += [f"{k} = {value(d[k])}" for k in ("width", "height", "matrix", "distortion")]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------- sessions


def record_held_views(frames: Sequence[np.ndarray], directory: Path, *, pattern: PatternSpec,
                      camera: dict[str, Any], timestamps: Sequence[float] | None = None) -> Path:
    """Record held-pattern views as a session (Start, one laser-off Event per view, Stop).

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8
        BGR views.
    directory : Path
        The new session directory.
    pattern : PatternSpec
    camera : dict
        Description of the camera for the start document.
    timestamps : sequence of float, optional
        Capture time of each view (default 0, 1, 2, ...).
    """
    recorder = SessionRecorder(directory)
    plan = held_views_plan(len(frames))
    h, w = frames[0].shape[:2]
    recorder(Start(uid=uuid.uuid4().hex, time=time.time(), plan=plan.to_dict(),
                   board={"name": "none (held views, the table does not move)"},
                   camera={"width": int(w), "height": int(h), **camera},
                   calibration={"procedure": "intrinsics", "pattern": pattern.to_dict()},
                   software={"name": SOFTWARE, "version": software_version()}))
    for i, frame in enumerate(frames):
        png, digest = encode_frame(np.ascontiguousarray(frame))
        stamp = float(timestamps[i]) if timestamps is not None else float(i)
        recorder(Event(seq=i + 1, step=i, laser=0, commanded_deg=0.0, angle_deg=0.0, frame=frame_name(i, 0),
                       sha256=digest, timestamp=stamp, camera={"view": i}, image=frame, png=png))
    recorder(Stop(time=time.time(), exit_status="success", reason="", events=len(frames)))
    return directory


def _procedure(reader: SessionReader, want: str) -> PatternSpec:
    cal = reader.start.calibration or {}
    if cal.get("procedure") != want:
        got = cal.get("procedure", "a scan")
        raise CalibrationSessionError(f"{reader.directory}: expected a recorded {want} calibration, got {got}")
    if not reader.complete:
        raise CalibrationSessionError(f"{reader.directory}: the calibration recording is incomplete (no successful stop)")
    return PatternSpec.from_dict(cal["pattern"])


def held_views_from_session(session: Path) -> tuple[list[np.ndarray], PatternSpec]:
    """The views of a recorded intrinsics session, in view order, and its pattern."""
    reader = SessionReader(session)
    spec = _procedure(reader, "intrinsics")
    return [reader.load(e).image for e in reader.events], spec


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
        background = reader.load(captures[0])
        lasers = {k: reader.load(e).image for k, e in captures.items() if k != 0}
        views.append(TurntableView(background.angle_deg, background.image, lasers))
    return views, spec, dict(reader.start.calibration or {})


# ---------------------------------------------------------------------------------------------- captures


def held_poses(camera: CameraModel, target: Any, views: int, rng: np.random.Generator, *,
               depth: tuple[float, float] = (230.0, 330.0), tilt_deg: tuple[float, float] = (15.0, 45.0),
               margin: float = 8.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (rvec (3,), tvec (3,)) of a held board that together cover the image.

    View ``i`` aims at a cell of a ceil(sqrt(views))^2 grid over the image, at a random depth,
    tilted 15..45 deg about a random in-plane axis and spun by up to 20 deg; the board is slid
    (same depth) until its whole plate is inside the image with ``margin`` px to spare.
    """
    k = camera.K
    w, h = camera.width, camera.height
    x0, y0 = target.origin
    sw, sh = target.size
    plate = np.array([[x0, y0, 0.0], [x0 + sw, y0, 0.0], [x0 + sw, y0 + sh, 0.0], [x0, y0 + sh, 0.0]])
    g = int(np.ceil(np.sqrt(views)))

    def place(r: np.ndarray, u: float, v: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        ray = np.linalg.solve(k, [u, v, 1.0])
        t = ray * z / ray[2] - r @ target.centre
        p = plate @ r.T + t
        return t, p[:, :2] / p[:, 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]

    poses = []
    for i in range(views):
        fu, fv = ((i % g) + 0.5) / g, ((i // g) % g + 0.5) / g
        for _ in range(100):
            u, v = (0.05 + 0.9 * fu) * w, (0.05 + 0.9 * fv) * h
            z = rng.uniform(*depth)
            phi = rng.uniform(0.0, 2 * np.pi)
            tilt = np.radians(rng.uniform(*tilt_deg))
            spin = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(rng.uniform(-20.0, 20.0))]))[0]
            r = cv2.Rodrigues(np.array([np.cos(phi), np.sin(phi), 0.0]) * tilt)[0] @ spin
            for _ in range(4):
                _, pix = place(r, u, v, z)
                u += max(0.0, margin - pix[:, 0].min()) - max(0.0, pix[:, 0].max() - (w - 1 - margin))
                v += max(0.0, margin - pix[:, 1].min()) - max(0.0, pix[:, 1].max() - (h - 1 - margin))
            t, pix = place(r, u, v, z)
            lo, hi = margin / 2, np.array([w - 1, h - 1]) - margin / 2
            if (pix >= lo).all() and (pix <= hi).all():
                poses.append((cv2.Rodrigues(r)[0].ravel(), t))
                break
    return poses


def simulated_held_views(sim: Any, spec: PatternSpec, views: int, *, seed: int) -> list[np.ndarray]:
    """Frames of the pattern held in front of the simulated camera (nothing else in view)."""
    from lasersurf.simulators.renderer import Renderer
    from lasersurf.simulators.scene import Scene
    from lasersurf.simulators.targets import held

    target = spec.target()
    rng = np.random.default_rng(seed)
    frames = []
    for rvec, tvec in held_poses(sim.rig.camera, target, views, rng):
        renderer = Renderer(Scene(object=None, platform=None, background=None, extras=(held(target, rvec, tvec),)), sim)
        frames.append(renderer.expose(renderer.render_linear(0.0), rng, exposure=HELD_EXPOSURE * sim.params.exposure))
    return frames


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
    from lasersurf.acquisition.clock import SystemClock

    board_cfg, cam_cfg = config.board, config.camera
    if board_cfg.port is None:
        raise ConfigError("no board port: give --port (e.g. /dev/ttyUSB0) or [board] port in the configuration")
    clock = SystemClock()
    camera = OpenCVCamera(cam_cfg.device, clock=clock, stale_frames=cam_cfg.stale_frames, rotation=cam_cfg.rotation)
    camera.open()
    try:
        camera.configure(CameraSettings(width=cam_cfg.width, height=cam_cfg.height, exposure=cam_cfg.exposure_s))
        board = open_board(board_cfg.port, baudrate=board_cfg.baudrate, timeout=board_cfg.reply_timeout_s, clock=clock)
        with board:
            capture_turntable(config, session, spec=spec, stand=stand, board=board, camera=camera, clock=clock,
                              progress=progress)
    finally:
        camera.close()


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


# ---------------------------------------------------------------------------------------------- errors


def intrinsics_errors(camera: CameraModel, true: CameraModel) -> dict[str, Any]:
    """Focal lengths (%), principal point (px) and distortion coefficients against the truth."""
    return {
        "focal_pct": [100.0 * abs(camera.fx / true.fx - 1.0), 100.0 * abs(camera.fy / true.fy - 1.0)],
        "principal_point_px": float(math.hypot(camera.cx - true.cx, camera.cy - true.cy)),
        "distortion_max_abs": float(np.abs(camera.dist[:5] - true.dist[:5]).max()),
    }


def rig_errors(rig: RigModel, true: RigModel) -> dict[str, Any]:
    """Laser normals (deg) and offsets at the true platform centre (mm), axis (deg), centre (mm)."""
    centre = true.platform.t
    lasers = {}
    for laser in rig.lasers:
        t = true.laser(laser.index)
        n, nt = np.array(laser.normal), np.array(t.normal)
        foot = centre - (nt @ centre - t.d) * nt  # the true plane's point nearest the platform centre
        lasers[str(laser.index)] = {
            "normal_deg": float(np.degrees(np.arccos(min(1.0, abs(float(n @ nt)))))),
            "offset_mm": abs(float(n @ foot - laser.d)),
        }
    axis = float(np.degrees(np.arccos(min(1.0, float(rig.platform.axis @ true.platform.axis)))))
    return {"lasers": lasers, "platform": {"axis_deg": axis, "centre_mm": float(np.linalg.norm(rig.platform.t - centre))}}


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

        sim = ciclop() if config.simulation.preset == "ciclop" else ciclop_small()
        if config.simulation.noise == "none":
            sim = sim.with_params(noise_sigma=0.0)
    outdir.mkdir(parents=True, exist_ok=True)
    base = options.camera_calibration
    if kind == "all" and base is not None:
        raise ConfigError("calibrate all: calibrates the camera itself; do not give --camera-calibration")
    if kind == "all" and options.replay is not None:
        raise ConfigError("--replay: a recording holds one procedure; replay it with intrinsics, lasers or platform")
    report: dict[str, Any] = {"kind": kind, "simulated": sim is not None}
    seconds: dict[str, float] = {}
    camera: CameraModel | None = None
    if sim is not None:
        truth = outdir / "ground_truth"
        truth.mkdir(exist_ok=True)
        sim.rig.to_toml(truth / "rig.toml")
        report["simulation"] = {"preset": config.simulation.preset, "noise": config.simulation.noise,
                                "seed": config.simulation.seed}

    if kind in ("intrinsics", "all"):
        session = outdir / ("session" if kind == "intrinsics" else "session-intrinsics")
        intr, spec = _intrinsics(config, session, options, sim, seconds)
        camera = intr.camera
        (outdir / "camera.toml").write_text(camera_toml(camera), encoding="utf-8")
        report["intrinsics"] = {**intr.report(), "pattern": spec.to_dict(), "session": str(options.replay or session)}
        if sim is not None:
            report.setdefault("errors", {})["intrinsics"] = intrinsics_errors(camera, sim.rig.camera)
    if kind != "intrinsics":
        base_rig = None
        if camera is None:
            if base is not None:
                camera, base_rig = load_camera(base), load_rig(base)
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
            log.info("rendering %d held views of the %s", options.views, spec.kind)
            frames = simulated_held_views(sim, spec, options.views, seed=config.simulation.seed)
            record_held_views(frames, session, pattern=spec, camera={"type": "SimulatedCamera"})
        elif options.frames is not None:
            frames, stamps, names = photo_views(options.frames)
            record_held_views(frames, session, pattern=spec, camera={"type": "photos", "source": options.frames},
                              timestamps=stamps)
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
