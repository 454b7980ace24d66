"""The package rules, read from the source with ``ast``.

fitting and acquisition import no other stage; triangulation may import fitting; simulators may
import acquisition and triangulation; only ``lasersurf/`` (the wiring) joins them all. The stages
are installed as ``lasersurf.<stage>``: the bare top-level names must never be imported.

Two modules are no stage: ``lasersurf.loader``, the strict loader every stage loads its options and
documents with, and ``lasersurf.toml_files``, which reads their TOML files within limits. Any stage
may import them; they import only the standard library.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("acquisition", "triangulation", "fitting", "simulators")
ALLOWED = {
    "fitting": set(),
    "acquisition": set(),
    "triangulation": {"fitting"},
    "simulators": {"acquisition", "triangulation"},
}
FOUNDATION = {"lasersurf.loader", "lasersurf.toml_files"}


def _module_name(path: Path, stage: str) -> str:
    parts = path.relative_to(ROOT / stage).with_suffix("").parts
    return ".".join(("lasersurf", stage, *parts))


def _imports(source: str, module: str) -> list[tuple[int, str]]:
    """Absolute module names imported by ``source`` (relative imports resolved), with line numbers.

    ``module`` is the source's dotted name; a package's ``__init__`` ends in ``.__init__``.
    """
    tree = ast.parse(source)
    module_parts = module.split(".")
    is_package = module_parts[-1] == "__init__"
    if is_package:
        module_parts.pop()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module_parts[: len(module_parts) - node.level + is_package]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
    return found


def _sources(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize("stage", STAGES)
def test_stage_imports_only_what_the_rules_allow(stage: str) -> None:
    allowed = {f"lasersurf.{s}" for s in ALLOWED[stage] | {stage}} | FOUNDATION
    bad = []
    for path in _sources(stage):
        for line, name in _imports(path.read_text(), _module_name(path, stage)):
            top = name.split(".")[0]
            if top in STAGES:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name} (use lasersurf.{name})")
            elif top == "lasersurf":
                head = ".".join(name.split(".")[:2])
                if head not in allowed:
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(FOUNDATION))
def test_the_foundation_imports_only_the_standard_library(module: str) -> None:
    path = ROOT / Path(*module.split(".")).with_suffix(".py")
    names = [name for _, name in _imports(path.read_text(), module)]
    assert names and all(name.split(".")[0] in sys.stdlib_module_names | {"__future__"} for name in names), names


@pytest.mark.parametrize("folder", ["lasersurf", "tests", "benchmarks"])
def test_nobody_imports_the_bare_stage_names(folder: str) -> None:
    bad = []
    for path in _sources(folder):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            bad += [f"{path.relative_to(ROOT)}:{node.lineno} imports {n}" for n in names if n.split(".")[0] in STAGES]
    assert not bad, "\n".join(bad)


def test_the_reader_resolves_every_form_of_import() -> None:
    source = "import lasersurf.acquisition\nfrom lasersurf.triangulation import rig\nfrom ..simulators import x\nfrom . import grid\n"
    names = [n for _, n in _imports(source, "lasersurf.fitting.probe")]
    assert names == ["lasersurf.acquisition", "lasersurf.triangulation", "lasersurf.simulators", "lasersurf.fitting"]
    names = [n for _, n in _imports("from .grid import Grid\nfrom .. import cli\n", "lasersurf.fitting.__init__")]
    assert names == ["lasersurf.fitting.grid", "lasersurf"]
