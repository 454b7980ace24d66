"""One OpenBLAS thread while a fit runs.

numpy's OpenBLAS shares every product of matrices out over threads of its own. The fit's
products are many and small (four control points deep), and on a busy machine those threads
spin and wait more than they work: the 1000 x 1000 vase's bounds took 0.24 s a pass with them
and 0.09 s with one thread (load 2, both cores in use). The fit shares its work out over its
own threads instead (:mod:`lasersurf.fitting.adaptive`), in pieces whose results do not depend
on the threads.

OpenBLAS's thread count is the process's (its pthreads build has no per-thread setting), so it
is set to one for as long as any fit runs and then restored. Only numpy's own OpenBLAS is set
(found next to numpy, as in its wheels); with any other BLAS nothing is changed.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path

import numpy as np

#: Setter and getter names, as numpy's wheels (64-bit integers, prefixed) and other builds spell them.
_NAMES = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)

_lock = threading.Lock()
_users = 0
_saved = 1


@cache
def _openblas() -> tuple[Callable[[int], None], Callable[[], int]] | None:
    """numpy's OpenBLAS thread setter and getter, or None when numpy has no OpenBLAS of its own."""
    here = Path(np.__file__).resolve().parent
    for folder in (here.parent / "numpy.libs", here / ".dylibs"):
        for path in sorted(folder.glob("*openblas*")) if folder.is_dir() else ():
            try:
                library = ctypes.CDLL(str(path))
            except OSError:
                continue
            for setter, getter in _NAMES:
                if hasattr(library, setter) and hasattr(library, getter):
                    set_threads, get_threads = getattr(library, setter), getattr(library, getter)
                    set_threads.argtypes, set_threads.restype = [ctypes.c_int], None
                    get_threads.argtypes, get_threads.restype = [], ctypes.c_int
                    return set_threads, get_threads
    return None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """numpy's OpenBLAS on one thread inside (nested and concurrent uses: until the last ends)."""
    global _users, _saved
    api = _openblas()
    if api is None:
        yield
        return
    set_threads, get_threads = api
    with _lock:
        if _users == 0:
            _saved = int(get_threads())
            set_threads(1)
        _users += 1
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0:
                set_threads(_saved)
