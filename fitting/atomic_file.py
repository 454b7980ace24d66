"""Atomic file writing: a temporary file beside the target, renamed over it when complete.

A reader never sees a partially written file under the final name: either the old file (or none)
or the complete new one; the file is fsynced before the rename and the folder after it, so a
crash or power loss leaves one or the other too. :func:`atomic_write` hands out an open file,
:func:`atomic_path` a temporary name for writers that take one (open3d, OpenCV).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_write(path: str | os.PathLike[str], *, text: bool = False) -> Iterator[IO]:
    """Open a temporary file in ``path``'s folder; on success flush, fsync and rename it to ``path``.

    Parameters
    ----------
    path : path-like
        Final file name; its folder must exist.
    text : bool
        Open in text mode (UTF-8, ``\\n`` newlines) instead of binary.

    Yields
    ------
    file object
        Write the content here. If the block raises, the temporary file is removed and ``path``
        is left untouched.
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") if text else os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        _fsync(target.parent)
    except BaseException:
        _discard(tmp)
        raise


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary name beside ``path`` (same suffix) for a writer that takes a file name (open3d,
    OpenCV); on success the file is fsynced and renamed to ``path``.

    Yields
    ------
    Path
        Write the whole file there. If the block raises, or leaves no file, the temporary file is
        removed and ``path`` is left untouched.
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        if os.path.getsize(tmp) == 0:
            raise OSError(f"{target}: the writer left an empty file")
        _fsync(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
        _fsync(target.parent)
    except BaseException:
        _discard(tmp)
        raise


def _discard(tmp: str) -> None:
    """Remove a temporary file that is not to become the target (gone already is fine)."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def _fsync(path: Path) -> None:
    """Flush a written file, or a directory after a rename in it, to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
