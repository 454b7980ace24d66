"""The packages type-check with mypy (configured in pyproject.toml): a type error fails the build.

The stage folders are installed as ``lasersurf.acquisition``, ... by setuptools' ``package-dir``;
mypy cannot follow the editable install's import hook, so it checks a tree of links that has the
installed layout (``build/typecheck/lasersurf/acquisition -> acquisition/``, ...), and the paths
in its report are turned back into the repository's. Its cache (``build/typecheck/cache``) makes
a second run take seconds.
"""

from __future__ import annotations

import os
import shutil
import tomllib
from pathlib import Path

from mypy import api

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "build" / "typecheck"


def installed_tree() -> dict[str, str]:
    """Link the packages as installed under ``TREE/src``; returns link prefix -> repository prefix."""
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    src = TREE / "src"
    if src.exists():
        shutil.rmtree(src)
    paths: dict[str, str] = {}
    wiring = src / "lasersurf"
    wiring.mkdir(parents=True)
    for entry in sorted((ROOT / mapping["lasersurf"]).iterdir()):
        if entry.name != "__pycache__":
            (wiring / entry.name).symlink_to(entry)
    for package, folder in mapping.items():
        if package != "lasersurf":
            link = src / Path(*package.split("."))
            if not link.is_symlink():
                link.symlink_to(ROOT / folder, target_is_directory=True)
            paths[os.path.relpath(link, ROOT) + os.sep] = folder + os.sep
    paths[os.path.relpath(wiring, ROOT) + os.sep] = mapping["lasersurf"] + os.sep
    return paths


def test_the_packages_type_check() -> None:
    paths = installed_tree()
    cwd = os.getcwd()
    os.chdir(ROOT)  # mypy reports paths relative to the working directory
    try:
        out, err, status = api.run(["--config-file", str(ROOT / "pyproject.toml"), "--cache-dir",
                                    str(TREE / "cache"), "--no-error-summary", "--hide-error-context",
                                    str(TREE / "src" / "lasersurf")])
    finally:
        os.chdir(cwd)
    for link, folder in sorted(paths.items(), key=lambda item: -len(item[0])):
        out = out.replace(link, folder)
    assert status == 0, f"mypy found type errors:\n{out}{err}"
