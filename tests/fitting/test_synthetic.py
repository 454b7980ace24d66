"""Built-in synthetic grids and the exact shapes' distance functions."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.fitting.errors import GridError
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.synthetic import (
    BUILTINS,
    builtin,
    cylinder,
    cylinder_distance,
    plane_wave,
    sphere,
    sphere_distance,
    torus,
    torus_distance,
    vase,
    vase_distance,
    vase_profile,
)


def test_paper_sphere_layout() -> None:
    grid = sphere()
    assert isinstance(grid, Grid)
    assert grid.shape == (31, 63) and grid.periodic and grid.units == "mm"
    assert grid.valid_count == 31 * 63
    np.testing.assert_allclose(grid.angles, np.arange(63) * 360.0 / 63)
    assert np.all(np.diff(grid.heights) > 0), "row 0 at the bottom, rows going up"
    np.testing.assert_allclose(grid.points[..., 2], np.broadcast_to(grid.heights[:, None], (31, 63)), atol=1e-12)
    assert sphere_distance(grid.points, 50.0).max() < 1e-12
    # poles avoided: no row collapsed, the extreme rows half a row step from the poles
    assert np.abs(grid.points[..., 2]).max() < 50.0 * np.cos(np.pi / 2 / 31) + 1e-9
    assert np.ptp(grid.points[0], axis=0)[:2].min() > 1.0
    # column j at angle 360 j / 63 degrees
    j = 10
    np.testing.assert_allclose(np.degrees(np.arctan2(grid.points[15, j, 1], grid.points[15, j, 0])), 360 * j / 63)


def test_sphere_with_poles_has_exactly_collapsed_rows() -> None:
    grid = sphere(rows=9, cols=12, radius=2.0, poles=True)
    assert np.all(grid.points[0] == [0.0, 0.0, -2.0])
    assert np.all(grid.points[-1] == [0.0, 0.0, 2.0])
    assert np.ptp(grid.points[1], axis=0)[:2].min() > 0.1
    assert sphere_distance(grid.points, 2.0).max() < 1e-15


@pytest.mark.parametrize(
    "grid,distance,periodic",
    [
        (cylinder(), lambda p: cylinder_distance(p, 30.0, 80.0), True),
        (torus(), lambda p: torus_distance(p, 40.0, 15.0), True),
        (vase(), lambda p: vase_distance(p), True),
        (sphere(radius=7.0), lambda p: sphere_distance(p, 7.0), True),
    ],
)
def test_samples_lie_on_the_exact_shape(grid: Grid, distance, periodic: bool) -> None:
    assert grid.periodic is periodic
    assert distance(grid.points).max() < 1e-9
    assert grid.units == "mm" and grid.angles is not None and grid.heights is not None


@pytest.mark.parametrize(
    "make,distance",
    [
        (lambda **kw: sphere(**kw), lambda p: sphere_distance(p, 50.0)),
        (lambda **kw: cylinder(**kw), lambda p: cylinder_distance(p, 30.0, 80.0)),
        (lambda **kw: torus(**kw), lambda p: torus_distance(p, 40.0, 15.0)),
        (lambda **kw: vase(**kw), lambda p: vase_distance(p)),
    ],
)
def test_noise_is_along_the_normal_with_the_given_std(make, distance) -> None:
    grid = make(noise=0.1, rng=7)
    d = distance(grid.points)
    rms = float(np.sqrt(np.mean(d**2)))
    assert 0.095 < rms < 0.105
    # nominal rows are kept in the metadata, untouched by noise
    np.testing.assert_array_equal(grid.heights, make().heights)


def test_cylinder_and_vase_rows_are_heights() -> None:
    for grid, top in ((cylinder(), 80.0), (vase(), 100.0)):
        np.testing.assert_allclose(grid.points[..., 2], np.broadcast_to(grid.heights[:, None], grid.shape), atol=1e-12)
        assert grid.heights[0] == 0.0 and grid.heights[-1] == pytest.approx(top)


def test_torus_is_open_in_rows() -> None:
    grid = torus(rows=30, cols=40, tube_span=300.0)
    rho = np.hypot(grid.points[..., 0], grid.points[..., 1])
    psi = np.degrees(np.arctan2(grid.points[..., 2], rho - 40.0))
    np.testing.assert_allclose(psi[:, 0], np.linspace(-150, 150, 30), atol=1e-9)
    # the first and last rows are 60 degrees of tube apart: the grid does not close in rows
    assert np.linalg.norm(grid.points[0] - grid.points[-1], axis=-1).min() > 10.0


def test_plane_wave_is_open() -> None:
    grid = plane_wave()
    assert not grid.periodic and grid.angles is None
    x, y, z = np.moveaxis(grid.points, -1, 0)
    k = 2 * np.pi / 60.0
    np.testing.assert_allclose(y, 5.0 * np.sin(k * x) * np.cos(k * z), atol=1e-12)


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.5])
@pytest.mark.parametrize("make", [sphere, plane_wave])
def test_holes_exact_count_in_blobs(fraction: float, make) -> None:
    grid = make(holes=fraction, rng=3)
    missing = ~grid.valid
    assert missing.sum() == round(fraction * missing.size)
    # blobs: most missing samples have missing neighbours (salt would give about `fraction`)
    pad = np.pad(missing, 1, constant_values=False)
    neighbours = pad[:-2, 1:-1] & pad[2:, 1:-1] | pad[1:-1, :-2] & pad[1:-1, 2:]
    assert (neighbours & missing).sum() / missing.sum() > 0.6
    assert np.isnan(grid.points[missing]).all() and np.isfinite(grid.points[~missing]).all()


def test_deterministic_given_rng() -> None:
    a = vase(noise=0.3, holes=0.1, rng=11)
    b = vase(noise=0.3, holes=0.1, rng=np.random.default_rng(11))
    np.testing.assert_array_equal(a.points, b.points)
    c = vase(noise=0.3, holes=0.1, rng=12)
    assert not np.array_equal(a.points, c.points, equal_nan=True)
    np.testing.assert_array_equal(vase(noise=0.3).points, vase(noise=0.3, rng=0).points)


def test_builtin_registry() -> None:
    assert set(BUILTINS) == {"sphere", "cylinder", "torus", "vase", "plane_wave"}
    np.testing.assert_array_equal(builtin("sphere", rows=9).points, sphere(rows=9).points)
    with pytest.raises(GridError, match="'cube'; expected one of cylinder, plane_wave, sphere, torus, vase"):
        builtin("cube")
    with pytest.raises(GridError, match="has no option colour"):
        builtin("vase", colour="red")


@pytest.mark.parametrize(
    "call,match",
    [
        (lambda: sphere(rows=3), "rows must be an integer >= 4"),
        (lambda: sphere(cols=10.5), "cols must be an integer >= 4"),
        (lambda: cylinder(radius=-1.0), "radius must be a positive"),
        (lambda: torus(minor_radius=50.0), "minor_radius < major_radius"),
        (lambda: torus(tube_span=360.0), "tube_span"),
        (lambda: vase(bump_amplitude=40.0), "profile reaches radius"),
        (lambda: sphere(holes=1.0), r"holes must be a fraction in \[0, 1\)"),
        (lambda: sphere(noise=-0.1), "noise must be"),
        (lambda: plane_wave(wavelength=0.0), "wavelength must be"),
    ],
)
def test_bad_options(call, match: str) -> None:
    with pytest.raises(GridError, match=match):
        call()


def test_vase_profile_derivatives() -> None:
    z = np.linspace(0.0, 100.0, 101)
    h = 1e-5
    r, r1, r2 = vase_profile(z, order=2)
    np.testing.assert_allclose(r1, (vase_profile(z + h)[0] - vase_profile(z - h)[0]) / (2 * h), atol=1e-7)
    slope = (vase_profile(z + h, order=1)[1] - vase_profile(z - h, order=1)[1]) / (2 * h)
    np.testing.assert_allclose(r2, slope, atol=1e-6)


def test_vase_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    s = np.linspace(0.0, 100.0, 40_001)
    profile = np.stack([vase_profile(s)[0], s], axis=1)
    z = rng.uniform(5.0, 95.0, 40)
    theta = rng.uniform(0, 2 * np.pi, 40)
    rho = vase_profile(z)[0] + rng.uniform(-3.0, 3.0, 40)
    points = np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=1)
    got = vase_distance(points)
    # brute force: distance to the profile polyline (40 000 segments, chord error < 1e-7 mm)
    a, ab = profile[:-1], np.diff(profile, axis=0)
    brute = []
    for q in np.stack([rho, z], axis=1):
        t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        brute.append(np.min(np.linalg.norm(a + t[:, None] * ab - q, axis=1)))
    np.testing.assert_allclose(got, brute, atol=1e-6)


def test_distances_of_known_points() -> None:
    assert sphere_distance(np.array([[0.0, 0.0, 53.0], [1.0, 0.0, 0.0]]), 50.0).tolist() == [3.0, 49.0]
    near_cylinder = np.array([[33.0, 0.0, 40.0], [30.0, 0.0, 84.0], [0.0, 27.0, -4.0]])
    np.testing.assert_allclose(cylinder_distance(near_cylinder, 30.0, 80.0), [3.0, 4.0, 5.0])
    near_torus = np.array([[40.0, 0.0, 0.0], [0.0, 58.0, 0.0], [40.0, 0.0, 17.0]])
    np.testing.assert_allclose(torus_distance(near_torus, 40.0, 15.0), [15.0, 3.0, 2.0])
    assert np.isnan(sphere_distance(np.full((2, 3), np.nan), 1.0)).all()
    assert np.isnan(vase_distance(np.full((1, 1, 3), np.nan))).all()
