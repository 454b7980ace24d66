"""The fitting package as it was before issue 10's exact distance, for speed ratios in one run.

Issue 10 asks the fit not to be slower than before it on the grids of :mod:`benchmarks.fit_bench`.
That package (the ``fitting/`` folder of commit :data:`COMMIT`) is read from the repository's own
git history into a temporary folder and imported side by side with today's as ``basefit``
(``lasersurf.fitting`` renamed in its imports): the tree keeps no copy of old code.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path
from types import ModuleType

#: Main before issue 10's surface work landed (frozen-Jacobian distance, paper stencils).
COMMIT = "7f8e0eb"
NAME = "basefit"
ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout


def load(folder: Path) -> ModuleType | None:
    """Write the baseline package into ``folder`` and import it; None (with the reason printed)
    when the repository's history does not hold :data:`COMMIT` (a shallow clone, an export)."""
    try:
        names = [n for n in _git("ls-tree", "--name-only", COMMIT, "fitting/").split() if n.endswith(".py")]
    except (OSError, subprocess.CalledProcessError):
        print(f"baseline: commit {COMMIT} is not in this checkout's git history (git fetch --unshallow gives it)")
        return None
    package = folder / NAME
    package.mkdir(parents=True, exist_ok=True)
    for name in names:
        text = _git("show", f"{COMMIT}:{name}").replace("lasersurf.fitting", NAME)
        (package / Path(name).name).write_text(text)
    sys.path.insert(0, str(folder))
    try:
        module = importlib.import_module(NAME)
        importlib.import_module(f"{NAME}.synthetic")
    finally:
        sys.path.remove(str(folder))
    return module
