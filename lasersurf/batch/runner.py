"""Run batch tasks on a Dask cluster: skip the finished, submit the rest, collect a row per task.

A :class:`~distributed.LocalCluster` of worker processes (one thread each: the tasks are CPU-bound
Python and numpy) unless a scheduler address is given. A worker that dies takes its task with it;
the scheduler runs it again on another worker (up to ``distributed.scheduler.allowed-failures``
times). A task's own error (corrupt session, bad object file) becomes a failed row with its one
line; the other tasks go on.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from lasersurf.batch.table import figures, read_report, read_table, write_table
from lasersurf.batch.tasks import Task, options_digest, run_task
from lasersurf.config import ConfigError

log = logging.getLogger("lasersurf")

TABLE_EVERY_S = 10.0  # rewrite batch.json / batch.csv at most this often while tasks finish


@dataclass(frozen=True)
class ClusterOptions:
    """Where the tasks run.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster; default one per core (at most one per task).
    scheduler : str, optional
        Address of a running scheduler (``tcp://HOST:8786``) instead of a local cluster.
    dashboard : str
        Address of the local cluster's dashboard (``:0`` picks a free port).
    connect_timeout_s : float
        How long to wait for the scheduler to answer.
    """

    workers: int | None = None
    scheduler: str | None = None
    dashboard: str = ":8787"
    connect_timeout_s: float = 10.0


@dataclass(frozen=True)
class BatchResult:
    """The rows (in task order) and the summary, as written to ``batch.json``."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]

    @property
    def failed(self) -> int:
        return int(self.summary["failed"])


@contextlib.contextmanager
def open_client(options: ClusterOptions, *, tasks: int) -> Iterator[Any]:
    """A Dask client on the given scheduler, or on a new local cluster closed on exit."""
    from distributed import Client, LocalCluster

    if options.scheduler is not None:
        try:
            client = Client(options.scheduler, timeout=f"{options.connect_timeout_s}s")
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--scheduler {options.scheduler}: no Dask scheduler answered ({exc})") from None
        with client:
            yield client
        return
    workers = options.workers or max(1, min(os.cpu_count() or 1, tasks))
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=options.dashboard)
    try:
        with Client(cluster) as client:
            yield client
    finally:
        # closing, a nanny gives its worker 4 s to exit (one that imported open3d takes ~3 s on an
        # idle machine) and then kills it with a warning; the tasks are over by then: no news
        nanny_log = logging.getLogger("distributed.nanny")
        level = nanny_log.level
        nanny_log.setLevel(logging.ERROR)
        try:
            cluster.close()
        finally:
            nanny_log.setLevel(level)


def _row(task: Task, digest: str) -> dict[str, Any]:
    return {"name": task.name, "kind": task.kind, "status": "pending", **task.describe(), "options": digest}


def plan(tasks: Sequence[Task], outdir: Path, *, force: bool) -> tuple[list[dict[str, Any]], list[int]]:
    """The rows of the finished tasks (skipped, or refused for other options) and the indices to run."""
    earlier = read_table(outdir)
    rows, to_run = [], []
    for i, task in enumerate(tasks):
        row = _row(task, options_digest(task))
        report = None if force else read_report(outdir / task.name)
        before = earlier.get(task.name, {})
        if report is None:
            to_run.append(i)
        elif before.get("options", row["options"]) != row["options"]:
            row.update(status="failed", error=f"error: {outdir / task.name} holds the outputs of other options "
                                              "(an earlier batch); give --force to redo it, or another -o")
        else:
            row.update(status="skipped", **figures(report), seconds=before.get("seconds"), worker=before.get("worker"))
        rows.append(row)
    return rows, to_run


def run_batch(
    tasks: Sequence[Task], outdir: Path, *, cluster: ClusterOptions = ClusterOptions(), force: bool = False,
    progress: bool = True,
) -> BatchResult:
    """Run ``tasks`` into ``outdir/<name>/`` and write ``batch.json`` / ``batch.csv``.

    Parameters
    ----------
    tasks : sequence of ReplayTask or SimulateTask
        Distinct names (the ``replay_tasks`` / ``simulate_tasks`` builders check it).
    outdir : Path
        The batch folder (created); paths the workers see.
    cluster : ClusterOptions
    force : bool
        Redo tasks whose folder already has a complete ``report.json``.
    progress : bool
        A progress bar on stderr.
    """
    outdir = outdir.resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    rows, to_run = plan(tasks, outdir, force=force)
    skipped = sum(row["status"] == "skipped" for row in rows)
    if skipped:
        log.info("%d of %d tasks finished before (report.json present), skipped; --force redoes them",
                 skipped, len(tasks))
    for row in rows:
        if row["status"] == "failed":
            log.error("%s: %s", row["name"], row["error"])
    try:
        if to_run:
            _run(tasks, to_run, rows, outdir, cluster=cluster, progress=progress)
    finally:
        for row in rows:
            if row["status"] == "pending":
                row["status"] = "interrupted"
        summary = write_table(outdir, rows)
    return BatchResult(rows, summary)


def _run(
    tasks: Sequence[Task], to_run: list[int], rows: list[dict[str, Any]], outdir: Path, *, cluster: ClusterOptions,
    progress: bool,
) -> None:
    from distributed import as_completed

    with open_client(cluster, tasks=len(to_run)) as client:
        workers = len(client.scheduler_info().get("workers", {}))
        log.info("%d tasks on %d workers (scheduler %s); dashboard %s", len(to_run), workers, client.scheduler.address,
                 client.dashboard_link)
        token = uuid.uuid4().hex[:8]
        futures = {
            client.submit(run_task, tasks[i], str(outdir), key=f"{tasks[i].kind}-{tasks[i].name}-{token}", pure=False): i
            for i in to_run
        }
        failed = 0
        last_written = time.monotonic()
        bar = tqdm(total=len(futures), desc="batch", unit="task", disable=not progress, file=sys.stderr)
        with bar, logging_redirect_tqdm(loggers=[log]):
            for future in as_completed(futures):
                row = rows[futures[future]]
                try:
                    result = future.result()
                except Exception as exc:  # a bug in a task, or a task that killed worker after worker
                    lines = str(exc).strip().splitlines()
                    result = {"status": "failed", "error": f"{type(exc).__name__}: {lines[0] if lines else ''}"}
                report = result.pop("report", None)
                row.update(result)
                if report is not None:
                    row.update(figures(report))
                if row["status"] == "failed":
                    failed += 1
                    bar.set_postfix_str(f"{failed} failed")
                    log.error("%s: %s", row["name"], row["error"])
                bar.update()
                if time.monotonic() - last_written >= TABLE_EVERY_S:
                    write_table(outdir, rows)
                    last_written = time.monotonic()
