"""The command line starts light: the heavy libraries load only in the commands that use them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from lasersurf.cli import COMMANDS, main

HEAVY = ("open3d", "matplotlib", "scipy", "dask", "distributed", "uvicorn", "starlette")
# cv2.aruco is not among them: OpenCV's contrib build registers it (and every other cv2 module) on import cv2


def _loaded_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nimport json\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout
    return set(json.loads(out.splitlines()[-1]))


def test_importing_the_cli_loads_no_heavy_library():
    loaded = _loaded_after("import lasersurf.cli")
    assert "lasersurf.cli" in loaded
    assert not loaded & set(HEAVY)


def test_the_top_level_help_imports_no_command():
    code = ("import contextlib, io\nfrom lasersurf.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n    main(['--help'])")
    loaded = _loaded_after(code)
    assert not loaded & set(HEAVY)
    assert not {m for m in loaded if m.startswith("lasersurf.commands.")}


def _loaded_by_help(name: str) -> set[str]:
    code = ("import contextlib, io\nfrom lasersurf.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n    main([{name!r}, '--help'])")
    return _loaded_after(code)


@pytest.mark.parametrize("name", COMMANDS)
def test_the_help_of_every_command_loads_no_heavy_library(name):
    loaded = _loaded_by_help(name)
    assert f"lasersurf.commands.{name.replace('-', '_')}" in loaded
    # nor the wiring that joins the stages: each command imports it in its run
    assert not loaded & {*HEAVY, "lasersurf.config", "lasersurf.output_folder", "lasersurf.scanning",
                         "lasersurf.fitting_outputs", "lasersurf.calibrating", "lasersurf.merging"}


@pytest.mark.parametrize("name", [name for name in COMMANDS if name != "fit"])
def test_the_help_of_a_command_with_no_fit_defaults_loads_no_fitting(name):
    assert not {m for m in _loaded_by_help(name) if m.startswith("lasersurf.fitting")}


def test_the_help_of_fit_loads_its_options_not_the_fit():
    loaded = _loaded_by_help("fit")
    assert "lasersurf.fitting.options" in loaded
    assert not loaded & {"lasersurf.fitting.adaptive", "lasersurf.fitting.least_squares", "lasersurf.fitting.grid_io"}


def test_a_fit_without_poisson_loads_neither_open3d_nor_the_scan_wiring(tmp_path):
    out = tmp_path / "out"
    code = ("from lasersurf.cli import main\n"
            f"assert main(['-q', 'fit', 'builtin:sphere', '-o', {str(out)!r}, '--threshold', '0.05']) == 0")
    loaded = _loaded_after(code)
    assert (out / "report.json").is_file()
    assert not loaded & {"open3d", "lasersurf.scanning"}


def test_the_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert f"    {name} " in out


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_has_its_full_help(name, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["-q", name, "--help"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: lasersurf {name} ")
    assert "--quiet" in out


def test_an_unknown_command_is_one_usage_error(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["scna"])
    assert stop.value.code == 2
    assert "invalid choice: 'scna'" in capsys.readouterr().err
