"""Exact closest-point distances against the independent measure of ``conftest.py``.

The independent measure searches every patch of the surface (boxes against a dense lattice's
nearest point), evaluates eq 1 in the power basis and refines with scipy's least squares: a
different algorithm on different code. Agreement is asked within 1 % of the distance plus 1e-9
of the grid's size, at every sample checked.
"""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.fitting import BezierSurface, Grid, fit, surface_distance
from lasersurf.fitting.grid_io import read_grid
from lasersurf.fitting.synthetic import vase

BUNNY = ("stanford-bunny-range", "bun000.ply")
SCAN = ("animal-scan", "grid.npz")


def check_against_independent(result, rows, cols, independent) -> None:
    grid = result.grid
    ours = result.errors[rows, cols]
    theirs = independent(result.control_nets, grid.points[rows, cols])
    tolerance = 0.01 * theirs + 1e-9 * grid.extent()
    worst = int(np.argmax(np.abs(ours - theirs) - tolerance))
    assert np.all(np.abs(ours - theirs) <= tolerance), (
        f"sample {rows[worst], cols[worst]}: ours {ours[worst]:.6g}, independent {theirs[worst]:.6g}"
    )
    assert result.converged[rows, cols].all()


def sample_set(result, count: int, rng: int) -> tuple[np.ndarray, np.ndarray]:
    """The fitted samples to check: random ones, the worst ones, and ones on patch borders and
    T-junction edges (where the closest point may lie on a neighbour)."""
    gen = np.random.default_rng(rng)
    rr, cc = np.nonzero(result.fitted)
    pick = gen.choice(len(rr), size=min(count, len(rr)), replace=False)
    errors = result.errors[rr, cc]
    worst = np.argsort(errors)[-count // 4:]
    r0, r1, c0, c1 = result.cells.T
    on_border = np.isin(rr, np.concatenate([r0, r1])) | np.isin(cc, np.concatenate([c0, c1]) % result.grid.shape[1])
    border = gen.choice(np.flatnonzero(on_border), size=min(count // 2, int(on_border.sum())), replace=False)
    take = np.unique(np.concatenate([pick, worst, border]))
    return rr[take], cc[take]


@pytest.fixture(scope="module")
def bunny_fit(data_dir):
    return fit(read_grid(data_dir.joinpath(*BUNNY)), threshold=0.0005)


@pytest.fixture(scope="module")
def scan_fit(data_dir):
    return fit(read_grid(data_dir.joinpath(*SCAN)), threshold=0.1)


def test_bunny_distances_match_an_independent_measure(bunny_fit, independent):
    rows, cols = sample_set(bunny_fit, 400, rng=1)
    check_against_independent(bunny_fit, rows, cols, independent)


def test_scan_distances_match_an_independent_measure(scan_fit, independent):
    assert scan_fit.grid.periodic  # across the seam of a turntable scan too
    rows, cols = sample_set(scan_fit, 400, rng=2)
    seam = np.nonzero(scan_fit.fitted[:, [0, -1]])
    rows = np.concatenate([rows, seam[0][:60]])
    cols = np.concatenate([cols, np.where(seam[1][:60] == 0, 0, scan_fit.grid.shape[1] - 1)])
    check_against_independent(scan_fit, rows, cols, independent)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["bunny", "scan"])
def test_every_sample_matches_the_independent_measure(which, bunny_fit, scan_fit, independent):
    result = bunny_fit if which == "bunny" else scan_fit
    rows, cols = np.nonzero(result.fitted)
    check_against_independent(result, rows, cols, independent)


def test_the_closest_point_may_lie_on_a_neighbouring_patch():
    # a flat sheet of two patches; a sample of the left patch lifted and pushed across the edge
    i, j = np.meshgrid(np.arange(9.0), np.arange(17.0), indexing="ij")
    points = np.stack([j, i, np.zeros_like(i)], axis=-1)
    points[4, 7] = [9.6, 4.0, 0.3]  # its grid cell is left of the edge at column 8
    result = fit(Grid(points), threshold=10.0, initial=(1, 2), cuts=False, stencil="paper")
    surface = result.surface
    assert surface.patch_count == 2
    closest = surface_distance(surface, points[4:5, 7], np.array([4]), np.array([7]))
    own = surface.owner[4, 7]
    assert closest.patch[0] != own and closest.converged[0]
    assert closest.distance[0] == pytest.approx(0.3, abs=0.02)  # straight above the sheet
    assert closest.parametric[0] > 2.0  # at its own parameter it is 2.6 away along the sheet


def test_distances_never_exceed_the_parametric_ones_and_are_kkt_points(bunny_fit):
    result = bunny_fit
    fitted = result.fitted & np.isfinite(result.parametric_errors)
    assert np.all(result.errors[fitted] <= result.parametric_errors[fitted] + 1e-15)
    assert result.converged[result.fitted].all()
    assert result.report()["final"]["not_converged"] == 0


def check_report_against_every_exact_distance(result) -> None:
    """The report's max, p99 and count over the threshold, from bounds and a subset of exact
    distances, equal those of the exact distances of every sample (``errors``, measured after)."""
    final = result.report()["final"]
    fitted = result.fitted
    errors = result.errors[fitted]
    finite = errors[np.isfinite(errors)]
    threshold = result.options.threshold
    assert final["exact_samples"] < 0.5 * final["fitted_samples"]  # the shortcut was taken
    assert final["max_error"] == pytest.approx(finite.max(), rel=1e-12, abs=0)
    assert final["p99_error"] == pytest.approx(np.percentile(finite, 99), rel=1e-12, abs=0)
    assert final["over_threshold"] == int((errors > threshold).sum())
    assert final["not_converged"] == int((~result.converged[fitted]).sum()) == 0
    assert final["rms_bound"] >= np.sqrt(np.mean(finite**2)) * (1 - 1e-12)
    # exact where it says so (to the first-order test's KKT_COS^2 / 2), an upper bound elsewhere
    exact = result.exact[fitted]
    np.testing.assert_allclose(result.error_bounds[fitted][exact], errors[exact], rtol=1e-8, atol=0)
    assert np.all(result.error_bounds[fitted][~exact] >= errors[~exact] * (1 - 1e-12))


def test_report_figures_are_those_of_every_exact_distance_on_the_bunny(bunny_fit):
    assert bunny_fit.report()["final"]["over_threshold"] > 0  # some samples over: exact counting matters
    check_report_against_every_exact_distance(bunny_fit)


@pytest.mark.parametrize("shape", [(69, 120), pytest.param((400, 512), marks=pytest.mark.slow)])
def test_report_figures_are_those_of_every_exact_distance_on_the_vase(shape):
    check_report_against_every_exact_distance(fit(vase(rows=shape[0], cols=shape[1]), threshold=0.05))
    # a threshold most samples are over: all of those measured exactly
    result = fit(vase(rows=69, cols=120), threshold=0.05, max_depth=1)
    assert result.report()["final"]["over_threshold"] > 1000
    final = result.report()["final"]
    errors = result.errors[result.fitted]
    assert final["over_threshold"] == int((errors > 0.05).sum())
    assert final["max_error"] == pytest.approx(errors.max(), rel=1e-12, abs=0)
    assert final["p99_error"] == pytest.approx(np.percentile(errors, 99), rel=1e-12, abs=0)


def test_a_trimmed_surface_leaves_far_samples_far():
    # one patch over the left half only: a sample beyond its edge is as far as the edge; one
    # farther than the window from any patch has no distance at all
    i, j = np.meshgrid(np.arange(5.0), np.arange(9.0), indexing="ij")
    flat = np.stack([j, i, np.zeros_like(i)], axis=-1)
    whole = fit(Grid(flat), threshold=0.1, initial=(1, 2), cuts=False, stencil="paper").surface
    left = BezierSurface(whole.control_nets[:1], whole.cells[:1], whole.levels[:1], whole.grid_shape, False)
    far = surface_distance(left, np.array([[5.0, 2.0, 0.0], [8.0, 2.0, 0.0]]), np.array([2, 2]), np.array([5, 8]))
    assert far.distance[0] == pytest.approx(1.0, abs=1e-6) and far.patch[0] == 0 and far.converged[0]
    assert far.distance[1] == np.inf and far.patch[1] == -1
