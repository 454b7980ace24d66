"""``lasersurf merge``: two simulated scans of the animal figure, the second turned over by a known
rotation, registered (FPFH + RANSAC, point-to-plane ICP) and merged; checked against the transform
between the two true objects (the simulator's ground truth, recovered by Kabsch from their vertices).

The default tests use the two clouds shipped in ``tests/data/merge-animal`` (made by this module's
``make_fixture``: ``python tests/lasersurf/test_merge_command.py OUTDIR``); the slow one scans both
poses itself.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from lasersurf.cli import main
from lasersurf.triangulation.grid_builder import write_cloud_ply
from lasersurf.triangulation.registration import rotation_angle_deg

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "sim-small.toml"
FIXTURE = ROOT / "tests" / "data" / "merge-animal"
TURN = (35.0, 180.0)  # the second pose: turned upside down (180 deg about x), then 35 deg about z
STEPS = 96


def rotation(z_deg: float, x_deg: float) -> np.ndarray:
    a, b = math.radians(z_deg), math.radians(x_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    return rz @ rx


def kabsch(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rigid (4, 4) transform taking corresponding ``source`` points onto ``target``."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    r = vt.T @ d @ u.T
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, ct - r @ cs
    return out


def scan_two_poses(work: Path, steps: int = STEPS) -> tuple[Path, Path, np.ndarray]:
    """Scan the animal upright and turned over; return both output folders and the true transform
    from the second scan's frame to the first's."""
    from lasersurf.simulators.scene import make_object

    obj = make_object("animal", 60.0)
    turned = obj.vertices @ rotation(*TURN).T
    outs = []
    for name, vertices in (("upright", obj.vertices), ("turned", turned)):
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(obj.triangles))
        path = work / f"{name}.ply"
        o3d.io.write_triangle_mesh(str(path), mesh)
        size = float((vertices.max(axis=0) - vertices.min(axis=0)).max())  # scale 1: the simulator places it by size
        out = work / name
        assert main(["-q", "scan", "--simulate", "--config", str(CONFIG), "--steps", str(steps), "--object", str(path),
                     "--object-size", repr(size), "-o", str(out)]) == 0
        outs.append(out)
    a, b = (np.asarray(o3d.io.read_triangle_mesh(str(o / "ground_truth" / "object.ply")).vertices) for o in outs)
    truth = kabsch(b, a)
    assert np.abs(b @ truth[:3, :3].T + truth[:3, 3] - a).max() < 1e-6  # the same vertices, rigidly moved
    return outs[0], outs[1], truth


def make_fixture(target: Path) -> None:
    """Write ``upright/cloud.ply``, ``turned/cloud.ply`` and ``truth.json`` (the shipped fixture)."""
    work = target / "work"
    work.mkdir(parents=True)
    a, b, truth = scan_two_poses(work)
    for src in (a, b):
        (target / src.name).mkdir()
        shutil.copy(src / "cloud.ply", target / src.name / "cloud.ply")
    (target / "truth.json").write_text(json.dumps({"transform_turned_to_upright": truth.tolist(), "steps": STEPS,
                                                   "turn_z_x_deg": list(TURN)}, indent=2) + "\n")
    shutil.rmtree(work)


def errors(report: dict, truth: np.ndarray) -> tuple[float, float]:
    got = np.array(report["merge"]["registrations"][0]["transform"])
    return rotation_angle_deg(got[:3, :3] @ truth[:3, :3].T), float(np.linalg.norm(got[:3, 3] - truth[:3, 3]))


def test_the_turned_over_scan_is_registered_within_half_a_degree_and_half_a_millimetre(tmp_path: Path) -> None:
    truth = np.array(json.loads((FIXTURE / "truth.json").read_text())["transform_turned_to_upright"])
    assert rotation_angle_deg(truth[:3, :3]) > 170  # turned over indeed
    out = tmp_path / "merged"
    assert main(["-q", "merge", str(FIXTURE / "upright"), str(FIXTURE / "turned"), "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    angle, shift = errors(report, truth)
    assert angle < 0.5 and shift < 0.5, (angle, shift)
    reg = report["merge"]["registrations"][0]
    assert reg["rms_mm"] < 0.2 and reg["overlap"] > 0.8
    merged = o3d.io.read_point_cloud(str(out / "cloud.ply"))
    assert merged.has_normals() and len(merged.points) == report["merge"]["points"] == sum(report["merge"]["points_per_scan"])
    mesh = o3d.io.read_triangle_mesh(str(out / "mesh_poisson.ply"))
    assert len(mesh.triangles) == report["poisson"]["triangles"] > 1000
    assert "accuracy" not in report  # the shipped clouds come without their ground_truth/


def test_the_merged_cloud_puts_both_scans_on_one_surface(tmp_path: Path) -> None:
    out = tmp_path / "merged"
    assert main(["-q", "merge", str(FIXTURE / "upright"), str(FIXTURE / "turned"), "--no-poisson", "-o", str(out)]) == 0
    upright = o3d.io.read_point_cloud(str(FIXTURE / "upright" / "cloud.ply"))
    merged = o3d.io.read_point_cloud(str(out / "cloud.ply"))
    turned = np.asarray(merged.points)[len(upright.points):]
    # the moved second scan lies on the first one's surface where they overlap (open3d distances)
    d = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(turned)).compute_point_cloud_distance(upright))
    assert np.median(d) < 0.5
    assert not (out / "mesh_poisson.ply").exists()


def test_an_untrimmed_merged_mesh_is_closed(tmp_path: Path) -> None:
    out = tmp_path / "merged"
    assert main(["-q", "merge", str(FIXTURE / "upright"), str(FIXTURE / "turned"), "--poisson-trim", "0",
                 "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["poisson"]["trimmed_vertices"] == 0 and report["poisson"]["closed"]
    assert o3d.io.read_triangle_mesh(str(out / "mesh_poisson.ply")).is_edge_manifold(allow_boundary_edges=False)


def test_bad_inputs_are_one_line_errors_and_leave_no_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    upright = FIXTURE / "upright"
    bare = tmp_path / "bare"
    bare.mkdir()
    write_cloud_ply(bare / "cloud.ply", np.random.default_rng(0).normal(size=(500, 3)))  # no normals
    cases = [
        ([str(upright)], "two or more SCAN"),
        ([str(upright), str(tmp_path / "missing")], "no cloud.ply here"),
        ([str(upright), str(bare)], "has no normals"),
    ]
    for scans, message in cases:
        out = tmp_path / "out"
        assert main(["-q", "merge", *scans, "-o", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        assert not out.exists() or not any(out.iterdir())
    assert main(["-q", "merge", str(upright), str(bare), "-o", str(bare)]) == 2
    assert "not empty" in capsys.readouterr().err


@pytest.mark.slow
def test_two_fresh_scans_register_within_half_a_degree_and_half_a_millimetre(tmp_path: Path) -> None:
    a, b, truth = scan_two_poses(tmp_path)
    out = tmp_path / "merged"
    assert main(["-q", "merge", str(a), str(b), "-o", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    angle, shift = errors(report, truth)
    assert angle < 0.5 and shift < 0.5, (angle, shift)
    # against the upright scan's true object: the merged cloud as close to it as each scan is to its
    # own (the registration adds nothing visible; 0.132 mm merged, 0.123 / 0.140 mm the scans), and
    # covering more of it
    acc = report["accuracy"]
    own = [json.loads((o / "report.json").read_text())["accuracy"]["cloud"]["rms"] for o in (a, b)]
    assert acc["cloud"]["rms"] <= 1.05 * max(own), (acc["cloud"]["rms"], own)
    assert acc["poisson"]["rms"] < 2 * acc["cloud"]["rms"]
    assert acc["coverage"]["merged"] > acc["coverage"]["reference"] + 0.05


if __name__ == "__main__":
    make_fixture(Path(sys.argv[1]))
