"""A simulated turntable scan of an object that is not star-shaped: the surface against the truth.

The grid (tests/data/animal-scan, see its README) is the merged grid of a 90-step scan of the
built-in ``animal`` on the small simulated Ciclop; the true object is rebuilt from the same
simulator code and compared with open3d's ray casting, an independent measure.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from lasersurf.fitting import fit
from lasersurf.fitting.grid_io import read_grid
from lasersurf.simulators.scene import make_object

SCAN = ("animal-scan", "grid.npz")


@pytest.fixture(scope="module")
def scan(data_dir):
    grid = read_grid(data_dir.joinpath(*SCAN))
    truth = make_object("animal", 80.0).to_legacy_mesh()  # the scan's object: default size 80 mm
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    return grid, fit(grid, threshold=0.1), scene


def test_surface_follows_the_true_object(scan):
    grid, result, scene = scan
    cloud = scene.compute_distance(o3d.core.Tensor(grid.points[grid.valid].astype(np.float32))).numpy()
    vertices, _ = result.tessellate()
    surface = scene.compute_distance(o3d.core.Tensor(vertices.astype(np.float32))).numpy()
    # the targets: surface p99 <= 1 mm and <= 5 x the cloud's p99
    assert np.percentile(surface, 99) <= 1.0
    assert np.percentile(surface, 99) <= 5 * np.percentile(cloud, 99)
    assert result.report()["cuts"]["cut_edges"] > 0  # folds and occlusions are cut


def test_mesh_faces_point_out_of_the_object(scan):
    grid, result, scene = scan
    v, t = result.tessellate()
    a, b, c = (v[t[:, k]] for k in range(3))
    centre = ((a + b + c) / 3).astype(np.float32)
    truth_normals = scene.compute_closest_points(o3d.core.Tensor(centre))["primitive_normals"].numpy()
    outward = np.einsum("nk,nk->n", np.cross(b - a, c - a), truth_normals) > 0
    assert outward.mean() >= 0.95


def test_samples_left_over_the_threshold_are_in_the_warning(scan):
    _, result, _ = scan
    final = result.report()["final"]
    if final["over_threshold"]:
        assert result.warning() is not None and str(final["over_threshold"]) in result.warning()
    else:
        assert result.warning() is None
