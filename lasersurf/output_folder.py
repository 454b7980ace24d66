"""The output folder contract of the commands that write results (scan, replay, fit, calibrate).

1. A command writes into a new or empty folder, or into the folder of the outputs it makes again
   (``scan --resume``, ``replay`` of the session a folder holds, ``fit`` of the same input). Any
   other folder is refused: one holding another scan's outputs names that scan, one holding other
   files says so. ``--overwrite`` replaces a folder that holds a previous run's outputs: everything
   in it is removed first (its recording in ``session/`` too), except the command's inputs inside
   it; links are removed, never followed. A folder holding no outputs is never emptied that way
   (``-o . --overwrite`` in a source tree is refused).
2. It writes nothing before all its checks have passed: :func:`claim` only looks, and
   :meth:`OutputFolder.prepare` (removing, creating the folder) comes after the last check.
3. Every file is written atomically (:mod:`lasersurf.fitting.atomic_file`), ``report.json`` last:
   its presence means the outputs are complete.

Whose outputs a folder holds (its *owner*): the scan whose recording is ``session/`` (its start
document's uid), else what ``report.json`` names (a scan's or replay's uid, a fit's input, a
calibration's session), else, when any output name is there, an unknown one. A command's own
claim is the scan it continues or reprocesses (``scan --resume``, ``replay``, ``calibrate
--replay``), the input it fits (``fit``), or none for a new scan. A ``session/`` left by a scan
killed before its start line records nothing and counts as no content.
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from lasersurf.acquisition.documents import SessionError
from lasersurf.acquisition.session import session_uid, unstarted
from lasersurf.config import ConfigError

log = logging.getLogger("lasersurf")

OUTPUT_FILES = ("report.json", "cloud.ply", "grid.npz", "surface.json", "surface.obj", "surface.step", "mesh.ply",
                "mesh.stl", "mesh.obj", "mesh_poisson.ply", "preview.png", "rig.toml", "camera.toml", "rig_report.json")
OUTPUT_PATTERNS = ("grid_laser*.npz",)
OUTPUT_DIRS = ("session", "session-intrinsics", "ground_truth")
MAX_REPORT_BYTES = 64 << 20


class OutputFolderError(ConfigError):
    """An output folder that a run may not write into (names the folder and the way out)."""


def scan_owner(uid: str) -> str:
    """The owner of a scan's outputs."""
    return f"scan {uid}"


def fit_owner(spec: str | Path) -> str:
    """The owner of the outputs of ``lasersurf fit INPUT`` (a file, by its absolute path, or builtin:NAME)."""
    spec = str(spec)
    return f"fit of {spec if spec.startswith('builtin:') else Path(spec).resolve()}"


def contents(outdir: Path) -> list[Path]:
    """The entries of ``outdir`` that hold something (a ``session/`` that records nothing does not), sorted."""
    if not outdir.is_dir():
        return []
    return sorted(p for p in outdir.iterdir() if not (p.name == "session" and unstarted(p)))


def outputs_in(outdir: Path) -> list[Path]:
    """The command outputs present in ``outdir`` (the names this module lists), sorted."""
    if not outdir.is_dir():
        return []
    found = [outdir / name for name in (*OUTPUT_FILES, *OUTPUT_DIRS) if (outdir / name).exists()]
    for pattern in OUTPUT_PATTERNS:
        found += outdir.glob(pattern)
    return sorted(set(found) & set(contents(outdir)))


def folder_owner(outdir: Path) -> str | None:
    """Whose outputs ``outdir`` holds (None: no outputs; ``"unknown ..."`` when they name no one)."""
    if not outputs_in(outdir):
        return None
    session = outdir / "session"
    if session.is_dir() and not unstarted(session):
        try:
            uid = session_uid(session)
        except SessionError as exc:
            return f"unknown (its session/ cannot be read: {exc})"
        if uid is not None:
            return scan_owner(uid)
    named = _report_owner(outdir / "report.json")
    return named or "unknown (outputs whose report.json names no scan)"


def _report_owner(path: Path) -> str | None:
    try:
        if path.stat().st_size > MAX_REPORT_BYTES:
            return None
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict):
        return None
    scan, source = report.get("scan"), report.get("input")
    if isinstance(scan, dict) and isinstance(scan.get("uid"), str):
        return scan_owner(scan["uid"])
    if isinstance(source, dict) and isinstance(source.get("path"), str):
        return fit_owner(source["path"])
    for part in ("rig", "intrinsics"):  # a calibration: the session it was made from
        entry = report.get(part)
        if isinstance(entry, dict) and isinstance(entry.get("session"), str):
            try:
                uid = session_uid(Path(entry["session"]))
            except SessionError:
                return None
            return scan_owner(uid) if uid is not None else None
    return None


@dataclass(frozen=True)
class OutputFolder:
    """An output folder a command may write to, once :meth:`prepare` has run.

    Attributes
    ----------
    path : Path
    previous : str or None
        Whose outputs it held.
    remove : tuple of Path
        What :meth:`prepare` removes (``--overwrite``: all but the command's inputs).
    """

    path: Path
    previous: str | None = None
    remove: tuple[Path, ...] = ()

    def prepare(self) -> Path:
        """Remove what ``--overwrite`` replaces and create the folder; returns it."""
        for item in self.remove:
            if item.is_dir() and not item.is_symlink():
                shutil.rmtree(item)
            else:
                item.unlink(missing_ok=True)
        if self.remove:
            log.info("%s: removed the outputs of %s (--overwrite)", self.path, self.previous)
        self.path.mkdir(parents=True, exist_ok=True)
        return self.path


def claim(outdir: Path, owner: str | None, *, overwrite: bool = False,
          inputs: Iterable[Path | str | None] = ()) -> OutputFolder:
    """Check that the outputs of ``owner`` (None: a new scan) may go to ``outdir``; writes nothing.

    Parameters
    ----------
    outdir : Path
        The output folder (created by :meth:`OutputFolder.prepare` if absent).
    owner : str or None
        The command's claim (:func:`scan_owner`, :func:`fit_owner`; None for a new scan).
    overwrite : bool
        Replace a previous run's outputs: :meth:`OutputFolder.prepare` empties the folder first.
    inputs : iterable of paths
        Files or folders the command reads; those inside ``outdir`` are kept by ``overwrite``.

    Raises
    ------
    OutputFolderError
        ``outdir`` is a file; holds something other than this command's own outputs (without
        ``overwrite``); holds no previous run's outputs (with ``overwrite``).
    """
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise OutputFolderError(f"-o {outdir}: expected a folder, got a file; choose another -o")
    if not contents(outdir):
        return OutputFolder(outdir)  # new, empty, or a session that records nothing (the recorder reuses it)
    previous = folder_owner(outdir)
    if not overwrite:
        if previous is not None and owner is not None and previous == owner:
            return OutputFolder(outdir, previous)  # its own outputs, made again
        if previous is None:
            raise OutputFolderError(f"-o {outdir}: the output folder is not empty; give --overwrite to replace what "
                                    "it holds, or choose another -o")
        present = outputs_in(outdir)
        names = ", ".join(p.name + ("/" if p.is_dir() else "") for p in present[:4]) + (
            ", ..." if len(present) > 4 else "")
        raise OutputFolderError(f"-o {outdir}: the output folder is not empty, it holds the outputs of {previous} "
                                f"({names}); give --overwrite to replace them, or choose another -o")
    if previous is None:
        raise OutputFolderError(f"-o {outdir}: --overwrite replaces a previous run's outputs, but this folder holds "
                                f"none ({', '.join(OUTPUT_FILES[:2] + OUTPUT_DIRS)}, ...); empty it yourself or "
                                "choose another -o")
    kept = [Path(p).absolute() for p in inputs if p is not None]
    kept += [p.resolve() for p in kept]
    remove = []
    for entry in sorted(outdir.iterdir()):
        path = entry.absolute()
        targets = {path} if entry.is_symlink() else {path, entry.resolve()}
        if any(t == k or t in k.parents for t in targets for k in kept):
            continue
        remove.append(entry)
    return OutputFolder(outdir, previous, tuple(remove))
