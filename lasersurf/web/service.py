"""What the web view does, behind its HTTP routes: rig commands, Adjust, scans, sessions, the config.

:class:`LiveService` joins the stage packages exactly as the command line does - a scan is
:func:`lasersurf.scanning.scan_rig`, a replay :func:`lasersurf.scanning.replay_session`, detection
:class:`lasersurf.detecting.OverlayDetector` - and adds only what a live view needs: one job at a
time on a thread, the live cloud consumer, and the safety rules (lasers and motor off when a
scan is stopped, when the controlling page goes away, when the server exits).

Scans and replays go to ``data_dir/NAME/`` (the command line's output folder layout); the
Sessions page lists every ``data_dir/*/session``.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from lasersurf.acquisition import AcquisitionError
from lasersurf.acquisition.session import SessionReader
from lasersurf.config import ConfigError, ScannerConfig, config_from_dict
from lasersurf.config_file import save_config
from lasersurf.detecting import OverlayDetector
from lasersurf.fitting import FittingError
from lasersurf.scanning import ScanFailedError, recorded_config, reconstruction_config, replay_session, scan_rig
from lasersurf.session_info import info_lines
from lasersurf.simulators import SimulatorError
from lasersurf.triangulation import TriangulationError
from lasersurf.web.adjust import BACKGROUNDS, AdjustStream
from lasersurf.web.hub import Hub
from lasersurf.web.live_cloud import LiveCloud
from lasersurf.web.rig import LiveRig, RigBusyError, RigCommandError

log = logging.getLogger("lasersurf")

USER_ERRORS = (AcquisitionError, TriangulationError, FittingError, SimulatorError, ConfigError, RigCommandError)
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
OUTPUT_SKIP = ("session/frames",)  # downloads list: not the hundreds of frame PNGs (the session's zip has them)
JOB_JOIN_S = 120.0


class ServiceError(ValueError):
    """A request the service refuses (bad name, nothing to stop, a job already running...)."""


@dataclass(eq=False)
class Job:
    """A scan, resumed scan or replay running (or finished) on its own thread."""

    kind: str
    name: str
    outdir: Path
    session: Path
    live: LiveCloud
    stop: threading.Event = field(default_factory=threading.Event)
    state: str = "running"  # running, stopping, done, stopped, failed
    message: str = ""
    report: dict[str, Any] | None = None
    thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        return self.state in ("running", "stopping")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "state": self.state, "message": self.message,
                "session": self.session.name if self.session.parent == self.outdir else str(self.session),
                "progress": self.live.progress(), "report": self.report,
                "resumable": self.kind != "replay" and self.state in ("stopped", "failed")}


class LiveService:
    """The web view's state and actions.

    Parameters
    ----------
    rig : LiveRig
    config : ScannerConfig
        The configuration (``--config``); Adjust changes its detection, crop and exposure.
    data_dir : Path
        Where scans and replays are written, one folder each.
    config_path : Path, optional
        The file Save writes to by default (``--config``).
    hub : Hub, optional
    max_fps : float
        Cap of the Adjust stream's frame rate.
    wall_time : callable
        Wall-clock seconds (names of new scans).
    """

    def __init__(self, rig: LiveRig, config: ScannerConfig, *, data_dir: Path, config_path: Path | None = None,
                 hub: Hub | None = None, max_fps: float = 15.0, wall_time: Callable[[], float] = time.time) -> None:
        self.rig = rig
        self.config = config
        self.data_dir = Path(data_dir)
        self.config_path = config_path
        self.hub = hub or Hub()
        self.wall_time = wall_time
        self.job: Job | None = None
        self._closed = False
        self._jobs_lock = threading.Lock()
        self.adjust = AdjustStream(rig, self.hub, OverlayDetector(config, rig.rig), max_fps=max_fps,
                                   active=self._adjust_wanted)
        self.data_dir.mkdir(parents=True, exist_ok=True)

    def start(self) -> None:
        self.adjust.start()

    def _adjust_wanted(self) -> bool:
        return self.hub.controller_on_adjust and (self.job is None or not self.job.active or self.job.kind == "replay")

    # ------------------------------------------------------------------ state

    def snapshot(self) -> dict[str, Any]:
        """Everything a page shows on arrival (JSON types)."""
        info = dataclasses.asdict(self.rig.info())
        cfg = self.config
        return {
            "rig": info,
            "state": self.rig.state(),
            "adjust": {**self.adjust.settings.to_dict(), "detection": cfg.detection.to_dict(),
                       "crop": cfg.crop.to_dict(), "exposure_s": cfg.plan.exposure_s,
                       "mask_to_crop": cfg.reconstruction.mask_to_crop, "fps_cap": self.adjust.max_fps},
            "plan": {"steps": cfg.plan.step_count, "lasers": list(cfg.plan.lasers),
                     "background": cfg.plan.background, "step_deg": cfg.plan.step_angle},
            "fit": {"threshold": cfg.fit.threshold},
            "config_path": str(self.config_path) if self.config_path else None,
            "data_dir": str(self.data_dir),
            "job": self.job.to_dict() if self.job else None,
            "controller": self.hub.controller is not None,
        }

    def publish_state(self) -> None:
        self.hub.publish({"type": "state", "state": self.rig.state(), "controller": self.hub.controller is not None})

    # ------------------------------------------------------------------ rig

    def rig_command(self, action: str, body: Mapping[str, Any]) -> dict[str, Any]:
        rig = self.rig
        result: dict[str, Any] = {}
        if action == "laser":
            rig.set_laser(_get(body, "index", int), _get(body, "on", bool))
        elif action == "motor":
            rig.set_motor(_get(body, "on", bool))
        elif action == "turn":
            result["angle_deg"] = rig.turn(_get(body, "degrees", float))
        elif action == "sensor":
            result["value"] = rig.light_sensor(_get(body, "channel", int, default=0))
        elif action == "camera":
            if body.get("device") is not None:
                rig.choose_camera(_get(body, "device", str))
            settings = rig.configure_camera(exposure_s=_get(body, "exposure_s", float, default=None),
                                            gain=_get(body, "gain", float, default=None))
            result["settings"] = settings.to_dict()
        elif action == "safe":
            result["problems"] = rig.safe()
        else:
            raise ServiceError(f"rig action: expected laser, motor, turn, sensor, camera or safe, got {action!r}")
        self.publish_state()
        return {**result, "state": rig.state()}

    def snapshot_jpeg(self) -> bytes:
        ok, jpeg = cv2.imencode(".jpg", self.rig.picture(), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise ServiceError("the picture could not be encoded as JPEG")
        return jpeg.tobytes()

    # ------------------------------------------------------------------ adjust and config

    def set_adjust(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """Change what Adjust shows and the detection / crop / exposure options (validated as the loader does)."""
        known = {"laser", "background", "detection", "crop", "exposure_s", "mask_to_crop"}
        unknown = set(body) - known
        if unknown:
            raise ServiceError(f"adjust: unknown keys {sorted(unknown)}; expected some of {sorted(known)}")
        cfg = self.config
        tables: dict[str, Any] = {}
        if "detection" in body:
            tables["detection"] = {**cfg.detection.to_dict(), **_table(body, "detection")}
            if tables["detection"].get("roi") is None:
                tables["detection"].pop("roi", None)
        if "crop" in body:
            tables["crop"] = {**cfg.crop.to_dict(), **_table(body, "crop")}
        if "exposure_s" in body:
            plan = cfg.plan.to_dict()
            plan.pop("exposure_s", None)
            if body["exposure_s"] is not None:
                plan["exposure_s"] = body["exposure_s"]
            tables["plan"] = plan
        if "mask_to_crop" in body:
            tables["reconstruction"] = {**dataclasses.asdict(cfg.reconstruction), "mask_to_crop": body["mask_to_crop"]}
            if tables["reconstruction"]["heights"] is None:
                del tables["reconstruction"]["heights"]
        new = config_from_dict(tables, source="adjust") if tables else None
        laser = _get(body, "laser", int, default=self.adjust.settings.laser)
        if laser not in self.rig.lasers:
            raise RigCommandError(f"adjust: laser: expected one of {list(self.rig.lasers)}, got {laser}")
        background = _get(body, "background", str, default=self.adjust.settings.background)
        if background not in BACKGROUNDS:
            raise ServiceError(f"adjust: background: expected one of {', '.join(BACKGROUNDS)}, got {background!r}")
        if new is not None:
            changes = {name: getattr(new, name) for name in tables}
            self.config = dataclasses.replace(cfg, **changes)
            if "plan" in tables and self.config.plan.exposure_s is not None:
                self.rig.configure_camera(exposure_s=self.config.plan.exposure_s)
            self.adjust.set_detector(OverlayDetector(self.config, self.rig.rig))
        self.adjust.set_settings(laser=laser, background=background)
        snap = self.snapshot()["adjust"]
        self.hub.publish({"type": "adjust", "adjust": snap})
        return snap

    def save_config(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """Write the Adjust values (detection, crop, exposure, mask) to the config file; returns its path."""
        name = body.get("name")
        if name is None:
            if self.config_path is None:
                path = self.data_dir / "lasersurf.toml"
            else:
                path = self.config_path
        else:
            if not isinstance(name, str) or not NAME.match(name) or not name.endswith(".toml"):
                raise ServiceError(f"save: name: expected a file name ending in .toml (letters, digits, . _ -), "
                                   f"got {name!r}; it is written in {self.data_dir}")
            path = self.data_dir / name
        cfg = self.config
        detection = cfg.detection.to_dict()
        detection.setdefault("roi", None)  # no ROI: the key goes from the file
        changes: dict[str, dict[str, Any]] = {
            "detection": detection,
            "crop": cfg.crop.to_dict(),
            "plan": {"exposure_s": cfg.plan.exposure_s},
            "reconstruction": {"mask_to_crop": cfg.reconstruction.mask_to_crop},
        }
        if self.rig.simulated is None:
            changes["camera"] = {"exposure_s": cfg.plan.exposure_s or cfg.camera.exposure_s}
        else:  # the simulated rig the values were adjusted on: lasersurf scan --simulate --config FILE
            changes["simulation"] = dataclasses.asdict(cfg.simulation)
        written = save_config(path, changes)
        if written.detection != cfg.detection or written.crop != cfg.crop:
            raise ServiceError(f"{path}: the written file does not give the adjusted values back")
        log.info("adjusted detection, crop and exposure saved to %s", path)
        return {"path": str(path)}

    # ------------------------------------------------------------------ jobs

    def _new_job(self, kind: str, name: str, outdir: Path, session: Path, config: ScannerConfig) -> Job:
        live = LiveCloud(reconstruction_config(config), self._publish_points,
                         rig=None if kind == "replay" else self.rig.rig, job=name)
        job = Job(kind=kind, name=name, outdir=outdir, session=session, live=live)
        with self._jobs_lock:
            if self.job is not None and self.job.active:
                raise RigBusyError(f"a {self.job.kind} is running ({self.job.name}); stop it or wait for its end")
            self.job = job
        return job

    def _publish_points(self, header: dict[str, Any], payload: bytes) -> None:
        if header["type"] == "points":
            self.hub.publish_binary("points", header, payload)
        else:
            self.hub.publish(header)

    def _name(self, given: Any, prefix: str) -> str:
        if given is not None:
            if not isinstance(given, str) or not NAME.match(given):
                raise ServiceError(f"name: expected letters, digits, '.', '_', '-' (up to 64), got {given!r}")
            if (self.data_dir / given).exists():
                raise ServiceError(f"name: {given!r} exists in {self.data_dir}; choose another")
            return given
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(self.wall_time()))
        name, n = f"{prefix}-{stamp}", 2
        while (self.data_dir / name).exists():
            name, n = f"{prefix}-{stamp}-{n}", n + 1
        return name

    def start_scan(self, body: Mapping[str, Any]) -> dict[str, Any]:
        if self.rig.rig is None:
            raise ConfigError("a real rig needs its calibration to scan: start the server with --calibration rig.toml")
        config = self.config
        steps = _get(body, "steps", int, default=None)
        if steps is not None:
            config = config.override("plan", steps_per_revolution=steps)
        name = self._name(body.get("name"), "scan")
        outdir = self.data_dir / name
        job = self._new_job("scan", name, outdir, outdir / "session", config)
        outdir.mkdir(parents=True)
        self._run(job, lambda: self._scan(job, config, resume=None, confirm_reset=False))
        return job.to_dict()

    def resume(self, body: Mapping[str, Any]) -> dict[str, Any]:
        name = _get(body, "name", str)
        outdir = self._existing(name)
        session = outdir / "session"
        reader = SessionReader(session)
        if reader.complete:
            raise ServiceError(f"{name}: the scan finished successfully; nothing to resume")
        confirm = _get(body, "confirm_reset", bool, default=False)
        config = self.config.override("plan", **reader.plan.to_dict())  # the scan's own plan (a resume checks it)
        job = self._new_job("resume", name, outdir, session, config)
        self._run(job, lambda: self._scan(job, config, resume=session, confirm_reset=confirm))
        return job.to_dict()

    def replay(self, body: Mapping[str, Any]) -> dict[str, Any]:
        """Reprocess a recorded session with its recorded options or the current ones (and a fit threshold)."""
        source = _get(body, "name", str)
        reader = SessionReader(self._existing(source) / "session")
        options = _get(body, "options", str, default="recorded")
        if options not in ("recorded", "current"):
            raise ServiceError(f"replay: options: expected 'recorded' or 'current', got {options!r}")
        config = recorded_config(reader) if options == "recorded" else self.config
        threshold = _get(body, "threshold", float, default=None)
        if threshold is not None:
            config = config.override("fit", threshold=threshold)
        name = self._name(body.get("output"), f"{source}-replay")
        outdir = self.data_dir / name
        job = self._new_job("replay", name, outdir, reader.directory, config)
        outdir.mkdir(parents=True)

        def work() -> dict[str, Any]:
            return replay_session(reader, outdir, config, consumers=[job.live])

        self._run(job, work)
        return job.to_dict()

    def stop(self) -> dict[str, Any]:
        job = self.job
        if job is None or not job.active:
            raise ServiceError("stop: no scan is running")
        if job.kind == "replay":
            raise ServiceError("stop: a replay cannot be stopped (it ends by itself, nothing is captured)")
        job.stop.set()
        job.state = "stopping"
        self.hub.publish({"type": "job", "job": job.to_dict()})
        return job.to_dict()

    def _scan(self, job: Job, config: ScannerConfig, *, resume: Path | None, confirm_reset: bool) -> dict[str, Any]:
        rig = self.rig
        with rig.hold(f"{job.kind} {job.name}"):
            if resume is None:
                rig.board.connect()  # the table's position now is the scan's origin, as for lasersurf scan
            model = rig.rig
            assert model is not None  # scan() refuses a rig without its calibration
            try:
                return scan_rig(config, job.outdir, board=rig.board, camera=rig.camera, clock=rig.clock,
                                rig_dict=model.to_dict(), rig=model, simulated=rig.simulated, resume=resume,
                                confirm_reset=confirm_reset, progress=False, stop=job.stop, consumers=[job.live])
            finally:
                problems = rig.safe()
                for p in problems:
                    log.error("after the scan: %s", p)

    def _run(self, job: Job, work: Callable[[], dict[str, Any]]) -> None:
        def target() -> None:
            try:
                job.report = work()
                job.state, job.message = "done", f"outputs in {job.outdir}"
            except ScanFailedError as exc:
                job.state = "stopped" if job.stop.is_set() else "failed"
                job.message = str(exc)
            except USER_ERRORS + (RigBusyError, ServiceError) as exc:
                job.state, job.message = "failed", str(exc)
            except Exception as exc:  # a bug: say it on the page, keep the server up
                log.exception("%s %s failed", job.kind, job.name)
                job.state, job.message = "failed", f"{type(exc).__name__}: {exc}"
            log.info("%s %s: %s (%s)", job.kind, job.name, job.state, job.message)
            self.hub.publish({"type": "job", "job": job.to_dict()})
            self.publish_state()
            self.adjust.wake()

        job.thread = threading.Thread(target=target, name=f"job-{job.name}", daemon=True)
        self.hub.publish({"type": "job", "job": job.to_dict()})
        job.thread.start()

    def live_cloud(self) -> tuple[dict[str, Any], bytes] | None:
        return self.job.live.cloud() if self.job is not None else None

    # ------------------------------------------------------------------ sessions and files

    def _existing(self, name: Any) -> Path:
        if not isinstance(name, str) or not NAME.match(name) or not (self.data_dir / name).is_dir():
            raise ServiceError(f"name: no scan {name!r} in {self.data_dir}")
        return self.data_dir / name

    def sessions(self) -> list[dict[str, Any]]:
        """Every ``data_dir/*/session``: its ``lasersurf info`` lines and what can be done with it."""
        out = []
        for session in sorted(self.data_dir.glob("*/session/session.jsonl")):
            folder = session.parent.parent
            entry: dict[str, Any] = {"name": folder.name, "outputs": self.outputs(folder.name)}
            try:
                reader = SessionReader(session.parent)
                entry.update(lines=info_lines(reader), complete=reader.complete, events=len(reader.events),
                             steps=reader.plan.step_count)
            except USER_ERRORS as exc:
                entry.update(lines=[f"session {session.parent}", f"  unreadable: {exc}"], complete=False, events=0)
            out.append(entry)
        return out

    def outputs(self, name: str) -> list[dict[str, Any]]:
        folder = self._existing(name)
        files = []
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            rel = path.relative_to(folder).as_posix()
            if rel.startswith(OUTPUT_SKIP) or path.name.startswith("."):
                continue
            files.append({"path": rel, "bytes": path.stat().st_size})
        return files

    def output_file(self, name: str, rel: str) -> Path:
        folder = self._existing(name).resolve()
        path = (folder / rel).resolve()
        if folder not in path.parents or not path.is_file():
            raise ServiceError(f"{name}/{rel}: no such output file")
        return path

    # ------------------------------------------------------------------ pages coming and going

    def controller_left(self) -> None:
        """The controlling page went away: stop a running scan; lasers and motor off."""
        job = self.job
        if job is not None and job.active and job.kind != "replay":
            log.warning("the controlling page went away during %s %s: stopping it", job.kind, job.name)
            job.stop.set()
            job.state = "stopping"
            self.hub.publish({"type": "job", "job": job.to_dict()})
        else:
            try:
                for p in self.rig.safe():
                    log.error("controller left: %s", p)
            except RigBusyError:
                pass
        self.adjust.wake()
        self.publish_state()

    def shutdown(self) -> None:
        """Stop a scan and wait for it, stop the Adjust stream, lasers and motor off, close the rig (once)."""
        if self._closed:
            return
        self._closed = True
        job = self.job
        if job is not None and job.active:
            job.stop.set()
            if job.thread is not None:
                job.thread.join(timeout=JOB_JOIN_S)
        self.adjust.stop()
        self.rig.close()
        log.info("rig closed: lasers and motor off")


def _get(body: Mapping[str, Any], key: str, kind: type, *, default: Any = ...) -> Any:
    """``body[key]`` as ``kind`` (JSON numbers for float), or ``default``; a clear error otherwise."""
    if key not in body or body[key] is None:
        if default is ...:
            raise ServiceError(f"{key}: a value is required")
        return default
    value = body[key]
    if kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ServiceError(f"{key}: expected {'a number' if kind in (int, float) else kind.__name__}, got {value!r}")
    return value


def _table(body: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = body[key]
    if not isinstance(value, dict):
        raise ServiceError(f"{key}: expected an object of options, got {value!r}")
    return value
