"""The output folder of a command: refused when it already holds something, replaced with ``--overwrite``.

A run writes into a new or empty folder. A non-empty one is refused before anything is written,
so a second ``lasersurf scan -o out/demo`` cannot mix its files with the first one's; with
``--overwrite`` the folder's contents are removed first (the folder is *replaced*). Only a folder
that holds a previous run's outputs (``report.json``, ``session/``, ``session-intrinsics/`` or
``ground_truth/``) is emptied that way: ``-o . --overwrite`` in a source tree is refused. Inputs of
the run that lie inside the folder (a grid a fit reads, a calibration file) are kept, and a
resumed or replayed session's own scan folder is written again without ``--overwrite``.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from pathlib import Path

from lasersurf.config import ConfigError

MARKERS = ("report.json", "session", "session-intrinsics", "ground_truth")
"""Entries that show a folder holds a previous run's outputs."""


class OutputFolderError(ConfigError):
    """An output folder that a run may not write into (names the folder and the way out)."""


def claim_output_folder(outdir: Path, *, overwrite: bool, inputs: Iterable[Path | str | None] = (),
                        session: Path | None = None) -> None:
    """Make sure the run may write into ``outdir``; with ``overwrite`` empty it first.

    Parameters
    ----------
    outdir : Path
        The output folder (created later by the run if absent).
    overwrite : bool
        Replace a previous run's outputs (remove the folder's entries, except the inputs).
    inputs : iterable of paths
        Files or folders the run reads; those inside ``outdir`` are kept.
    session : Path, optional
        The session a scan continues or a replay reads: when it lies in ``outdir`` the folder is
        that scan's own, and its outputs are written again.

    Raises
    ------
    OutputFolderError
        ``outdir`` is a file, is not empty (without ``overwrite``), or does not hold a previous
        run's outputs (with ``overwrite``).
    """
    if not outdir.exists():
        return
    if not outdir.is_dir():
        raise OutputFolderError(f"-o {outdir}: expected a folder, got a file; choose another -o")
    entries = sorted(outdir.iterdir())
    if not entries:
        return
    folder = outdir.resolve()
    if session is not None and folder in Path(session).resolve().parents:
        return  # the scan's own folder: its outputs are written again
    if not overwrite:
        raise OutputFolderError(f"-o {outdir}: the output folder is not empty; give --overwrite to replace what "
                                "it holds, or choose another -o")
    if not any((outdir / name).exists() for name in MARKERS):
        raise OutputFolderError(f"-o {outdir}: --overwrite replaces a previous run's outputs, but this folder holds "
                                f"none ({', '.join(MARKERS)}); empty it yourself or choose another -o")
    kept = [Path(p).resolve() for p in inputs if p is not None]
    for entry in entries:
        path = entry.resolve() if not entry.is_symlink() else entry.absolute()
        if any(path == k or path in k.parents for k in kept):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
