"""Discontinuities of a grid: where neighbouring samples are not neighbours on the object.

The seed paper assumes the grid is one smooth rectangular sheet. Real grids are not: a range
image has depth jumps and mixed pixels (samples half on the object, half on the background) at
its silhouettes; a turntable scan of an object that is not star-shaped (ears, handles, legs, a
torus) has folds, where the next sample along a row or a column lies on another part of the
object. Fitting one smooth sheet across them stretches patches over empty space and pins the
adaptive subdivision to its minimum size there.

This module finds them and splits the grid into regions:

- an edge between two neighbouring samples is **cut** when it is much longer than the local
  spacing of the grid in its direction (``jump`` times a low quantile of the lengths of the edges
  next to it along its grid line: a depth jump, or a view so grazing that the samples are
  unreliable), or where the grid
  line turns back on itself (consecutive edges more than ``fold_deg`` apart: a fold);
- the regions are the connected components of the samples over the uncut edges;
- samples of regions with fewer than ``min_region`` samples are **rejected** (mixed pixels and
  specks isolated by the cuts), as are samples that are no corner of a covered cell of their
  region (a cell is covered by a region when at least three of its corners belong to it), which
  no patch of the region represents.

Each region is then fitted by the paper's method on its own (see :mod:`lasersurf.fitting.adaptive`).
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import label
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from lasersurf.fitting.grid import MIN_SAMPLES, Grid

#: Size of the window (edges along each axis) whose low quantile is the local spacing.
SPACING_WINDOW = 9
#: The quantile of the window's edge lengths taken as the local spacing.
SPACING_PERCENTILE = 25
#: The window's order statistic (from 0) that percentile is (as :func:`scipy.ndimage.percentile_filter` takes it).
SPACING_RANK = int(SPACING_WINDOW * SPACING_PERCENTILE / 100.0)
#: Values per block of rows of the window's order statistic (a few arrays of it stay in the cache).
RANK_BLOCK = 1 << 15


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Cut edges, regions and rejected samples of a grid.

    Attributes
    ----------
    labels : (R, C) int
        Region of each sample, ``0 .. regions - 1`` by decreasing size; -1 where there is no
        sample or it was rejected.
    cut_rows : (R - 1, C) bool
        The edge between samples ``(i, j)`` and ``(i + 1, j)`` is cut.
    cut_cols : (R, C - 1) or (R, C) bool
        The edge between ``(i, j)`` and ``(i, j + 1)`` is cut (the last column wraps to column 0
        on a periodic grid).
    rejected : (R, C) bool
        Samples left out of every region: in a region smaller than ``min_region``, or a corner
        of no covered cell of their region.
    small : (R, C) bool
        The rejected samples that were in a too-small region (mixed pixels, specks): fewer than
        ``min_region`` samples, or fewer than :data:`~lasersurf.fitting.grid.MIN_SAMPLES` rows or
        columns.
    cell_region : (R - 1, C - 1) or (R - 1, C) int
        Region covering each grid cell (see :func:`covered_cells`), -1 for none.
    cell_cut : (R - 1, C - 1) or (R - 1, C) bool
        A cut runs along an edge of the cell (between two samples): never bridged.
    trimmed : (R, C) bool
        Rejected samples whose every cell the fit trimmed away (the surface strayed from the
        data there, see :func:`lasersurf.fitting.trimming.stray_cells`); set by the fit.
    """

    labels: np.ndarray
    cut_rows: np.ndarray
    cut_cols: np.ndarray
    rejected: np.ndarray
    small: np.ndarray
    cell_region: np.ndarray
    cell_cut: np.ndarray
    trimmed: np.ndarray = None  # type: ignore[assignment]  # None: nothing trimmed (set in __post_init__)

    def __post_init__(self) -> None:
        if self.trimmed is None:
            object.__setattr__(self, "trimmed", np.zeros(self.labels.shape, dtype=bool))

    def with_trimmed(self, trimmed: np.ndarray) -> Segmentation:
        """A copy where the samples ``trimmed`` are rejected too (and counted as such)."""
        trimmed = trimmed & (self.labels >= 0)
        return replace(
            self, labels=np.where(trimmed, -1, self.labels), rejected=self.rejected | trimmed,
            trimmed=self.trimmed | trimmed,
        )

    @property
    def regions(self) -> int:
        return int(self.labels.max()) + 1 if (self.labels >= 0).any() else 0

    @property
    def cut_edges(self) -> int:
        return int(self.cut_rows.sum() + self.cut_cols.sum())

    def region_sizes(self) -> np.ndarray:
        """``(regions,) int``: samples in each region."""
        return np.bincount(self.labels[self.labels >= 0], minlength=self.regions)


def _col_shift(a: np.ndarray, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of every column-direction edge: ``a[:, j]`` and ``a[:, j + 1]`` (wrapping)."""
    if periodic:
        return a, np.roll(a, -1, axis=1)
    return a[:, :-1], a[:, 1:]


def local_spacing(lengths: np.ndarray, *, axis: int, periodic: bool = False) -> np.ndarray:
    """Low quantile of the lengths of the edges next to each edge along its own grid line.

    The spacing of a grid changes across its lines (a turntable scan's column spacing grows with
    the radius, shrinks to nothing at a pole) but slowly along them, so each edge is compared
    with its neighbours in its own direction.

    Parameters
    ----------
    lengths : (M, N) float
        Edge lengths, NaN where an end has no sample.
    axis : int
        The direction of the edges: 0 for edges between rows, 1 between columns.
    periodic : bool
        The columns wrap (for ``axis=1``).

    Returns
    -------
    (M, N) float
        The :data:`SPACING_PERCENTILE` percentile of the valid lengths among the
        :data:`SPACING_WINDOW` edges centred on each edge along ``axis``; where those hold too few
        valid edges (more than three quarters missing), the percentile of all the grid's edges
        in that direction.
    """
    valid = np.isfinite(lengths)
    overall = float(np.percentile(lengths[valid], SPACING_PERCENTILE)) if valid.any() else np.nan
    # missing edges sort last: the percentile of the window is that of its valid edges as long
    # as fewer than (100 - percentile) % are missing
    filled = np.where(valid, lengths, np.inf)
    low = _window_rank(filled, SPACING_RANK, SPACING_WINDOW, axis=axis, wrap=periodic and axis == 1)
    return np.where(np.isfinite(low), low, overall)


def _window_rank(a: np.ndarray, rank: int, size: int, *, axis: int, wrap: bool) -> np.ndarray:
    """The ``rank``-th smallest (from 0) of the ``size`` values centred on each one along ``axis``
    of a 2-D array (``size`` odd; past the ends the end value repeats, or the values wrap round):
    what :func:`scipy.ndimage.rank_filter` gives with ``mode`` ``"nearest"`` or ``"wrap"``.

    The ``rank + 1`` smallest values of each window are kept in order as the window's values come
    in (each goes in by a minimum and a maximum per place): no sort, only whole-array operations,
    on blocks of rows of about :data:`RANK_BLOCK` values that stay in the cache.
    """
    half = size // 2
    pad = [(0, 0)] * a.ndim
    pad[axis] = (half, half)
    padded = np.pad(a, pad, mode="wrap" if wrap else "edge")
    rows, cols = a.shape
    out = np.empty(a.shape)
    step = max(1, RANK_BLOCK // max(cols, 1))
    low = [np.empty((step, cols)) for _ in range(rank + 1)]
    spare = np.empty((step, cols))
    for r0 in range(0, rows, step):
        r1 = min(rows, r0 + step)
        kept = [smallest[: r1 - r0] for smallest in low]
        work = spare[: r1 - r0]
        for smallest in kept:
            smallest.fill(np.inf)
        for k in range(size):
            x = padded[r0 + k : r1 + k] if axis == 0 else padded[r0:r1, k : k + cols]
            for i in range(rank, 0, -1):
                np.maximum(kept[i - 1], x, out=work)
                np.minimum(kept[i], work, out=kept[i])
            np.minimum(kept[0], x, out=kept[0])
        out[r0:r1] = kept[rank]
    return out


def view_directions(grid: Grid, keep_rows: np.ndarray, keep_cols: np.ndarray) -> np.ndarray:
    """The direction the grid was seen along, per column: ``(C, 3)`` unit vectors (sign free).

    A range image's lattice is laid out across the view, so its edges run across it: the view is
    the direction along which the uncut edges (unit vectors, so that a few long grazing ones do
    not decide) have the least spread - the smallest eigenvector of their scatter. A turntable
    scan is seen along another direction at every step: there each column (with two on each side)
    gets its own.
    """
    pts = grid.points
    d_rows = np.where(keep_rows[..., None], pts[1:] - pts[:-1], 0.0)
    a, b = _col_shift(pts, grid.periodic)
    d_cols = np.where(keep_cols[..., None], b - a, 0.0)
    unit_r = d_rows / np.maximum(np.linalg.norm(d_rows, axis=2, keepdims=True), 1e-300)
    unit_c = d_cols / np.maximum(np.linalg.norm(d_cols, axis=2, keepdims=True), 1e-300)
    scatter_r = np.einsum("rci,rcj->cij", unit_r, unit_r)  # per column
    scatter_c = np.einsum("rci,rcj->cij", unit_c, unit_c)
    cols = grid.shape[1]
    per_col = scatter_r.copy()
    per_col[: scatter_c.shape[0]] += scatter_c
    if grid.periodic:
        window = sum(np.roll(per_col, k, axis=0) for k in range(-2, 3))
    else:
        window = np.broadcast_to(per_col.sum(axis=0), (cols, 3, 3))
    _, vecs = np.linalg.eigh(window)
    return vecs[:, :, 0]


def _normals(grid: Grid, keep_rows: np.ndarray, keep_cols: np.ndarray) -> np.ndarray:
    """``(R, C, 3)`` unit normals from differences to the uncut neighbours (NaN where undefined)."""
    pts = np.nan_to_num(grid.points)
    rows, cols = grid.shape
    up = np.zeros((rows, cols, 3))
    up[:-1] += np.where(keep_rows[..., None], pts[1:] - pts[:-1], 0.0)
    up[1:] += np.where(keep_rows[..., None], pts[1:] - pts[:-1], 0.0)
    a, b = _col_shift(pts, grid.periodic)
    dc = np.where(keep_cols[..., None], b - a, 0.0)
    side = np.zeros((rows, cols, 3))
    side[:, : dc.shape[1]] += dc
    if grid.periodic:
        side += np.roll(dc, 1, axis=1)
    else:
        side[:, 1:] += dc
    n = np.cross(up, side)
    length = np.linalg.norm(n, axis=2, keepdims=True)
    return np.where(length > 0, n / np.where(length > 0, length, 1.0), np.nan)


def segment(
    grid: Grid, *, jump: float = 4.0, fold_deg: float = 150.0, grazing_deg: float = 90.0, min_region: int = 32,
    pool: Executor | None = None,
) -> Segmentation:
    """Cut a grid at its discontinuities and split it into regions.

    Parameters
    ----------
    grid : Grid
    jump : float
        An edge longer than ``jump`` times the local spacing in its direction is cut (``inf``:
        never). 4 cuts where the view is more grazing than about 75 degrees
        (``1 / cos 75.5 = 4``) on a range image.
    fold_deg : float
        An edge is cut where it turns by more than this angle from the edge before it along the
        same grid line (the line folds back), degrees (180: never).
    grazing_deg : float
        Samples whose surface (normal from their uncut neighbours) is seen more obliquely than
        this from the view direction (:func:`view_directions`) are rejected: mixed pixels and
        grazing views along silhouettes, where the data are least reliable (90: never).
    min_region : int
        Regions with fewer samples are rejected.
    pool : concurrent.futures.Executor, optional
        Threads for the two directions' cuts (the result is the same).

    Returns
    -------
    Segmentation
    """
    pts = grid.points
    valid = grid.valid
    rows, cols = grid.shape
    periodic = grid.periodic

    def cut(axis: int) -> np.ndarray:
        """The edges along ``axis`` cut at a jump or a fold (no sample at an end: cut too)."""
        if axis == 0:
            d = pts[1:] - pts[:-1]  # (R-1, C, 3)
        else:
            a, b = _col_shift(pts, periodic)
            d = b - a  # (R, C'-1, 3)
        length = np.linalg.norm(d, axis=2)
        out = ~np.isfinite(length)
        if np.isfinite(jump):
            with np.errstate(invalid="ignore"):
                out |= length > jump * local_spacing(length, axis=axis, periodic=periodic and axis == 1)
        if fold_deg < 180.0:
            out |= _folds(d, length, np.cos(np.radians(fold_deg)), axis=axis, periodic=periodic and axis == 1)
        return out

    # the two directions are independent: one thread each when there are threads
    cut_rows, cut_cols = (map if pool is None else pool.map)(cut, (0, 1))
    grazing = np.zeros_like(valid)
    if grazing_deg < 90.0:
        keep_r = ~cut_rows & valid[1:] & valid[:-1]
        keep_c = ~cut_cols & _col_valid(valid, periodic)
        normal = _normals(grid, keep_r, keep_c)
        view = view_directions(grid, keep_r, keep_c)
        cos = np.abs(np.einsum("rck,ck->rc", normal, view))
        grazing = valid & (cos < np.cos(np.radians(grazing_deg)))  # NaN (no normal): not judged
    labels = _components(valid & ~grazing, cut_rows, cut_cols, periodic)
    sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, dtype=np.int64)
    small = (labels >= 0) & (sizes[np.maximum(labels, 0)] < min_region) if len(sizes) else np.zeros_like(valid)
    small |= grazing
    labels = np.where(small, -1, labels)
    thin = _thin_regions(labels, periodic)
    small |= thin
    labels = np.where(thin, -1, labels)
    cell_region = covered_cells(labels, cut_rows, cut_cols, periodic)
    corner = _cell_corners(cell_region, labels, periodic)
    isolated = (labels >= 0) & ~corner
    labels = np.where(isolated, -1, labels)
    labels = np.where(_thin_regions(labels, periodic), -1, labels)  # thinned by the isolated ones
    labels = _renumber(labels)
    cell_region = covered_cells(labels, cut_rows, cut_cols, periodic)
    cut_rows = cut_rows & valid[1:] & valid[:-1]
    cut_cols = cut_cols & _col_valid(valid, periodic)
    left, right = _col_shift(cut_rows, periodic)
    return Segmentation(
        labels=labels,
        cut_rows=cut_rows,
        cut_cols=cut_cols,
        rejected=valid & (labels < 0),
        small=small,
        cell_region=cell_region,
        cell_cut=cut_cols[:-1] | cut_cols[1:] | left | right,
    )


def circular_span(occupied: np.ndarray) -> tuple[int, int]:
    """Shortest run of columns, going round, that holds every occupied column.

    Parameters
    ----------
    occupied : (C,) bool
        At least one True.

    Returns
    -------
    start, width : int
        The run is columns ``start, start + 1, ... start + width - 1`` (mod C).
    """
    cols = len(occupied)
    at = np.flatnonzero(occupied)
    gaps = np.diff(np.append(at, at[0] + cols))  # from each occupied column to the next
    k = int(np.argmax(gaps))
    return int(at[(k + 1) % len(at)]), cols - int(gaps[k]) + 1


def _thin_regions(labels: np.ndarray, periodic: bool) -> np.ndarray:
    """``(R, C) bool``: samples of regions spanning fewer than MIN_SAMPLES rows or columns."""
    inside = labels >= 0
    if not inside.any():
        return np.zeros(labels.shape, dtype=bool)
    count = int(labels.max()) + 1
    rr, cc = np.nonzero(inside)
    lab = labels[inside]
    nr, nc = labels.shape
    rows = np.bincount(lab * nr + rr, minlength=count * nr).reshape(count, nr) > 0  # region has a sample on row
    cols = np.bincount(lab * nc + cc, minlength=count * nc).reshape(count, nc) > 0
    present = rows.any(axis=1)
    r_span = np.where(present, labels.shape[0] - np.argmax(rows[:, ::-1], axis=1) - np.argmax(rows, axis=1), 0)
    if periodic:
        c_span = np.array([circular_span(c)[1] if c.any() else 0 for c in cols])  # one per region
    else:
        c_span = np.where(present, labels.shape[1] - np.argmax(cols[:, ::-1], axis=1) - np.argmax(cols, axis=1), 0)
    thin = present & ((r_span < MIN_SAMPLES) | (c_span < MIN_SAMPLES))
    return inside & thin[np.maximum(labels, 0)]


def _col_valid(valid: np.ndarray, periodic: bool) -> np.ndarray:
    a, b = _col_shift(valid, periodic)
    return a & b


def _folds(d: np.ndarray, length: np.ndarray, cos_fold: float, *, axis: int, periodic: bool) -> np.ndarray:
    """Edges that turn by more than the fold angle from the edge before them along their line."""
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = d / length[..., None]
    prev = np.roll(unit, 1, axis=axis)
    cos = np.einsum("...k,...k->...", unit, prev)
    fold = cos < cos_fold
    if not periodic:
        first: list[slice | int] = [slice(None)] * fold.ndim
        first[axis] = 0
        fold[tuple(first)] = False
    return fold


def _components(valid: np.ndarray, cut_rows: np.ndarray, cut_cols: np.ndarray, periodic: bool) -> np.ndarray:
    """Connected components of the valid samples over the uncut edges, largest first.

    The samples and their uncut edges are the pixels of an image at twice the resolution
    (samples at even rows and columns, an edge between its two samples) labelled with
    4-connectivity; on a periodic grid the labels joined across the seam are merged after.
    """
    rows, cols = valid.shape
    keep_r = ~cut_rows & valid[1:] & valid[:-1]
    keep_c = ~cut_cols & _col_valid(valid, periodic)
    image = np.zeros((2 * rows - 1, 2 * cols - 1), dtype=bool)
    image[::2, ::2] = valid
    image[1::2, ::2] = keep_r
    image[::2, 1::2] = keep_c[:, : cols - 1]
    pixels, count = label(image)
    comp = pixels[::2, ::2]
    if periodic and keep_c[:, cols - 1].any():
        seam = keep_c[:, cols - 1]
        a, b = comp[seam, cols - 1], comp[seam, 0]
        graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(count + 1, count + 1))
        _, merged = connected_components(graph, directed=False)
        comp = merged[comp]
    return _renumber(np.where(valid, comp, -1))


def _renumber(labels: np.ndarray) -> np.ndarray:
    """Labels ``0 ..`` by decreasing size (ties by first sample), -1 kept."""
    inside = labels >= 0
    if not inside.any():
        return labels
    uniq, first, counts = np.unique(labels[inside], return_index=True, return_counts=True)
    order = np.lexsort((first, -counts))
    new = np.empty(len(uniq), dtype=np.int64)
    new[order] = np.arange(len(uniq))
    out = np.full(labels.shape, -1, dtype=np.int64)
    out[inside] = new[np.searchsorted(uniq, labels[inside])]
    return out


def covered_cells(labels: np.ndarray, cut_rows: np.ndarray, cut_cols: np.ndarray, periodic: bool) -> np.ndarray:
    """Region covering each grid cell, or -1.

    The corners of a cell are joined along the cell's uncut edges between samples of one
    region. A cell is covered when exactly one such group has two corners or more: the cell
    lies along that region's data. A cell with none, or with two (two regions meeting across
    the cell, or both sides of a crack - a cut that ends inside a region), is covered by nobody.
    So the surface reaches at most one cell beyond the last samples and never across a cut.

    Parameters
    ----------
    labels : (R, C) int
        Region per sample, -1 for none.
    cut_rows, cut_cols : bool arrays
        As in :class:`Segmentation`.
    periodic : bool

    Returns
    -------
    (R - 1, C - 1) or (R - 1, C) int
    """
    a, b = _col_shift(labels, periodic)  # left / right corners
    corner_a, corner_b, corner_c, corner_d = a[:-1], b[:-1], a[1:], b[1:]
    cut_l, cut_r = _col_shift(cut_rows, periodic)
    cut_ab, cut_cd = cut_cols[:-1], cut_cols[1:]
    # most cells: four corners of one region, no edge cut
    out = np.where(
        (corner_a >= 0) & (corner_a == corner_b) & (corner_a == corner_c) & (corner_a == corner_d)
        & ~(cut_ab | cut_cd | cut_l | cut_r), corner_a, -1,
    )  # fmt: skip
    rest = np.nonzero(out < 0)
    corners = np.stack([corner_a[rest], corner_b[rest], corner_c[rest], corner_d[rest]])  # A B C D: (4, M)
    # the cell's edges A-B, C-D, A-C, B-D
    edges = ((0, 1, cut_ab[rest]), (2, 3, cut_cd[rest]), (0, 2, cut_l[rest]), (1, 3, cut_r[rest]))
    group = np.broadcast_to(np.arange(4)[:, None], corners.shape).copy()
    for _ in range(3):  # a path through the cell has at most three edges
        for i, j, cut in edges:
            joined = (corners[i] >= 0) & (corners[i] == corners[j]) & ~cut
            low = np.minimum(group[i], group[j])
            group[i] = np.where(joined, low, group[i])
            group[j] = np.where(joined, low, group[j])
    found = np.zeros(corners.shape[1:], dtype=np.int64)
    region = np.full(corners.shape[1:], -1, dtype=np.int64)
    for g in range(4):
        members = (group == g) & (corners >= 0)
        big = members.sum(axis=0) >= 2
        found += big
        region = np.where(big, corners[g], region)  # a group is named after its lowest corner
    out[rest] = np.where(found == 1, region, -1)
    return out


def _cell_corners(cell_region: np.ndarray, labels: np.ndarray, periodic: bool) -> np.ndarray:
    """``(R, C) bool``: samples that are a corner of a cell covered by their own region."""
    rows, cols = labels.shape
    hit = np.zeros((rows, cols), dtype=bool)
    ncell = cell_region.shape[1]
    covered = cell_region >= 0
    for di in (0, 1):
        for dj in (0, 1):
            corner = labels[di : di + rows - 1]
            if periodic:  # column (j + dj) mod C
                same = covered & (np.roll(corner, -dj, axis=1) == cell_region)
                hit[di : di + rows - 1] |= np.roll(same, dj, axis=1)
            else:
                same = covered & (corner[:, dj : dj + ncell] == cell_region)
                hit[di : di + rows - 1, dj : dj + ncell] |= same
    return hit
