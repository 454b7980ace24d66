"""End to end: a simulated scan from rig to surface, its replay, and the session tools."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.surface_io import read_surface_json
from lasersurf.cli import main
from lasersurf.commands.options import Overrides
from lasersurf.config import ScannerConfig
from lasersurf.acquisition.documents import Start
from lasersurf.acquisition.plan import ScanPlan
from lasersurf.scanning import Reconstruction, replay_into
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.triangulation.grid_builder import ReconstructionConfig
from lasersurf.triangulation.rig import RigModel

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"
THRESHOLD = 0.2


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("scan")
    code = main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "32", "--threshold", str(THRESHOLD),
                 "--poisson", "-o", str(out)])
    assert code == 0
    return out


def distances(mesh: o3d.geometry.TriangleMesh, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_simulated_scan_writes_every_output(scan: Path) -> None:
    for name in ("cloud.ply", "grid.npz", "surface.json", "surface.obj", "mesh.ply", "preview.png", "report.json",
                 "ground_truth/object.ply", "ground_truth/rig.toml", "session/session.jsonl", "mesh_poisson.ply"):
        assert (scan / name).is_file(), name
    report = json.loads((scan / "report.json").read_text())
    assert set(report) == {"scan", "fit", "accuracy", "poisson"}
    assert report["scan"]["exit_status"] == "success" and report["scan"]["steps"] == 32
    assert report["scan"]["events"] == 32 * 3  # background + two lasers per step
    assert set(report["scan"]["points_per_laser"]) == {"1", "2"}
    assert {"capture", "reconstruction", "fit"} <= set(report["scan"]["seconds"])
    assert report["fit"]["params"]["threshold"] == THRESHOLD
    grid = read_grid(scan / "grid.npz")
    assert grid.periodic and 32 <= grid.shape[1] <= 64  # a full turn; the lasers' columns merged by azimuth
    assert len(read_surface_json(scan / "surface.json")["control_nets"]) == report["fit"]["final"]["patches"]
    RigModel.from_toml(scan / "ground_truth" / "rig.toml")
    assert len(o3d.io.read_point_cloud(str(scan / "cloud.ply")).points) == sum(report["scan"]["points_per_laser"].values())


def test_cloud_and_surface_match_the_true_object(scan: Path) -> None:
    report = json.loads((scan / "report.json").read_text())
    truth = o3d.io.read_triangle_mesh(str(scan / "ground_truth" / "object.ply"))
    cloud = np.asarray(o3d.io.read_point_cloud(str(scan / "cloud.ply")).points)
    d = distances(truth, cloud)
    assert np.sqrt(np.mean(d**2)) <= 0.1  # the [Triangulation] bound with default noise
    assert report["accuracy"]["cloud"]["rms"] == pytest.approx(float(np.sqrt(np.mean(d**2))), rel=1e-3)
    assert report["accuracy"]["surface"]["rms"] <= 0.5


def test_cloud_has_outward_normals_and_bright_colours(scan: Path) -> None:
    truth = o3d.io.read_triangle_mesh(str(scan / "ground_truth" / "object.ply"))
    cloud = o3d.io.read_point_cloud(str(scan / "cloud.ply"))
    points, normals = np.asarray(cloud.points), np.asarray(cloud.normals)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    true_n = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))["primitive_normals"].numpy()
    cos = np.einsum("ij,ij->i", normals, true_n / np.linalg.norm(true_n, axis=1, keepdims=True))
    assert np.mean(cos > 0) > 0.999 and np.median(cos) > np.cos(np.radians(5.0))
    assert np.asarray(cloud.colors).mean() > 0.5  # the raw background frames average 0.1


def test_poisson_mesh_is_near_the_true_object(scan: Path) -> None:
    report = json.loads((scan / "report.json").read_text())
    truth = o3d.io.read_triangle_mesh(str(scan / "ground_truth" / "object.ply"))
    mesh = o3d.io.read_triangle_mesh(str(scan / "mesh_poisson.ply"))
    assert report["poisson"]["vertices"] == len(mesh.vertices) > 1000
    d = distances(truth, np.asarray(mesh.vertices))
    assert report["accuracy"]["poisson"]["rms"] == pytest.approx(float(np.sqrt(np.mean(d**2))), rel=1e-3)
    assert np.sqrt(np.mean(d**2)) <= 0.1 and np.quantile(d, 0.99) <= 0.5


def test_surface_is_within_the_threshold_of_the_grid(scan: Path) -> None:
    report = json.loads((scan / "report.json").read_text())
    mesh = o3d.io.read_triangle_mesh(str(scan / "mesh.ply"))
    grid = read_grid(scan / "grid.npz")
    d = distances(mesh, grid.points[grid.valid])
    # squares that reach one sample across without meeting the threshold (at the vase's rim) are
    # flagged in the report; the rest of the grid is within it (the mesh's facets add ~1 %)
    assert np.mean(d <= THRESHOLD * 1.05) >= 0.97
    assert report["fit"]["final"]["rms_bound"] <= THRESHOLD / 2


def test_replay_reproduces_grid_and_surface_exactly(scan: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay"
    assert main(["-q", "replay", str(scan / "session"), "-o", str(out)]) == 0  # the recorded options
    live, again = read_grid(scan / "grid.npz"), read_grid(out / "grid.npz")
    np.testing.assert_array_equal(live.points, again.points)
    a, b = read_surface_json(scan / "surface.json"), read_surface_json(out / "surface.json")
    np.testing.assert_array_equal(a["control_nets"], b["control_nets"])
    np.testing.assert_array_equal(a["cells"], b["cells"])
    assert (scan / "cloud.ply").read_bytes() == (out / "cloud.ply").read_bytes()
    assert json.loads((out / "report.json").read_text())["fit"]["params"]["threshold"] == THRESHOLD


def test_replay_options_override_the_recorded_ones(scan: Path, tmp_path: Path) -> None:
    out = tmp_path / "coarse"
    assert main(["-q", "replay", str(scan / "session"), "--threshold", "1.0", "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["fit"]["params"]["threshold"] == 1.0
    assert report["fit"]["final"]["patches"] < json.loads((scan / "report.json").read_text())["fit"]["final"]["patches"]


def test_replay_into_writes_what_the_replay_command_writes(scan: Path, tmp_path: Path) -> None:
    """The callable behind ``lasersurf replay`` (batch workers call it): same files, same bytes."""
    by_cli, by_call = tmp_path / "cli", tmp_path / "call" / "nested"
    assert main(["-q", "replay", str(scan / "session"), "--threshold", "1.0", "-o", str(by_cli)]) == 0
    report = replay_into(scan / "session", by_call, overrides=Overrides(threshold=1.0))  # creates the folder
    assert report["fit"]["params"]["threshold"] == 1.0
    assert report == json.loads((by_call / "report.json").read_text())
    names = sorted(p.name for p in by_cli.iterdir())
    assert names == sorted(p.name for p in by_call.iterdir())
    for name in names:
        if name != "report.json":  # which holds the seconds each stage took
            assert (by_cli / name).read_bytes() == (by_call / name).read_bytes(), name


def test_overrides_replace_only_what_was_given() -> None:
    base = ScannerConfig()
    assert Overrides()(base) == base
    changed = Overrides(steps=12, threshold=0.3)(base)
    assert changed.plan.steps_per_revolution == 12 and changed.fit.threshold == 0.3
    assert changed.detection == base.detection and changed.fit.initial == base.fit.initial


def test_info_describes_a_complete_session(scan: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(scan / "session"), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "96 captures, 32 of 32 steps complete" in out and "complete: stop success" in out


def test_resuming_a_finished_scan_is_a_one_line_error(scan: Path, tmp_path: Path, capsys) -> None:
    code = main(["scan", "--simulate", "--config", str(CONFIG), "--resume", str(scan / "session"), "-o", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing to resume" in err[0] and f"lasersurf replay {scan / 'session'}" in err[0]


def test_replay_of_a_missing_session_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    assert main(["replay", str(tmp_path / "nope"), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a session" in err[0]


def test_a_half_turn_reports_its_steps_live_and_on_replay(tmp_path: Path) -> None:
    config = tmp_path / "half.toml"
    config.write_text(CONFIG.read_text().replace("steps_per_revolution = 24", "steps_per_revolution = 16\nend_deg = 180.0"))
    live, again = tmp_path / "live", tmp_path / "replay"
    assert main(["-q", "scan", "--simulate", "--config", str(config), "-o", str(live)]) == 0
    assert main(["-q", "replay", str(live / "session"), "-o", str(again)]) == 0
    for out in (live, again):
        scan = json.loads((out / "report.json").read_text())["scan"]
        assert scan["steps"] == 8 and scan["lasers"] == [1, 2] and scan["events"] == 8 * 3, out
        assert scan["grid"]["periodic"] is False


def test_reconstruction_takes_the_boards_motor_steps_from_the_start_document() -> None:
    rig = ciclop_small().rig
    recon = Reconstruction(ReconstructionConfig(), rig)
    recon(Start(uid="u", time=0.0, plan=ScanPlan(steps_per_revolution=30).to_dict(),
                board={"type": "HorusBoard", "steps_per_rev": 1600}, camera={}))
    assert recon.builder is not None and recon.builder.steps_per_rev == 1600
    assert recon.plan == ScanPlan(steps_per_revolution=30)


def test_a_webcam_scan_records_its_camera_and_stays_on_the_object(tmp_path: Path) -> None:
    code = main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "12", "--noise", "webcam",
                 "-o", str(tmp_path / "webcam")])
    assert code == 0
    report = json.loads((tmp_path / "webcam" / "report.json").read_text())
    assert report["scan"]["simulated"]["noise"] == "webcam" and report["scan"]["simulated"]["effects"] == []
    cloud = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "webcam" / "cloud.ply")).points)
    d = distances(o3d.io.read_triangle_mesh(str(tmp_path / "webcam" / "ground_truth" / "object.ply")), cloud)
    # the default detection keeps the cloud on the object (with a fixed 12 DN threshold its median was 15 mm off)
    assert len(cloud) > 1000 and np.median(d) < 0.3 and np.percentile(d, 95) < 1.0, (len(cloud), np.percentile(d, [50, 95]))
    code = main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", "8", "--effects", "jpeg,drift",
                 "-o", str(tmp_path / "two")])
    report = json.loads((tmp_path / "two" / "report.json").read_text())
    assert code == 0 and report["scan"]["simulated"]["effects"] == ["jpeg", "drift"]
