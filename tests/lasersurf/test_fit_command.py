"""``lasersurf fit``: outputs that other tools open, and one-line errors for user mistakes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import open3d as o3d
import pytest

from lasersurf.fitting.grid_io import write_grid
from lasersurf.fitting.surface_io import read_surface_json
from lasersurf.fitting.synthetic import sphere
from lasersurf.cli import main


def test_fit_writes_every_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    grid_path = tmp_path / "sphere.npz"
    write_grid(sphere(), grid_path)
    out = tmp_path / "out"
    assert main(["fit", str(grid_path), "-o", str(out), "--threshold", "0.05", "--initial", "3x6"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert set(report) == {"input", "params", "levels", "final", "seconds"}
    assert report["input"] == {
        "path": str(grid_path), "rows": 31, "cols": 63, "periodic": True, "valid_points": 31 * 63, "units": "mm",
    }
    assert report["params"]["initial"] == [3, 6] and report["params"]["plane"] == "tls"
    assert [lv["accumulated_points"] for lv in report["levels"][:2]] == [24, 84]
    level_keys = {"level", "new_points", "accumulated_points", "squares", "accepted", "max_error", "rms_error", "seconds"}
    assert all(level_keys <= set(lv) for lv in report["levels"])
    final = report["final"]
    assert final["max_error"] <= 0.05 and final["unaccepted"] == 0 and final["g1_max_angle_deg"] <= 0.05
    surface = read_surface_json(out / "surface.json")
    assert len(surface["control_nets"]) == final["patches"]
    obj = (out / "surface.obj").read_text()
    assert obj.count("\nsurf ") == final["patches"] and "cstype bezier" in obj and "deg 3 3" in obj
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(mesh.triangles) > 1000 and mesh.has_vertex_normals()
    preview = cv2.imread(str(out / "preview.png"))
    assert preview is not None and preview.shape[0] > 200 and preview.shape[1] > 400
    err = capsys.readouterr().err
    assert "level 0:" in err and "patches" in err  # progress per level


def test_fit_builtin_with_stl_mesh(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["-q", "fit", "builtin:cylinder", "-o", str(out), "--threshold", "0.1", "--mesh-format", "stl"]) == 0
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.stl"))
    assert len(mesh.triangles) > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["fit", "missing.npz", "--threshold", "0.1"], "missing.npz"),
        (["fit", "builtin:teapot", "--threshold", "0.1"], "unknown built-in grid"),
        (["fit", "builtin:sphere", "--threshold", "-2"], "threshold"),
        (["fit", "builtin:sphere", "--threshold", "0.1", "--initial", "50x6"], "does not fit"),
        (["fit", "truncated.ply", "--threshold", "0.1"], "truncated.ply"),
    ],
)
def test_user_mistakes_give_one_line_and_exit_2(tmp_path: Path, capsys, monkeypatch, args, message) -> None:
    monkeypatch.chdir(tmp_path)
    bunny_head = "ply\nformat ascii 1.0\nobj_info num_cols 4\nobj_info num_rows 4\nelement vertex 16\n"
    (tmp_path / "truncated.ply").write_text(
        bunny_head + "property float x\nproperty float y\nproperty float z\n"
        "element range_grid 16\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n"
    )
    assert main([*args, "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in err
    assert not (tmp_path / "out" / "report.json").exists()


def test_output_folder_that_is_a_file_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "out"
    blocker.write_text("not a folder")
    assert main(["fit", "builtin:sphere", "-o", str(blocker), "--threshold", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lasersurf fit: error: File exists: {blocker}"]  # checked before any fitting


def test_console_entry_points_run() -> None:
    for cmd in ([sys.executable, "-m", "lasersurf", "fit", "--help"], [str(Path(sys.executable).parent / "lasersurf"), "--help"]):
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        assert "lasersurf" in done.stdout
