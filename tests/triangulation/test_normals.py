"""Normals from the grid neighbourhood: analytic surfaces, depth jumps, orientation, and a simulated scan
against the true object's normals (the simulator's exact ground truth, open3d ray casting)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.triangulation.grid_builder import GridBuilder
from lasersurf.triangulation.normals import NormalsError, grid_normals


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def turntable_sphere(rows: int = 60, cols: int = 48, radius: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """A sphere sampled as a turntable grid (rows by latitude, columns by azimuth) and its cameras."""
    lat = np.linspace(-1.2, 1.2, rows)[:, None]
    az = np.linspace(0, 2 * np.pi, cols, endpoint=False)[None, :]
    p = radius * np.stack([np.cos(lat) * np.cos(az), np.cos(lat) * np.sin(az), np.sin(lat) + 0 * az], axis=2)
    view = 300.0 * np.stack([np.cos(az[0] + 0.3), np.sin(az[0] + 0.3), 0.2 + 0 * az[0]], axis=1)
    return p, view


def test_sphere_normals_are_radial_and_face_the_cameras() -> None:
    p, view = turntable_sphere()
    n, est = grid_normals(p, view, periodic=True)
    truth = (p / np.linalg.norm(p, axis=2, keepdims=True)).reshape(-1, 3)
    assert est.all()
    err = angles_deg(n.reshape(-1, 3), truth).reshape(n.shape[:2])
    assert err[2:-2].max() < 0.05  # central differences along both grid lines
    assert err.max() < 2.5  # one-sided along the rows at the borders: half a row's turn
    assert np.allclose(np.linalg.norm(n, axis=2), 1.0)


def test_normals_flip_to_the_camera_side() -> None:
    p, view = turntable_sphere()
    inside = np.zeros_like(view)  # cameras at the centre: the inner side faces them
    n, _ = grid_normals(p, inside, periodic=True)
    truth = (p / np.linalg.norm(p, axis=2, keepdims=True)).reshape(-1, 3)
    assert angles_deg(n.reshape(-1, 3), -truth).max() < 2.5


def test_a_depth_jump_does_not_mix_the_two_sheets() -> None:
    # a plane z = 0 whose upper rows jump 30 mm forward onto a plane tilted 45 deg
    x, y = np.meshgrid(np.arange(20.0), np.arange(30.0))
    p = np.stack([x, y, np.zeros_like(x)], axis=2)
    p[15:, :, 2] = 30.0 + (y[15:] - 15.0)
    view = np.tile([10.0, 15.0, 500.0], (20, 1))
    n, est = grid_normals(p, view, periodic=False)
    assert est.all()
    assert angles_deg(n[:15].reshape(-1, 3), np.tile([0, 0, 1.0], (300, 1))).max() < 1e-4
    tilted = np.array([0.0, -1.0, 1.0]) / np.sqrt(2)
    assert angles_deg(n[15:].reshape(-1, 3), np.tile(tilted, (300, 1))).max() < 1e-4


def test_isolated_points_face_the_camera_and_holes_stay_holes() -> None:
    p = np.full((5, 5, 3), np.nan)
    p[2, 2] = [1.0, 2.0, 3.0]
    p[0, 0] = [1.0, 2.0, 3.0]
    view = np.tile([1.0, 2.0, 13.0], (5, 1))
    n, est = grid_normals(p, view, periodic=False)
    assert not est.any()
    assert np.allclose(n[2, 2], [0, 0, 1]) and np.isnan(n[1, 1]).all()


def test_viewpoints_must_match_the_columns() -> None:
    with pytest.raises(NormalsError, match="one per column"):
        grid_normals(np.zeros((4, 5, 3)), np.zeros((4, 3)), periodic=False)


@pytest.fixture(scope="module")
def vase_scan() -> tuple[GridBuilder, o3d.geometry.TriangleMesh]:
    sim = ciclop_small()
    scene = Scene(object=make_object("vase", 60.0))
    renderer = Renderer(scene, sim)
    rng = np.random.default_rng(3)
    builder = GridBuilder(sim.rig)
    steps = 24
    for step in range(steps):
        angle = step * 360.0 / steps
        builder.add(step, angle, 0, renderer.render(angle, (), rng))
        for k in (1, 2):
            builder.add(step, angle, k, renderer.render(angle, {k}, rng))
    return builder, scene.object_mesh(0.0)


def test_scan_normals_match_the_true_objects(vase_scan) -> None:
    builder, truth = vase_scan
    points, _, _ = builder.cloud()
    normals, est = builder.normals()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    closest = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    true_n = closest["primitive_normals"].numpy().astype(np.float64)  # outward: the mesh is CCW from outside
    err = angles_deg(normals, true_n / np.linalg.norm(true_n, axis=1, keepdims=True))
    assert est.mean() > 0.99
    # 24 steps: 15 deg between columns across the vase's six bumps (open3d's 20-nearest-neighbour
    # normals of the same cloud: 2.3 deg median, 7.7 deg p95, unsigned)
    assert np.median(err) < 4.0 and np.quantile(err, 0.95) < 12.0, np.quantile(err, [0.5, 0.95, 0.99])
    assert np.mean(err < 90.0) > 0.999  # outward, toward the camera that saw them


def test_cloud_colours_are_bright_and_keep_the_objects_hue(vase_scan, tmp_path) -> None:
    builder, _ = vase_scan
    _, colours, _ = builder.cloud()
    report = builder.colour_report()
    assert 5.0 < report["exposure_gain"][0] <= report["exposure_gain"][1] < 10.0  # the frames average ~0.1
    builder.write(tmp_path)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "cloud.ply"))
    assert cloud.has_normals() and np.array_equal(np.round(np.asarray(cloud.colors) * 255), colours)
    rgb = colours.astype(np.float64)
    assert 0.5 * 255 < rgb.mean() < 0.9 * 255
    # the vase's albedo is (0.85, 0.80, 0.75) RGB on a near-grey platform and wall: it stays warm
    assert rgb[:, 0].mean() / rgb[:, 1].mean() == pytest.approx(0.85 / 0.80, abs=0.04)
    assert rgb[:, 2].mean() / rgb[:, 1].mean() == pytest.approx(0.75 / 0.80, abs=0.04)
