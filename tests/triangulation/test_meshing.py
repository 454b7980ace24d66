"""Poisson meshes of oriented clouds (open3d's screened Poisson), against the analytic surface."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.triangulation.meshing import MeshingError, poisson_mesh


def sphere_cloud(n: int = 4000, radius: float = 20.0, *, rng: int = 0, cap: float = -1.0) -> tuple[np.ndarray, np.ndarray]:
    """Points on a sphere above ``z = cap * radius`` (a turntable scan misses the bottom) and their normals."""
    g = np.random.default_rng(rng)
    d = g.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] >= cap][:n]
    return radius * d, d


def test_a_full_sphere_is_closed_and_on_the_sphere() -> None:
    p, n = sphere_cloud()
    mesh = poisson_mesh(p, n, depth=7, trim=0.0)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert mesh.closed and mesh.trimmed == 0
    assert np.abs(r - 20.0).max() < 0.3  # 40 mm at depth 7: 0.34 mm cells
    # counter-clockwise from outside: the triangles' normals point away from the centre
    v, t = mesh.vertices, mesh.triangles
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    assert np.mean(np.einsum("ij,ij->i", fn, v[t].mean(axis=1)) > 0) > 0.999


def test_trimming_removes_the_unsupported_cap_where_no_point_was_seen() -> None:
    p, n = sphere_cloud(cap=-0.5)  # nothing below 30 deg south
    full = poisson_mesh(p, n, depth=7, trim=0.0)
    trimmed = poisson_mesh(p, n, depth=7, trim=0.05)
    err_full = np.abs(np.linalg.norm(full.vertices, axis=1) - 20.0)
    err = np.abs(np.linalg.norm(trimmed.vertices, axis=1) - 20.0)
    assert trimmed.trimmed > 0 and not trimmed.closed
    assert err.max() < err_full.max()
    assert np.quantile(err, 0.99) < 0.3


def test_bad_clouds_are_one_line_errors() -> None:
    p, n = sphere_cloud(200)
    with pytest.raises(MeshingError, match="at least 100 points"):
        poisson_mesh(p[:10], n[:10])
    with pytest.raises(MeshingError, match="finite points and normals"):
        poisson_mesh(p, n[:-1])
    with pytest.raises(MeshingError, match="trim"):
        poisson_mesh(p, n, trim=1.0)
