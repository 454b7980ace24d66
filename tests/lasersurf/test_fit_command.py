"""``lasersurf fit``: outputs that other tools open, and one-line errors for user mistakes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from lasersurf.fitting import Grid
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
    assert set(report) == {"input", "params", "levels", "passes", "cuts", "final", "mesh", "seconds"}
    assert report["input"] == {
        "path": str(grid_path), "rows": 31, "cols": 63, "periodic": True, "valid_points": 31 * 63, "units": "mm",
    }
    assert report["params"]["initial"] == [3, 6] and report["params"]["plane"] == "tls"
    assert [lv["accumulated_points"] for lv in report["levels"][:2]] == [24, 84]
    level_keys = {"level", "depth", "new_points", "accumulated_points", "squares", "accepted", "max_error", "rms_bound",
                  "seconds"}
    assert all(level_keys <= set(lv) for lv in report["levels"])
    final = report["final"]
    assert final["max_error"] <= 0.05 and final["unaccepted"] == 0 and final["g1_max_angle_deg"] <= 0.05
    assert final["over_threshold"] == 0 and "warning" not in report
    assert [lv["level"] for lv in report["levels"]] == list(range(len(report["levels"])))  # by depth
    surface = read_surface_json(out / "surface.json")
    assert len(surface["control_nets"]) == final["patches"]
    obj = (out / "surface.obj").read_text()
    assert obj.count("\nsurf ") == final["patches"] and "cstype bezier" in obj and "deg 3 3" in obj
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(mesh.triangles) > 1000 and mesh.has_vertex_normals()
    preview = cv2.imread(str(out / "preview.png"))
    assert preview is not None and preview.shape[0] > 200 and preview.shape[1] > 400
    err = capsys.readouterr().err
    assert "pass 0 (depth 0):" in err and "patches" in err  # progress per pass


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
        (["fit", "builtin:sphere", "--threshold", "0.1", "--initial", "50x6"], "do not fit"),
        (["fit", "builtin:sphere", "--threshold", "0"], "threshold"),
        (["fit", "builtin:plane_wave", "--threshold", "0.1", "--close"], "--close needs a turntable scan"),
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


def _npz(path: Path, points) -> Path:
    import numpy as np

    np.savez(path, points=np.asarray(points, dtype=np.float64), periodic=np.array(False))
    return path


@pytest.mark.parametrize(
    "name, message",
    [
        ("all_nan", "no valid sample"),
        ("one_wide", "at least 4 x 4"),
        ("all_cuts", "no region of the 20 x 20 grid can be fitted"),
    ],
)
def test_grids_that_cannot_be_fitted_give_one_line_and_nothing_written(tmp_path: Path, capsys, name, message) -> None:
    import numpy as np

    i, j = np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij")
    points = {
        "all_nan": np.full((10, 10, 3), np.nan),
        "one_wide": np.zeros((1, 10, 3)),
        "all_cuts": np.stack([i, j, 50.0 * ((i + j) % 2)], axis=-1),  # every edge a depth jump
    }[name]
    grid = _npz(tmp_path / f"{name}.npz", points)
    out = tmp_path / "out"
    assert main(["fit", str(grid), "-o", str(out), "--threshold", "0.1"]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())  # nothing half-written


def test_output_folder_that_is_a_file_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "out"
    blocker.write_text("not a folder")
    assert main(["fit", "builtin:sphere", "-o", str(blocker), "--threshold", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"lasersurf fit: error: -o {blocker}: expected a folder, got a file; choose another -o"]  # before any fitting


def test_samples_over_the_threshold_are_said_last_and_in_the_report(tmp_path: Path, capsys) -> None:
    grid = sphere(noise=0.02, rng=1)
    points = grid.points.copy()
    points[[5, 12, 20], [3, 30, 50]] *= 1.04  # spikes no square reaches at the depth allowed
    write_grid(Grid(points, periodic=True), tmp_path / "spiky.npz")
    out = tmp_path / "out"
    args = ["fit", str(tmp_path / "spiky.npz"), "-o", str(out), "--threshold", "0.05", "--max-depth", "2", "--no-cuts"]
    assert main(args) == 0
    report = json.loads((out / "report.json").read_text())
    final = report["final"]
    assert final["over_threshold"] >= 3 and final["p99_error"] > 0 and final["max_error"] > 0.05
    assert f"{final['over_threshold']} of {final['fitted_samples']} samples" in report["warning"]
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("lasersurf: warning:") or "warning:" in last
    assert str(final["over_threshold"]) in last


def test_close_writes_a_watertight_outward_mesh(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["-q", "fit", "builtin:vase", "-o", str(out), "--threshold", "0.05", "--close", "--mesh-format", "stl"]) == 0
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.stl"))
    mesh.merge_close_vertices(1e-6)
    assert mesh.is_edge_manifold() and mesh.is_watertight()
    assert mesh.get_volume() > 0
    report = json.loads((out / "report.json").read_text())
    assert report["mesh"]["watertight"] and report["mesh"]["volume"] > 0


def test_step_file_reads_back_with_one_face_per_patch(tmp_path: Path) -> None:
    pytest.importorskip("OCP")
    import numpy as np

    from lasersurf.fitting.step_export import evaluate_face, face_parameter_bounds, read_step
    from lasersurf.fitting.surface import evaluate_nets

    out = tmp_path / "out"
    assert main(["-q", "fit", "builtin:sphere", "-o", str(out), "--threshold", "0.05", "--step"]) == 0
    surface = read_surface_json(out / "surface.json")
    step = read_step(out / "surface.step")
    assert len(step.faces) == len(surface["control_nets"])
    scale = float(np.ptp(surface["control_nets"].reshape(-1, 3), axis=0).max())
    nets = np.where((surface["orientation"] == 1)[:, None, None, None], np.swapaxes(surface["control_nets"], 1, 2),
                    surface["control_nets"])  # as written: Q_u x Q_v outwards
    t = np.linspace(0.1, 0.9, 5)
    uu, vv = (x.ravel() for x in np.meshgrid(t, t, indexing="ij"))
    centres = evaluate_nets(nets, np.full(len(nets), 0.5), np.full(len(nets), 0.5))[0]
    for face in step.faces[:: max(1, len(step.faces) // 7)]:
        u0, u1, v0, v1 = face_parameter_bounds(face)
        middle = evaluate_face(face, [0.5 * (u0 + u1)], [0.5 * (v0 + v1)])[0][0]
        k = int(np.argmin(np.linalg.norm(centres - middle, axis=1)))  # sewing may reorder the faces
        points, normals = evaluate_face(face, u0 + uu * (u1 - u0), v0 + vv * (v1 - v0))
        want, qu, qv = evaluate_nets(np.repeat(nets[k][None], len(uu), axis=0), uu, vv, order=1)
        assert np.abs(points - want).max() <= 1e-6 * scale
        assert (np.einsum("nk,nk->n", normals, np.cross(qu, qv)) > 0).all()
    report = json.loads((out / "report.json").read_text())
    assert report["mesh"]["step"]["faces"] == len(step.faces)


def test_step_without_the_extra_is_one_line_before_fitting(tmp_path: Path, capsys, monkeypatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_ocp(name, *args, **kwargs):
        if name == "OCP" or name.startswith("OCP."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ocp)
    assert main(["fit", "builtin:sphere", "-o", str(tmp_path / "out"), "--threshold", "0.05", "--step"]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and "pip install 'lasersurf[cad]'" in errors[0] and "pass 0" not in err  # before fitting
    assert not (tmp_path / "out" / "report.json").exists()


def test_console_entry_points_run() -> None:
    for cmd in ([sys.executable, "-m", "lasersurf", "fit", "--help"], [str(Path(sys.executable).parent / "lasersurf"), "--help"]):
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        assert "lasersurf" in done.stdout


def test_poisson_of_a_scan_grid_lies_on_its_samples(tmp_path: Path, data_dir: Path) -> None:
    grid_path = data_dir / "animal-scan" / "grid.npz"
    out = tmp_path / "out"
    assert main(["-q", "fit", str(grid_path), "-o", str(out), "--threshold", "0.2", "--poisson"]) == 0
    report = json.loads((out / "report.json").read_text())
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh_poisson.ply"))
    assert report["poisson"]["vertices"] == len(mesh.vertices) > 1000
    # the samples lie on the mesh (open3d distances from the grid's samples to the mesh)
    from lasersurf.fitting.grid_io import read_grid
    import numpy as np

    grid = read_grid(grid_path)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    d = scene.compute_distance(o3d.core.Tensor(grid.points[grid.valid].astype(np.float32))).numpy()
    assert np.median(d) < 0.1 and np.quantile(d, 0.95) < 0.5


def test_poisson_of_a_grid_without_viewpoints_is_one_line_before_fitting(tmp_path: Path, capsys) -> None:
    grid_path = tmp_path / "sphere.npz"
    write_grid(sphere(), grid_path)
    out = tmp_path / "out"
    assert main(["-q", "fit", str(grid_path), "-o", str(out), "--threshold", "0.05", "--poisson"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no viewpoints" in err and len(err.splitlines()) == 1
    assert not (out / "report.json").exists() and not (out / "surface.json").exists()


def _one_error(capsys: pytest.CaptureFixture[str]) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize(("points", "message"), [
    # issue 13: a grid of identical points ended in the preview (NaN to int), one x 1e305 in LinAlgError
    (lambda: np.full((8, 9, 3), 3.0), "points: the samples span 0 mm (bounding-box diagonal); the limit is at least"),
    (lambda: sphere().points * 1e305, "points: a coordinate of 5e+306 mm; the limit is 1e+12"),
])
def test_degenerate_grids_are_one_line_errors(tmp_path: Path, capsys, points, message: str) -> None:
    path = tmp_path / "g.npz"
    np.savez(path, points=points(), periodic=np.array(False))
    assert main(["fit", str(path), "-o", str(tmp_path / "out"), "--threshold", "0.1"]) == 2
    assert message in _one_error(capsys)


@pytest.mark.parametrize(("option", "message"), [
    # issue 13: --threshold 0 was accepted; --mesh-step 0.0001 tried to allocate 1.4 TiB after the fit
    (["--threshold", "0"], "lasersurf fit: error: threshold: expected a number in (0, 1000000], got 0.0"),
    (["--threshold", "nan"], "threshold: expected a number in (0, 1000000], got nan"),
    (["--max-depth", "99"], "max_depth: expected an integer in [0, 30], got 99"),
    (["--mesh-step", "0.0001"], "--mesh-step 0.0001: about 189001860004 mesh vertices for a 31 x 63 grid; the limit "
                                "is 16000000 (give --mesh-step 0.011 or more)"),
    (["--mesh-step", "-1"], "--mesh-step: expected a positive number of grid samples, got -1.0"),
])
def test_fit_options_out_of_range_are_refused_before_any_work(tmp_path: Path, capsys, option, message) -> None:
    out = tmp_path / "out"
    args = ["-q", "fit", "builtin:sphere", "-o", str(out), *(["--threshold", "0.05"] if option[0] != "--threshold" else [])]
    assert main([*args, *option]) == 2
    assert message in _one_error(capsys)
    assert not any(out.glob("*"))  # nothing written
