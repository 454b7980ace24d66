"""Trimming: the surface only where there is data.

A region's quadtree of patches tiles the region's bounding box, holes and all (the vertex data
inside holes come from the pull-push fill). What is emitted is only the part over the region's
**coverage**: the grid cells it covers (:func:`lasersurf.fitting.discontinuities.covered_cells`)
plus its small interior holes (at most ``bridge`` cells across, enclosed by the region, holding no
other region, crossed by no cut), less the cells where the surface strays from the data
(:func:`stray_cells`: farther than a tolerance from the data's own triangles, as where a patch
bends across a crack or away beyond a steep border). A patch wholly inside the coverage is
emitted as it is; one on its border is split
at whole grid indices, as a quadtree, into sub-patches that are wholly inside or wholly outside,
and the inside ones are emitted: each is the exact restriction of the patch (de Casteljau at the
split parameters, :func:`lasersurf.fitting.surface.restrict_nets`), so the emitted surface is the
fitted one, G1 where it was, with plain untrimmed Bezier faces for every consumer (JSON, OBJ,
meshes, STEP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from lasersurf.fitting.surface import restrict_nets

#: Cells around a cut or a gap in the coverage where the surface is checked for straying.
STRAY_REACH = 3


@dataclass(frozen=True, eq=False)
class Trimmed:
    """Emitted patches of one region.

    Attributes
    ----------
    nets : (P, 4, 4, 3) float
    cells : (P, 4) int
        Global grid cells (columns may run past ``C`` on a periodic grid: the patch wraps).
    leaf : (P,) int
        The fitted leaf each emitted patch comes from.
    """

    nets: np.ndarray
    cells: np.ndarray
    leaf: np.ndarray


def bridged_coverage(
    cell_region: np.ndarray, cell_cut: np.ndarray, region: int, bridge: int, *, periodic: bool
) -> np.ndarray:
    """Cells a region's surface covers: its own cells and its small enclosed holes.

    A hole is a group of cells covered by no region and crossed by no cut (missing or rejected
    samples): a cell beside a cut is a discontinuity, never bridged.

    Parameters
    ----------
    cell_region : (R - 1, K) int
        Region covering each cell, -1 for none (:class:`~lasersurf.fitting.discontinuities.Segmentation`).
    cell_cut : (R - 1, K) bool
        Cells with a cut edge.
    region : int
    bridge : int
        Largest hole bridged, in cells along rows and along columns.
    periodic : bool
        Cell columns wrap.

    Returns
    -------
    (R - 1, K) bool
    """
    own = cell_region == region
    if bridge <= 0:
        return own
    free = (cell_region < 0) & ~cell_cut
    rows, cols = free.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst = [index[:-1][free[:-1] & free[1:]]], [index[1:][free[:-1] & free[1:]]]
    right = np.roll(index, -1, axis=1)
    pair = free & np.roll(free, -1, axis=1)
    if not periodic:
        pair[:, -1] = False
    src.append(index[pair])
    dst.append(right[pair])
    s, d = np.concatenate(src), np.concatenate(dst)
    graph = coo_matrix((np.ones(len(s), dtype=np.int8), (s, d)), shape=(rows * cols, rows * cols))
    _, comp = connected_components(graph, directed=False)
    comp = comp.reshape(rows, cols)
    label = np.where(free, comp, -1)
    # a hole is enclosed when every cell next to it belongs to this region and it meets no border
    bad = np.zeros(rows * cols, dtype=bool)
    for shift, axis in ((1, 0), (-1, 0), (1, 1), (-1, 1)):
        # a free cell next to a cell that is neither free nor this region's (another region's, or
        # one beside a cut): not enclosed
        touch = free & ~np.roll(free, shift, axis=axis) & ~np.roll(own, shift, axis=axis)
        edge = np.zeros_like(free)
        if axis == 0:
            edge[0 if shift == 1 else -1, :] = True
        elif not periodic:
            edge[:, 0 if shift == 1 else -1] = True
        bad[label[free & (touch | edge)]] = True
    keep = free & ~bad[np.maximum(label, 0)]
    if not keep.any():
        return own
    lab = label[keep]
    rr, cc = np.nonzero(keep)
    uniq, inv = np.unique(lab, return_inverse=True)
    r_lo = np.full(len(uniq), rows)
    r_hi = np.full(len(uniq), -1)
    np.minimum.at(r_lo, inv, rr)
    np.maximum.at(r_hi, inv, rr)
    col_span = _column_span(cc, inv, len(uniq), cols, periodic)
    small = (r_hi - r_lo + 1 <= bridge) & (col_span <= bridge)
    bridged = np.zeros_like(own)
    sel = small[inv]
    bridged[rr[sel], cc[sel]] = True
    return own | bridged


def data_triangles(grid, seg) -> tuple[np.ndarray, np.ndarray]:
    """The data's own triangles: each grid cell's two halves whose corners are samples of one
    region joined by uncut edges (the samples as the scanner's mesh). ``(V, 3)``, ``(T, 3)``."""
    rows, cols = grid.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    lab = seg.labels
    right = np.roll(index, -1, axis=1) if grid.periodic else index[:, 1:]
    left = index if grid.periodic else index[:, :-1]
    lab_r = np.roll(lab, -1, axis=1) if grid.periodic else lab[:, 1:]
    lab_l = lab if grid.periodic else lab[:, :-1]
    a, b, c, d = left[:-1], right[:-1], left[1:], right[1:]
    la, lb, lc, ld = lab_l[:-1], lab_r[:-1], lab_l[1:], lab_r[1:]
    cut_c = seg.cut_cols
    cut_l = seg.cut_rows if grid.periodic else seg.cut_rows[:, :-1]
    cut_r = np.roll(seg.cut_rows, -1, axis=1) if grid.periodic else seg.cut_rows[:, 1:]
    ab, cd, ac, bd = ~cut_c[:-1], ~cut_c[1:], ~cut_l, ~cut_r
    one = (la >= 0) & (la == lb) & (la == lc) & ab & ac
    two = (ld >= 0) & (ld == lb) & (ld == lc) & cd & bd
    triangles = np.concatenate([np.stack([a[one], b[one], c[one]], axis=1), np.stack([b[two], d[two], c[two]], axis=1)])
    return np.nan_to_num(grid.points.reshape(-1, 3)), triangles


def suspect_cells(seg, region: int, *, reach: int = STRAY_REACH) -> np.ndarray:
    """``(R - 1, K) bool``: cells within ``reach`` cells of where a region's surface may stray:
    a cell with a cut edge, or not covered by the region (a hole, the data's border, another
    region). Elsewhere the cell and its neighbours hold the region's samples all round, which
    the fit follows."""
    from scipy.ndimage import maximum_filter

    weak = seg.cell_cut | (seg.cell_region != region)
    mode = ("nearest", "wrap") if weak.shape[1] == seg.labels.shape[1] else "nearest"
    return maximum_filter(weak, size=2 * reach + 1, mode=mode)


def stray_cells(
    surface, coverage: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, tolerance: float,
    suspect: np.ndarray | None = None,
) -> np.ndarray:
    """Covered cells where the surface strays farther than ``tolerance`` from the data's triangles.

    Each covered (and ``suspect``) cell's surface is sampled at 3 x 3 points over it, borders
    included, and measured against the triangles with open3d's ray-casting scene (exact
    point-to-triangle distances, in float32: ample for a tolerance of a few thresholds).

    Parameters
    ----------
    surface : BezierSurface
        The region's untrimmed patches.
    coverage : (R - 1, K) bool
    vertices, triangles : arrays
        :func:`data_triangles`.
    tolerance : float
    suspect : (R - 1, K) bool, optional
        The cells to look at (:func:`suspect_cells`); default every covered cell.

    Returns
    -------
    (R - 1, K) bool
    """
    look = coverage if suspect is None else coverage & suspect
    rr, cc = np.nonzero(look)
    if len(rr) == 0 or len(triangles) == 0:
        return np.zeros_like(coverage)
    import open3d as o3d  # the ray-casting scene; loaded only when there are cells to look at (~1 s)

    t = np.clip(np.linspace(0.0, 1.0, 5), 1e-9, 1 - 1e-9)  # just inside the cell: its own patch is evaluated
    du, dv = (x.ravel() for x in np.meshgrid(t, t, indexing="ij"))
    n = len(du)
    points = surface(np.repeat(rr, n) + np.tile(du, len(rr)), np.repeat(cc, n) + np.tile(dv, len(rr)))
    centre = vertices[np.unique(triangles)].mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((vertices - centre).astype(np.float32)),  # type: ignore[call-overload]  # stubs miss numpy
        o3d.core.Tensor(triangles.astype(np.uint32)),  # type: ignore[call-overload]
    )
    finite = np.isfinite(points).all(axis=1)
    distance = np.full(len(points), np.inf)
    query = o3d.core.Tensor((points[finite] - centre).astype(np.float32))  # type: ignore[call-overload]
    distance[finite] = scene.compute_distance(query).numpy()
    far = (distance > tolerance).reshape(-1, n).any(axis=1)
    out = np.zeros_like(coverage)
    out[rr[far], cc[far]] = True
    return out


def _column_span(cc: np.ndarray, inv: np.ndarray, count: int, cols: int, periodic: bool) -> np.ndarray:
    """Columns spanned by each component (the shortest way round on a periodic grid)."""
    lo = np.full(count, cols)
    hi = np.full(count, -1)
    np.minimum.at(lo, inv, cc)
    np.maximum.at(hi, inv, cc)
    span = hi - lo + 1
    if periodic:
        # the other way round the seam: columns shifted by half a turn
        shifted = np.mod(cc + cols // 2, cols)
        lo2 = np.full(count, cols)
        hi2 = np.full(count, -1)
        np.minimum.at(lo2, inv, shifted)
        np.maximum.at(hi2, inv, shifted)
        span = np.minimum(span, hi2 - lo2 + 1)
    return span


def trim(
    nets: np.ndarray, cells: np.ndarray, coverage: np.ndarray, *, periodic: bool
) -> Trimmed:
    """The parts of a region's patches over its coverage, as whole Bezier patches.

    Parameters
    ----------
    nets : (L, 4, 4, 3) float
        The region's fitted leaves.
    cells : (L, 4) int
        Their global cells; on a periodic grid the first column in ``0 .. K - 1``.
    coverage : (R - 1, K) bool
        :func:`bridged_coverage`.
    periodic : bool

    Returns
    -------
    Trimmed
    """
    rows = coverage.shape[0]
    # summed-area table over the coverage, columns repeated once so that wrapping cells (their
    # first column in 0..K-1, their last up to 2K) need no split
    wide = np.concatenate([coverage, coverage], axis=1) if periodic else coverage
    sat = np.zeros((rows + 1, wide.shape[1] + 1), dtype=np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(wide, axis=0), axis=1)
    boxes = cells.copy()
    leaf = np.arange(len(cells))
    out_box, out_leaf = [], []
    while len(leaf):
        r0, r1, c0, c1 = boxes.T
        inside = sat[r1, c1] - sat[r0, c1] - sat[r1, c0] + sat[r0, c0]
        area = (r1 - r0) * (c1 - c0)
        full = inside == area
        out_box.append(boxes[full])
        out_leaf.append(leaf[full])
        mixed = (inside > 0) & ~full
        b, lf = boxes[mixed], leaf[mixed]
        r0, r1, c0, c1 = b.T
        rm = np.where(r1 - r0 > 1, (r0 + r1) // 2, r1)
        cm = np.where(c1 - c0 > 1, (c0 + c1) // 2, c1)
        kids = np.concatenate([
            np.stack([r0, rm, c0, cm], axis=1), np.stack([r0, rm, cm, c1], axis=1),
            np.stack([rm, r1, c0, cm], axis=1), np.stack([rm, r1, cm, c1], axis=1),
        ])  # fmt: skip
        kid_leaf = np.tile(lf, 4)
        nonempty = (kids[:, 1] > kids[:, 0]) & (kids[:, 3] > kids[:, 2])
        boxes, leaf = kids[nonempty], kid_leaf[nonempty]
    box = np.concatenate(out_box) if out_box else np.empty((0, 4), dtype=np.int64)
    src = np.concatenate(out_leaf) if out_leaf else np.empty(0, dtype=np.int64)
    if periodic:  # a piece of a wrapping patch past the seam starts in 0 .. K - 1 again
        ncells = coverage.shape[1]
        box = box.copy()
        box[box[:, 2] >= ncells, 2:] -= ncells
    lr0, lr1, lc0, lc1 = cells[src].T
    hu = (lr1 - lr0).astype(np.float64)
    hv = (lc1 - lc0).astype(np.float64)
    whole = ((box[:, 1] - box[:, 0]) == (lr1 - lr0)) & ((box[:, 3] - box[:, 2]) == (lc1 - lc0))
    out = nets[src].copy()
    part = np.flatnonzero(~whole)
    if len(part):
        b = box[part]
        s = src[part]
        bc0 = b[:, 2] + np.where(b[:, 2] < lc0[part], coverage.shape[1], 0)  # past the seam
        out[part] = restrict_nets(
            nets[s],
            ((b[:, 0] - lr0[part]) / hu[part], (b[:, 1] - lr0[part]) / hu[part]),
            ((bc0 - lc0[part]) / hv[part], (bc0 + b[:, 3] - b[:, 2] - lc0[part]) / hv[part]),
        )
    return Trimmed(nets=out, cells=box, leaf=src)
