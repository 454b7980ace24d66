"""Wiring of a scan: rig -> runner (recorder + live reconstruction) -> cloud, grid -> surface.

The same :class:`Reconstruction` consumer processes a live scan and a replayed session, so a
replay of a recording gives exactly the live result.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d

from lasersurf.acquisition.board import STEPS_PER_REV
from lasersurf.acquisition.documents import Document, DocumentRouter, Event, SessionError, Start, Stop
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.acquisition.resume import check_resumable, resume_scan
from lasersurf.acquisition.runner import ScanError, ScanResult, ScanRunner, TerminatedError
from lasersurf.acquisition.session import SessionReader, SessionRecorder, replay, session_uid
from lasersurf.config import ConfigError, ScannerConfig, config_from_dict
from lasersurf.devices import open_rig
from lasersurf.fitting import Grid
from lasersurf.fitting.surface_io import write_mesh
from lasersurf.fitting.atomic_file import atomic_path
from lasersurf.loader import dump
from lasersurf.output_folder import OutputFolder, claim, scan_owner
from lasersurf.fitting_outputs import fit_grid, write_report
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.grid_builder import GridBuilder, ReconstructionConfig
from lasersurf.triangulation.known_object import KnownObject, check_known_object
from lasersurf.triangulation.meshing import MeshingError, PoissonMesh, poisson_mesh
from lasersurf.triangulation.normals import grid_normals
from lasersurf.triangulation.rig import RigModel

log = logging.getLogger("lasersurf")


class ReconstructionError(TriangulationError):
    """A session that cannot be reconstructed (no rig model, nothing seen)."""


class Reconstruction(DocumentRouter):
    """Consumer of session documents feeding a :class:`GridBuilder` (live and on replay).

    Parameters
    ----------
    config : ReconstructionConfig
    rig : RigModel, optional
        The calibration to use; default the rig model in the start document.
    """

    def __init__(self, config: ReconstructionConfig, rig: RigModel | None = None) -> None:
        self.config = config
        self.rig = rig
        self.builder: GridBuilder | None = None
        self.plan: ScanPlan | None = None
        self.events = 0
        self.seconds = 0.0

    def __call__(self, doc: Document) -> None:
        began = time.perf_counter()
        super().__call__(doc)
        self.seconds += time.perf_counter() - began

    def start(self, doc: Start) -> None:
        if self.rig is None:
            if doc.rig is None:
                raise ReconstructionError("the session has no rig model: give a calibration (--calibration rig.toml)")
            self.rig = RigModel.from_dict(doc.rig)
        # the board reports whole motor steps: a full turn is even to within one of them
        steps_per_rev = int(doc.board.get("steps_per_rev", STEPS_PER_REV))
        self.builder = GridBuilder(self.rig, self.config, steps_per_rev=steps_per_rev)
        self.plan = ScanPlan.from_dict(doc.plan)

    def event(self, doc: Event) -> None:
        if self.builder is None:
            raise ReconstructionError("an event came before the start document")
        if doc.image is None:
            raise ReconstructionError(f"event {doc.seq} came without its frame")
        self.builder.add(doc.step, doc.angle_deg, doc.laser, doc.image)
        self.events += 1


def reconstruction_config(config: ScannerConfig) -> ReconstructionConfig:
    return ReconstructionConfig(
        detection=config.detection, crop=config.crop, mask_to_crop=config.reconstruction.mask_to_crop
    )


def finish(
    recon: Reconstruction, outdir: Path, config: ScannerConfig, *, scan: dict[str, Any],
    truth: o3d.geometry.TriangleMesh | None = None,
) -> dict[str, Any]:
    """Cloud and grids, the fitted surface and the report, from a reconstruction that has all captures."""
    builder = recon.builder
    if builder is None or not builder.lasers:
        raise ReconstructionError("the session holds no laser capture to reconstruct")
    t0 = time.perf_counter()
    heights = config.reconstruction.heights
    written = builder.write(outdir, heights=heights)
    cloud, _, laser_of = builder.cloud()
    if len(cloud) == 0:
        raise ReconstructionError("no laser line was found in any frame (check the exposure and detection threshold)")
    grid = builder.merged_grid(heights=heights)
    plan = recon.plan
    assert plan is not None  # set by the start document, which came before the captures
    scan = {
        **scan,
        "steps": plan.step_count,  # the recorded plan's, live and on replay alike
        "lasers": list(plan.lasers),
        "points_per_laser": {str(k): int((laser_of == k).sum()) for k in builder.lasers},
        "grid": {"rows": grid.shape[0], "cols": grid.shape[1], "periodic": grid.periodic},
    }
    seconds = {"reconstruction": recon.seconds + time.perf_counter() - t0}
    t1 = time.perf_counter()
    result, fit_report = fit_grid(
        grid, outdir, input_path=str(written["grid"]), options=config.fit, cloud=cloud, step_file=config.output.step,
        close=config.output.close,
    )
    seconds["fit"] = time.perf_counter() - t1
    report: dict[str, Any] = {"scan": scan, "fit": fit_report}
    normals, from_neighbours = builder.normals()
    scan["cloud"] = {"normals_from_neighbours": round(float(np.mean(from_neighbours)), 4),
                     "colours": builder.colour_report()}
    mesh = None
    if config.output.poisson:
        t2 = time.perf_counter()
        mesh = write_poisson(outdir, cloud, normals, depth=config.output.poisson_depth, trim=config.output.poisson_trim)
        report["poisson"] = {"file": POISSON_FILE, **mesh.report()}
        seconds["poisson"] = time.perf_counter() - t2
    scan["seconds"] = {**scan.get("seconds", {}), **seconds}
    if config.output.check is not None:
        report["check"] = check_known_object(cloud, normals, KnownObject.parse(config.output.check))
    if truth is not None:
        report["accuracy"] = accuracy(truth, cloud, result.tessellate()[0],
                                      poisson=mesh.vertices if mesh is not None else None)
    write_report(outdir, report)
    return report


POISSON_FILE = "mesh_poisson.ply"


def write_poisson(outdir: Path, points: np.ndarray, normals: np.ndarray, *, depth: int,
                  trim: float = 0.02) -> PoissonMesh:
    """``mesh_poisson.ply``: the Poisson mesh of the oriented cloud (written atomically)."""
    mesh = poisson_mesh(points, normals, depth=depth, trim=trim)
    write_mesh(mesh.vertices, mesh.triangles, outdir / POISSON_FILE)
    return mesh


def check_grid_poisson(grid: Grid) -> None:
    """Raise :class:`MeshingError` unless :func:`write_grid_poisson` can mesh ``grid`` (before anything is written)."""
    if grid.viewpoints is None:
        raise MeshingError("--poisson: this grid has no viewpoints to orient its normals by (the grid.npz of a "
                           "lasersurf scan has them); fit without --poisson")


def write_grid_poisson(outdir: Path, grid: Grid, *, depth: int = 8) -> PoissonMesh:
    """``mesh_poisson.ply`` of a grid's samples, their normals from the grid neighbourhood facing
    the grid's viewpoints (what ``lasersurf fit --poisson`` writes)."""
    check_grid_poisson(grid)
    assert grid.viewpoints is not None
    normals, _ = grid_normals(grid.points, grid.viewpoints, periodic=grid.periodic)
    ok = grid.valid
    return write_poisson(outdir, grid.points[ok], normals[ok], depth=depth)


def accuracy(truth: o3d.geometry.TriangleMesh, cloud: np.ndarray, surface_points: np.ndarray, *,
             poisson: np.ndarray | None = None) -> dict[str, Any]:
    """RMS, 99th percentile and max distance of the cloud, of the surface (its mesh vertices) and
    of the Poisson mesh's vertices to the true object (open3d ray casting)."""
    out: dict[str, Any] = {"units": "mm", "cloud": distance_stats(truth, cloud),
                           "surface": distance_stats(truth, surface_points)}
    if poisson is not None:
        out["poisson"] = distance_stats(truth, poisson)
    return out


def distance_stats(truth: o3d.geometry.TriangleMesh, points: np.ndarray) -> dict[str, Any]:
    """RMS, 99th percentile and max distance of ``points`` (N, 3) to the true object, mm (open3d ray casting)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    query = o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]  # open3d's stubs miss numpy arrays
    d = scene.compute_distance(query).numpy().astype(np.float64)
    return {"rms": float(np.sqrt(np.mean(d**2))), "p99": float(np.quantile(d, 0.99)), "max": float(d.max()),
            "points": int(len(d))}


def scan_part(result: ScanResult, capture_seconds: float) -> dict[str, Any]:
    stop: Stop = result.stop
    return {
        "exit_status": stop.exit_status,
        "reason": stop.reason,
        "events": stop.events,
        "processing_errors": list(result.processing_errors),
        "seconds": {"capture": capture_seconds},
    }


def recorded_config(reader: SessionReader) -> ScannerConfig:
    """The processing options a session was scanned with (defaults for sessions without them)."""
    if reader.start.processing is None:
        return ScannerConfig()
    return config_from_dict(reader.start.processing, source=f"{reader.directory} (recorded options)")


def replay_session(
    reader: SessionReader, outdir: Path, config: ScannerConfig, *, rig: RigModel | None = None,
    consumers: Sequence[Any] = (),
) -> dict[str, Any]:
    """Reprocess a recording (possibly with a new calibration ``rig`` or other options).

    ``consumers`` get the replayed documents too (a live view).
    """
    session = reader.directory
    recon = Reconstruction(reconstruction_config(config), rig)
    t0 = time.perf_counter()
    stop = replay(reader, [recon, *consumers])
    scan = {
        "session": str(session),
        "uid": reader.start.uid,
        "exit_status": stop.exit_status if stop is not None else "interrupted",
        "events": recon.events,
        "seconds": {"replay": time.perf_counter() - t0},
    }
    return finish(recon, outdir, config, scan=scan)


def replay_into(
    session: str | Path, outdir: Path, *, config: ScannerConfig | None = None,
    overrides: Callable[[ScannerConfig], ScannerConfig] | None = None, rig: RigModel | None = None,
    overwrite: bool = False, inputs: Sequence[Path | str | None] = (),
) -> dict[str, Any]:
    """What ``lasersurf replay`` does: reprocess the recording ``session`` into ``outdir`` (created).

    Parameters
    ----------
    session : path
        The session directory (``OUTDIR/session`` of a scan).
    outdir : Path
        Where cloud, grids, surface, mesh, preview and ``report.json`` (last) are written.
    config : ScannerConfig, optional
        The processing options; default the ones recorded in the session.
    overrides : callable, optional
        Applied to that configuration (the command line's options, ``commands.options.Overrides``).
    rig : RigModel, optional
        A new calibration; default the rig model recorded in the session.
    overwrite : bool
        ``outdir`` may hold another scan's outputs: they are removed first
        (:mod:`lasersurf.output_folder`); the session's own outputs are always replaced.
    inputs : sequence of paths
        Files the command reads besides ``session`` (kept by ``overwrite`` when inside ``outdir``).

    Returns
    -------
    dict
        The report (as written to ``report.json``).
    """
    reader = SessionReader(session)
    folder = claim(outdir, scan_owner(reader.start.uid), overwrite=overwrite, inputs=[session, *inputs])
    base = recorded_config(reader) if config is None else config
    config = base if overrides is None else overrides(base)
    return replay_session(reader, folder.prepare(), config, rig=rig)


class ScanFailedError(Exception):
    """The scan ended before its last step (a board, camera or disk fault, a SIGTERM); its stop
    document is recorded and the session is kept for ``--resume`` (exit status 1).

    Attributes
    ----------
    session : Path
        The session directory to resume.
    resumable : bool
        False when every capture is recorded (the fault came after the last): ``replay`` makes the
        outputs, the message says so.
    """

    def __init__(self, message: str, *, session: Path, resumable: bool = True) -> None:
        super().__init__(message)
        self.session = session
        self.resumable = resumable


def all_captured(session: Path) -> bool:
    """Whether every capture of the plan is recorded in ``session`` (nothing is left to resume)."""
    try:
        reader = SessionReader(session)
    except SessionError:
        return False
    return reader.first_incomplete_step() == reader.plan.step_count


class ScanInterruptedError(KeyboardInterrupt):
    """Ctrl-C stopped the scan; its stop document is recorded and the session kept for ``--resume``."""

    def __init__(self, message: str, *, session: Path) -> None:
        super().__init__(message)
        self.session = session


def _run(execute: Callable[[], ScanResult], session: Path) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        result = execute()
    except ScanError as exc:
        if all_captured(session):  # a fault after the last capture (switching off, turning back)
            raise ScanFailedError(f"scan failed after its last capture: {exc.result.stop.reason}; every capture is "
                                  f"recorded in {session}; make the outputs with: lasersurf replay {session} -o "
                                  f"{session.parent}", session=session, resumable=False) from exc
        raise ScanFailedError(f"scan failed: {exc.result.stop.reason}; the recording is kept in {session}",
                              session=session) from exc
    except KeyboardInterrupt as exc:
        if isinstance(exc, TerminatedError):
            raise ScanFailedError(f"scan stopped: {exc}; the recording is kept in {session}", session=session) from None
        raise ScanInterruptedError(f"the recording is kept in {session}", session=session) from None
    if result.stop.exit_status != "success":  # a stop requested through the runner's stop event
        raise ScanFailedError(f"scan {result.stop.exit_status}: {result.stop.reason}; the recording is kept in {session}",
                              session=session)
    part = scan_part(result, time.perf_counter() - t0)
    part["session"] = str(session)
    part["uid"] = session_uid(session)
    for line in result.processing_errors:
        log.warning("live processing failed (%s); reprocessing the recording instead", line)
    return part


def simulated_board_url(port: str | None) -> str | None:
    """The ``sim://`` URL of the simulated board (fault injection: ``sim://horus?reset=40``), on the
    virtual clock unless the URL names one; None for the default mock board."""
    if port is None:
        return None
    if not port.startswith("sim://"):
        raise ConfigError(f"--port {port!r}: a simulated scan (--simulate) runs on the mock board; expected a "
                          "sim:// URL such as 'sim://horus?reset=40' (fault injection) or no --port")
    if "clock=" in port:
        return port
    return port + ("&" if "?" in port else "?") + "clock=virtual"


def write_mesh_file(path: Path, mesh: o3d.geometry.TriangleMesh) -> None:
    """Write a mesh with open3d, atomically; read back before it takes its name, since open3d may
    report success for a file it could not finish (a full disk: RPly prints errors, returns True)."""
    with atomic_path(path) as tmp:
        written = o3d.io.write_triangle_mesh(str(tmp), mesh)  # type: ignore[arg-type]  # stubs miss str paths
        back = o3d.io.read_triangle_mesh(str(tmp)) if written else None  # type: ignore[arg-type]
        if back is None or len(back.vertices) != len(mesh.vertices) or len(back.triangles) != len(mesh.triangles):
            raise OSError(f"{path}: open3d could not write the whole mesh (disk full?)")


def check_resume(session: Path, config: ScannerConfig, *, simulated: bool) -> SessionReader:
    """The session to resume, if it can be: not finished, and recorded with the plan (and, for a
    simulated scan, the simulation) this command asks for, so the new captures match the old."""
    reader = SessionReader(session)
    check_resumable(reader)
    asked = {"plan": config.plan.to_dict()}
    recorded = {"plan": reader.plan.to_dict()}
    options = reader.start.processing or {}
    if simulated and isinstance(options.get("simulation"), dict):
        asked["simulation"] = dump(config.simulation)
        recorded["simulation"] = recorded_config(reader).to_dict()["simulation"]
    for table, want in asked.items():
        have = recorded[table]
        for key in sorted(set(want) | set(have)):
            if want.get(key) != have.get(key):
                raise ConfigError(
                    f"--resume {reader.directory}: the scan was recorded with [{table}] {key} = {have.get(key)!r}, "
                    f"this command asks for {want.get(key)!r}; resume with the options the scan was started with"
                )
    return reader


def output_folder(config: ScannerConfig, outdir: Path, *, resume: Path | None, overwrite: bool,
                  simulated: bool, inputs: Sequence[Path | str | None] = ()) -> OutputFolder:
    """The checked output folder of a scan (:mod:`lasersurf.output_folder`), nothing written yet:
    a new scan's needs no other outputs; a resumed one's may hold its session's own."""
    reader = None if resume is None else check_resume(Path(resume), config, simulated=simulated)
    return claim(outdir, None if reader is None else scan_owner(reader.start.uid), overwrite=overwrite,
                 inputs=[resume, *inputs])


def simulated_scan(
    config: ScannerConfig, outdir: Path, *, resume: Path | None = None, confirm_reset: bool = False,
    progress: bool | None = None, overwrite: bool = False, inputs: Sequence[Path | str | None] = (),
) -> dict[str, Any]:
    """A scan of a built-in object (or mesh file) on the simulated rig, at virtual time.

    The simulated board speaks ``[board] dialect`` (horus-fw, or ``fabscan``), unless ``--port``
    names a ``sim://`` URL. ``outdir`` follows :mod:`lasersurf.output_folder`: nothing is written
    (ground truth included) before the folder, the session to resume and the simulated rig have
    passed their checks; ``overwrite`` keeps the ``inputs`` (files the command reads) inside it.
    """
    folder = output_folder(config, outdir, resume=resume, overwrite=overwrite, simulated=True, inputs=inputs)
    # the rig first: an object or board that cannot be made leaves no output folder
    scanner = open_simulated_scanner(config, connect=resume is None)
    try:
        return scan_rig(config, outdir, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                        rig_dict=scanner.rig_dict(), simulated=scanner, resume=resume, confirm_reset=confirm_reset,
                        progress=progress, folder=folder)
    finally:
        scanner.close()


def open_simulated_scanner(config: ScannerConfig, *, connect: bool = True) -> Any:
    """The simulated scanner of ``config``'s ``[simulation]`` table and ``[board] dialect`` (a
    :class:`SimulatedScanner`)."""
    from lasersurf.simulators.rig_session import simulated_scanner
    from lasersurf.simulators.simrig import ciclop, ciclop_small
    from lasersurf.simulators.webcam import simulation_effects

    sim = config.simulation
    rig = ciclop() if sim.preset == "ciclop" else ciclop_small()
    dialect = "fabscan" if config.board.dialect == "fabscan" else "horus"  # auto: horus-fw
    return simulated_scanner(
        rig=rig, shape=sim.object, object_size=sim.object_size_mm, seed=sim.seed, noise=sim.noise != "none",
        effects=simulation_effects(sim.noise, sim.effects),
        connect=connect, url=simulated_board_url(config.board.port), dialect=dialect,
    )


def scan_rig(
    config: ScannerConfig, outdir: Path, *, board: Any, camera: Any, clock: Any, rig_dict: dict[str, Any],
    rig: RigModel | None = None, simulated: Any = None, resume: Path | None = None, confirm_reset: bool = False,
    progress: bool | None = None, stop: threading.Event | None = None, consumers: Sequence[Any] = (),
    folder: OutputFolder | None = None, overwrite: bool = False,
) -> dict[str, Any]:
    """Scan with an opened board and camera, then reconstruct and fit (what ``scan`` and ``serve`` run).

    Parameters
    ----------
    rig_dict : mapping
        The rig model recorded in the start document.
    rig : RigModel, optional
        The calibration to process with (default: ``rig_dict``).
    simulated : SimulatedScanner, optional
        The simulated scanner ``board`` and ``camera`` belong to: its true object and rig go to
        ``outdir/ground_truth`` and the accuracy against them into the report.
    stop : threading.Event, optional
        Set it to end the scan after the current capture (:class:`ScanFailedError`, session kept).
    consumers : sequence of callables
        Further processing consumers of the scan's documents (a live view).
    folder : OutputFolder, optional
        ``outdir`` as :func:`output_folder` checked it; by default it is checked here, with
        ``overwrite`` (:mod:`lasersurf.output_folder`).
    """
    if folder is None:
        folder = output_folder(config, outdir, resume=resume, overwrite=overwrite, simulated=simulated is not None)
    folder.prepare()
    truth = None
    processing = config.processing_dict()
    if simulated is not None:
        truth_dir = outdir / "ground_truth"
        truth_dir.mkdir(exist_ok=True)
        truth = simulated.renderer.object_mesh(0.0)
        write_mesh_file(truth_dir / "object.ply", truth)
        simulated.sim.rig.to_toml(truth_dir / "rig.toml")
        processing["simulation"] = dump(config.simulation)  # so a resume can check it is the same
    part, recon = _scan(config, outdir, board, camera, clock, rig_dict, resume=resume, confirm_reset=confirm_reset,
                        progress=progress, rig=rig, stop=stop, consumers=consumers, processing=processing)
    if simulated is not None:
        sim = config.simulation
        part["simulated"] = {"preset": sim.preset, "object": sim.object, "object_size_mm": sim.object_size_mm,
                             "noise": sim.noise, "effects": list(sim.effects), "seed": sim.seed, "board": simulated.dialect}
    return finish(recon, outdir, config, scan=part, truth=truth)


def real_scan(
    config: ScannerConfig, outdir: Path, *, rig: RigModel, resume: Path | None = None, confirm_reset: bool = False,
    progress: bool | None = None, overwrite: bool = False, inputs: Sequence[Path | str | None] = (),
) -> dict[str, Any]:
    """A scan with the board and camera of the configuration and a calibrated rig model (``outdir``,
    ``overwrite`` and ``inputs`` as in :func:`simulated_scan`)."""
    folder = output_folder(config, outdir, resume=resume, overwrite=overwrite, simulated=False, inputs=inputs)
    with open_rig(config, connect=resume is None) as devices:
        folder.prepare()  # only once the rig works
        part, recon = _scan(config, outdir, devices.board, devices.camera, devices.clock, rig.to_dict(), resume=resume,
                            confirm_reset=confirm_reset, progress=progress, rig=rig,
                            processing=config.processing_dict())
    return finish(recon, outdir, config, scan=part)


def _scan(
    config: ScannerConfig, outdir: Path, board: Any, camera: Any, clock: Any, rig_dict: dict[str, Any], *,
    resume: Path | None, confirm_reset: bool, progress: bool | None, processing: dict[str, Any],
    rig: RigModel | None = None, stop: threading.Event | None = None, consumers: Sequence[Any] = (),
) -> tuple[dict[str, Any], Reconstruction]:
    recon = Reconstruction(reconstruction_config(config), rig)
    if resume is not None:
        session = Path(resume)
        part = _run(lambda: resume_scan(session, board=board, camera=camera, clock=clock, consumers=[recon, *consumers],
                                        confirm_reset=confirm_reset, progress=progress, stop=stop), session)
    else:
        session = outdir / "session"
        runner = ScanRunner(config.plan, board=board, camera=camera, clock=clock, recorder=SessionRecorder(session),
                            consumers=[recon, *consumers], rig=rig_dict, processing=processing,
                            progress=progress, stop=stop)
        part = _run(runner.run, session)
    if part["processing_errors"]:
        recon = Reconstruction(reconstruction_config(config), rig)
        replay(SessionReader(session), [recon])
    return part, recon
