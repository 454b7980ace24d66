"""Batch tasks: one session to replay, or one object x seed x noise to simulate, into its own folder.

A task is a frozen, picklable description that travels to a Dask worker; :func:`run_task` runs it
there with the same callables as ``lasersurf replay`` (:func:`~lasersurf.scanning.replay_into`)
and ``lasersurf scan --simulate`` (:func:`~lasersurf.scanning.simulated_scan`), so
``OUTDIR/<name>/`` holds exactly what those commands write.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lasersurf.commands.options import Overrides
from lasersurf.config import ConfigError, ScannerConfig
from lasersurf.scanning import replay_into, simulated_scan
from lasersurf.simulators.scene import SHAPES
from lasersurf.triangulation.rig import RigModel

SESSION_DIR = "session"  # what a scan names its recording inside its output folder


@dataclass(frozen=True)
class ReplayTask:
    """Reprocess one recorded session, as ``lasersurf replay SESSION`` does.

    Parameters
    ----------
    name : str
        The output folder's name inside the batch folder.
    session : str
        Absolute path of the session directory (every worker must see it).
    config : ScannerConfig, optional
        Processing options (``--config``); default those recorded in the session.
    overrides : Overrides
        The command line's ``--steps`` / ``--threshold``, applied on the worker.
    rig : RigModel, optional
        A new calibration (``--calibration``); default the recorded rig model.
    """

    name: str
    session: str
    config: ScannerConfig | None = None
    overrides: Overrides = field(default_factory=Overrides)
    rig: RigModel | None = None

    kind = "replay"

    def describe(self) -> dict[str, Any]:
        """What the table shows of the task's input."""
        return {"input": self.session}

    def options(self) -> dict[str, Any]:
        """Everything that decides the outputs (compared with the earlier run's before skipping)."""
        return {
            "kind": self.kind, "session": self.session,
            "config": None if self.config is None else self.config.to_dict(),
            "overrides": {"steps": self.overrides.steps, "threshold": self.overrides.threshold},
            "rig": None if self.rig is None else self.rig.to_dict(),
        }

    def execute(self, outdir: Path) -> dict[str, Any]:
        # the batch made outdir and remakes it (a re-run, --force): its earlier outputs may go
        return replay_into(self.session, outdir, config=self.config, overrides=self.overrides, rig=self.rig,
                           overwrite=True)


@dataclass(frozen=True)
class SimulateTask:
    """Scan one object on the simulated rig, as ``lasersurf scan --simulate`` does.

    Parameters
    ----------
    name : str
        The output folder's name inside the batch folder.
    config : ScannerConfig
        The whole configuration, its ``[simulation]`` table naming object, seed and noise.
    """

    name: str
    config: ScannerConfig

    kind = "simulate"

    def describe(self) -> dict[str, Any]:
        sim = self.config.simulation
        return {"input": sim.object, "seed": sim.seed, "noise": sim.noise}

    def options(self) -> dict[str, Any]:
        return {"kind": self.kind, "config": self.config.to_dict()}

    def execute(self, outdir: Path) -> dict[str, Any]:
        # a scan records into a new or empty session folder: the one of an earlier attempt of this
        # task (killed, failed, or redone with --force) goes; the batch made it and remakes it
        shutil.rmtree(outdir / SESSION_DIR, ignore_errors=True)
        return simulated_scan(self.config, outdir, progress=False, overwrite=True)


Task = ReplayTask | SimulateTask


def options_digest(task: Task) -> str:
    """A short fingerprint of :meth:`options` (recorded per row in ``batch.json``)."""
    text = json.dumps(task.options(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def session_name(session: Path) -> str:
    """``out/mug/session`` -> ``mug`` (a scan's recording is named after its folder); else the folder's name."""
    return session.parent.name if session.name == SESSION_DIR and session.parent.name else session.name


def replay_tasks(
    sessions: list[Path], *, config: ScannerConfig | None = None, overrides: Overrides | None = None,
    rig: RigModel | None = None,
) -> list[ReplayTask]:
    """One task per session, named by :func:`session_name`; two sessions with one name are refused."""
    tasks = [
        ReplayTask(session_name(path.resolve()), str(path.resolve()), config, overrides or Overrides(), rig)
        for path in sessions
    ]
    _unique(tasks, what="sessions", hint="give them folders of different names")
    return tasks


def simulate_tasks(
    config: ScannerConfig, *, objects: list[str], seeds: list[int], noises: list[str] | None = None,
) -> list[SimulateTask]:
    """One task per object x noise x seed, named ``<object>-seed<N>`` (``-nonoise`` without sensor
    noise, ``-webcam`` with the webcam preset).

    Built-in shapes go by name; anything else is a mesh file, resolved to an absolute path (the
    workers read it).
    """
    tasks = []
    for spec in objects:
        obj = spec if spec in SHAPES else str(Path(spec).resolve())
        stem = spec if spec in SHAPES else Path(spec).stem
        for noise in noises or [config.simulation.noise]:
            for seed in seeds:
                task_config = config.override("simulation", object=obj, seed=seed, noise=noise)
                suffix = {"none": "-nonoise", "webcam": "-webcam"}.get(task_config.simulation.noise, "")
                tasks.append(SimulateTask(f"{stem}-seed{seed}{suffix}", task_config))
    _unique(tasks, what="objects", hint="give mesh files of different names")
    return tasks


def _unique(tasks: Sequence[Task], *, what: str, hint: str) -> None:
    seen: dict[str, Task] = {}
    for task in tasks:
        if task.name in seen and seen[task.name] == task:
            raise ConfigError(f"{task.describe()['input']} is given twice")
        if task.name in seen:
            raise ConfigError(f"two {what} would write to the same folder {task.name!r}: "
                              f"{seen[task.name].describe()['input']} and {task.describe()['input']}; {hint}")
        seen[task.name] = task


def error_line(exc: BaseException) -> str:
    """The one line ``lasersurf`` prints for an error (as the single commands do)."""
    if isinstance(exc, OSError):
        where = f": {exc.filename}" if exc.filename else ""
        return f"error: {exc.strerror or exc}{where}"
    text = str(exc).strip().splitlines()
    return f"error: {text[0] if text else type(exc).__name__}"


def run_task(task: Task, outdir: str) -> dict[str, Any]:
    """Run ``task`` into ``outdir/<name>`` (on a worker); the report, or the error line of a user error.

    Returns
    -------
    dict
        ``status`` ("done" or "failed"), ``report`` (the written report) or ``error`` (one line),
        ``seconds`` (wall time on the worker) and ``worker`` (its address, when on a Dask worker).
    """
    from lasersurf.cli import stage_errors  # the errors the commands print as one line
    from lasersurf.scanning import ScanFailedError

    user_errors: tuple[type[Exception], ...] = (*stage_errors(), ScanFailedError, OSError)
    start = time.perf_counter()
    result: dict[str, Any] = {"worker": _worker_address()}
    try:
        result["report"] = task.execute(Path(outdir) / task.name)
        result["status"] = "done"
    except user_errors as exc:
        result["status"], result["error"] = "failed", error_line(exc)
    result["seconds"] = time.perf_counter() - start
    return result


def _worker_address() -> str | None:
    from distributed import get_worker

    try:
        return get_worker().address
    except ValueError:  # not on a worker
        return None
