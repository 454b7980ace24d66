"""Cuts at depth jumps, folds and mixed pixels; regions fitted on their own."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.fitting import Grid, GridError, fit, segment
from lasersurf.fitting.discontinuities import circular_span, covered_cells


def step_grid(*, rows: int = 30, cols: int = 40, jump: float = 20.0, mixed: bool = False) -> Grid:
    """Two tilted planes side by side, ``jump`` apart in depth (a range image's silhouette)."""
    i, j = np.meshgrid(np.arange(rows, dtype=float), np.arange(cols, dtype=float), indexing="ij")
    z = 0.05 * i + 0.02 * j + np.where(j >= cols // 2, jump, 0.0)
    if mixed:  # the column at the jump is half foreground, half background
        z[:, cols // 2] = 0.05 * i[:, 0] + 0.02 * (cols // 2) + jump / 2
    return Grid(np.stack([j, i, z], axis=-1))


def test_a_depth_jump_is_cut_into_two_regions():
    seg = segment(step_grid())
    assert seg.regions == 2
    assert seg.cut_cols[:, 19].all() and seg.cut_cols.sum() == 30  # exactly the edges across the jump
    assert not seg.cut_rows.any()
    assert (seg.labels[:, :20] == seg.labels[0, 0]).all() and (seg.labels[:, 20:] == seg.labels[0, 39]).all()
    assert (seg.cell_region[:, 19] == -1).all(), "no cell across the cut is covered"


def test_mixed_pixels_between_the_sides_are_rejected():
    seg = segment(step_grid(mixed=True))
    assert seg.regions == 2
    assert seg.rejected[:, 20].all() and seg.small[:, 20].all()
    assert seg.rejected.sum() == 30


def test_regions_are_fitted_on_their_own():
    grid = step_grid(mixed=True)
    cut = fit(grid, threshold=0.01)
    sheet = fit(grid, threshold=0.01, cuts=False)
    assert cut.report()["cuts"]["regions"] == 2 and cut.report()["final"]["over_threshold"] == 0
    # one tilted plane each: a square per region (the initial 3 x 6 at most) and no refinement
    assert len(cut.leaf_cells) <= 2 * 18 and cut.surface.levels.max() == 0
    # the paper's one sheet splits down to the minimum size along the jump and stretches across it
    assert sheet.surface.patch_count > 3 * cut.surface.patch_count

    def longest_edge(result) -> float:
        v, t = result.tessellate()
        return float(np.linalg.norm(v[t] - v[np.roll(t, 1, axis=1)], axis=2).max())

    assert longest_edge(sheet) > 5.0 and longest_edge(cut) < 2.0
    assert set(np.unique(cut.surface.regions)) == {0, 1}
    assert cut.continuity.max_angle_deg < 1e-6  # within each region; the cut is not a G1 edge


def test_a_fold_is_cut():
    # a grid line that runs out along x and comes back (a rim seen from above): one sheet folded
    rows, cols = 12, 40
    i, j = np.meshgrid(np.arange(rows, dtype=float), np.arange(cols, dtype=float), indexing="ij")
    x = np.where(j < 20, j, 38.5 - j)
    z = np.where(j < 20, 0.0, 0.2)  # the returning half lies 0.2 above: edges short, the line turns 158 deg
    seg = segment(Grid(np.stack([x, i, z], axis=-1)))
    assert seg.regions == 2 and seg.cut_cols[:, 19].all()


def test_a_crack_leaves_its_cells_uncovered():
    grid = step_grid(rows=40, jump=0.0)
    points = grid.points.copy()
    # a jump of 20 at row 0 dying out by row 20: a cut that ends inside the region
    points[:, 20:, 2] += 20.0 * np.clip(1 - np.arange(40) / 20, 0, 1)[:, None]
    seg = segment(Grid(points))
    assert seg.regions == 1
    assert seg.cut_cols[:12, 19].all() and not seg.cut_cols[18:, 19].any()
    assert (seg.cell_region[:12, 19] == -1).all() and (seg.cell_region[18:, 19] == 0).all()


def test_thin_strips_are_rejected():
    points = np.full((20, 20, 3), np.nan)
    i, j = np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij")
    flat = np.stack([j, i, np.zeros_like(i)], axis=-1)
    points[:, :3] = flat[:, :3]  # three columns wide: no 4 x 4 patch fits
    points[:, 8:] = flat[:, 8:]
    seg = segment(Grid(points))
    assert seg.regions == 1 and seg.rejected[:, :3].all() and not seg.rejected[:, 8:].any()


def test_periodic_regions_and_circular_spans():
    assert circular_span(np.array([1, 1, 0, 0, 0, 1], dtype=bool)) == (5, 3)
    assert circular_span(np.array([0, 1, 1, 0], dtype=bool)) == (1, 2)
    assert circular_span(np.ones(5, dtype=bool))[1] == 5
    labels = np.array([[0, 0, -1, 0], [0, 0, -1, 0]])
    no_cut_r = np.zeros((1, 4), dtype=bool)
    no_cut_c = np.zeros((2, 4), dtype=bool)
    # the wrapped cell (columns 3 and 0) is covered; cells touching column 2 only by one side
    assert covered_cells(labels, no_cut_r, no_cut_c, True).tolist() == [[0, 0, 0, 0]]
    two = np.array([[0, 0, 1, 1], [0, 0, 1, 1]])
    assert covered_cells(two, no_cut_r, no_cut_c[:, :3], False).tolist() == [[0, -1, 1]]


@pytest.mark.parametrize(
    "points, message",
    [
        # alternate depths in a checkerboard: every edge is a jump, nothing is left to fit
        (np.stack([*np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij"),
                   50.0 * (np.add.outer(np.arange(20), np.arange(20)) % 2)], axis=-1), "no region"),
    ],
)
def test_a_grid_that_is_all_cuts_gives_one_clear_error(points, message):
    with pytest.raises(GridError, match=message):
        fit(Grid(points), threshold=0.1)


@pytest.mark.parametrize("block", [1 << 15, 50])  # one block of rows, or blocks of two rows
@pytest.mark.parametrize("axis, periodic", [(0, False), (1, False), (1, True)])
def test_local_spacing_is_scipys_percentile_filter(axis, periodic, block, monkeypatch):
    from scipy.ndimage import percentile_filter

    from lasersurf.fitting import discontinuities
    from lasersurf.fitting.discontinuities import SPACING_PERCENTILE, SPACING_WINDOW, local_spacing

    monkeypatch.setattr(discontinuities, "RANK_BLOCK", block)

    rng = np.random.default_rng(3)
    lengths = rng.random((37, 23)) * rng.choice([1.0, 10.0], size=(37, 23))
    lengths[rng.random(lengths.shape) < 0.2] = np.nan  # missing edges, some windows mostly missing
    lengths[:9, :9] = np.nan
    lengths[20:24] = np.round(lengths[20:24], 1)  # ties
    filled = np.where(np.isfinite(lengths), lengths, np.inf)
    size = (SPACING_WINDOW, 1) if axis == 0 else (1, SPACING_WINDOW)
    low = percentile_filter(filled, SPACING_PERCENTILE, size=size, mode="wrap" if periodic else "nearest")
    expected = np.where(np.isfinite(low), low, np.percentile(lengths[np.isfinite(lengths)], SPACING_PERCENTILE))
    assert np.array_equal(local_spacing(lengths, axis=axis, periodic=periodic), expected)
