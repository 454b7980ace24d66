"""Atomic file writing: a temporary file beside the target, renamed over it when complete.

A reader never sees a partially written file under the final name: either the old file (or none)
or the complete new one.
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
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
