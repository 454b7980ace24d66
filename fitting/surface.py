"""Piecewise bicubic Bernstein-Bezier surfaces over a quadtree of grid cells.

Each patch covers a cell ``[r0, r1] x [c0, c1]`` of grid indices (rows = the seed paper's ``u``,
columns = ``v``); its local parameters are ``u = (row - r0) / (r1 - r0)`` and
``v = (col - c0) / (c1 - c0)``. Patches are evaluated with eq 1 of the seed paper,
``Q(u, v) = [u^3 u^2 u 1][Bez][P][Bez]^T[v^3 v^2 v 1]^T``, written in the Bernstein basis.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from lasersurf.fitting.errors import FitParameterError

#: ``[Bez]`` of eq 1 in the seed paper: power basis ``[t^3 t^2 t 1]`` times it gives Bernstein.
BEZ = np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 3.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])

CHUNK = 1 << 16


def bernstein(t: np.ndarray, order: int = 0) -> list[np.ndarray]:
    """Cubic Bernstein basis and its derivatives.

    Parameters
    ----------
    t : (N,) float
        Parameters in [0, 1].
    order : int
        Highest derivative wanted (0, 1 or 2).

    Returns
    -------
    list of (N, 4) float
        ``[B, B', B'']`` up to ``order``; ``B[:, i]`` weighs control point ``i``.
    """
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    ts, tt, ss = t * s, t * t, s * s
    out = np.empty((order + 1, len(t), 4))
    out[0, :, 0] = ss * s
    out[0, :, 1] = 3.0 * ts * s
    out[0, :, 2] = 3.0 * ts * t
    out[0, :, 3] = tt * t
    if order >= 1:
        out[1, :, 0] = -3.0 * ss
        out[1, :, 1] = 3.0 * ss - 6.0 * ts
        out[1, :, 2] = 6.0 * ts - 3.0 * tt
        out[1, :, 3] = 3.0 * tt
    if order >= 2:
        out[2, :, 0] = 6.0 * s
        out[2, :, 1] = 6.0 * t - 12.0 * s
        out[2, :, 2] = 6.0 * s - 12.0 * t
        out[2, :, 3] = 6.0 * t
    return list(out)


def evaluate_nets(nets: np.ndarray, u: np.ndarray, v: np.ndarray, *, order: int = 0) -> list[np.ndarray]:
    """Evaluate one control net per point (no gather, no chunking).

    Parameters
    ----------
    nets : (N, 4, 4, 3) float
        Control net of the patch of each point.
    u, v : (N,) float
        Local parameters.
    order : int
        0: position only; 1: also ``Q_u, Q_v``; 2: also ``Q_uu, Q_uv, Q_vv``.

    Returns
    -------
    list of (N, 3) float
        ``[Q]``, ``[Q, Qu, Qv]`` or ``[Q, Qu, Qv, Quu, Quv, Qvv]``.
    """
    n = len(u)
    bu = np.stack(bernstein(u, order), axis=1)  # (N, order + 1, 4)
    bv = bernstein(v, order)
    # contract u first, every wanted u-derivative in one batched product: (N, order + 1, 4, 3)
    rows = np.matmul(bu, np.ascontiguousarray(nets).reshape(n, 4, 12)).reshape(n, order + 1, 4, 3)
    out = [np.einsum("nb,nbk->nk", bv[0], rows[:, 0])]
    if order >= 1:
        out += [np.einsum("nb,nbk->nk", bv[0], rows[:, 1]), np.einsum("nb,nbk->nk", bv[1], rows[:, 0])]
    if order >= 2:
        out += [
            np.einsum("nb,nbk->nk", bv[0], rows[:, 2]),
            np.einsum("nb,nbk->nk", bv[1], rows[:, 1]),
            np.einsum("nb,nbk->nk", bv[2], rows[:, 0]),
        ]
    return out


def owner_map(cells: np.ndarray, grid_shape: tuple[int, int], periodic: bool) -> np.ndarray:
    """The patch owning each grid cell, -1 for none.

    Each patch's index + 1 is written into a 2-D difference array at its rectangle's four
    corners (a wrapping patch as its two parts either side of the seam); running sums along the
    columns and the rows give every cell its owner. Where patches overlap, a cell gets the sum
    of their indices + 1, so no patch can own all its cells without the sum of their areas
    exceeding the cells covered: each owning all its cells means no overlap.

    Parameters
    ----------
    cells : (P, 4) int
        ``r0, r1, c0, c1`` of each patch (see :class:`BezierSurface`).
    grid_shape : (int, int)
        ``(R, C)``.
    periodic : bool

    Returns
    -------
    (R - 1, K) int64
        ``K = C`` (periodic) or ``C - 1``.

    Raises
    ------
    FitParameterError
        A patch spans no cell, reaches outside the grid, or two patches share a cell.
    """
    rows, cols = grid_shape
    ncells = cols if periodic else cols - 1
    cells = np.asarray(cells, dtype=np.int64)
    r0, r1, c0, c1 = cells.T
    hr, hc = r1 - r0, c1 - c0
    if (hr <= 0).any() or (hc <= 0).any() or (r0 < 0).any() or (r1 > rows - 1).any():
        raise FitParameterError("every patch cell must span at least one grid cell inside the grid")
    if not periodic and ((c0 < 0).any() or (c1 > ncells).any()):
        raise FitParameterError("a patch cell reaches outside the grid's columns")
    if (hc > ncells).any():
        raise FitParameterError("the patches overlap (a grid cell has two patches)")
    count = len(cells)
    pid = np.arange(count, dtype=np.int64)
    if periodic:
        c0 = np.mod(c0, ncells)
        c1 = c0 + hc
        wrap = np.flatnonzero(c1 > ncells)  # the part past the seam starts at column 0 again
        pid = np.concatenate([pid, pid[wrap]])
        r0, r1 = np.concatenate([r0, r0[wrap]]), np.concatenate([r1, r1[wrap]])
        c1 = np.concatenate([np.minimum(c1, ncells), c1[wrap] - ncells])
        c0 = np.concatenate([c0, np.zeros(len(wrap), dtype=np.int64)])
    # transposed (columns, rows), so that both running sums go along the last axis
    diff = np.zeros((ncells + 1, rows), dtype=np.int64)
    for r, c, sign in ((r0, c0, 1), (r0, c1, -1), (r1, c0, -1), (r1, c1, 1)):
        np.add.at(diff, (c, r), sign * (pid + 1))
    along_rows = np.cumsum(diff[:ncells, : rows - 1], axis=1)
    owner = np.cumsum(np.ascontiguousarray(along_rows.T), axis=1)
    owner -= 1
    if count and (np.bincount(owner.ravel() + 1, minlength=count + 1)[1 : count + 1] != hr * hc).any():
        raise FitParameterError("the patches overlap (a grid cell has two patches)")
    return owner


def with_owner(surface: BezierSurface, owner: np.ndarray) -> BezierSurface:
    """``surface`` with :attr:`BezierSurface.owner` set to ``owner``, the map :func:`owner_map`
    has already built from the same cells (so it is not built again); returns ``surface``."""
    owner.setflags(write=False)
    surface.__dict__["owner"] = owner  # where the cached property keeps what it computes
    return surface


def restriction_matrices(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)``: the control points of a cubic Bezier curve restricted to ``[a, b]``.

    Row ``i`` holds the weights of the original control points in the blossom
    ``P(a, ..., a, b, ..., b)`` (``3 - i`` times ``a``, ``i`` times ``b``): the curve on ``[a, b]``
    reparametrised to ``[0, 1]`` is exactly the Bezier curve of those points (subdivision by de
    Casteljau at arbitrary parameters).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    out = np.empty((len(a), 4, 4))
    for i in range(4):
        args = [a] * (3 - i) + [b] * i
        w = np.broadcast_to(np.eye(4), (len(a), 4, 4)).copy()  # w[:, j] = weights of point j
        for t in args:
            t = t[:, None, None]
            w = (1.0 - t) * w[:, :-1] + t * w[:, 1:]
        out[:, i] = w[:, 0]
    return out


def restrict_nets(nets: np.ndarray, u: tuple[np.ndarray, np.ndarray], v: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Control nets of patches restricted to ``[u0, u1] x [v0, v1]`` of their local parameters.

    Parameters
    ----------
    nets : (N, 4, 4, 3) float
    u, v : pairs of (N,) float
        Local parameter intervals.

    Returns
    -------
    (N, 4, 4, 3) float
        The same surface pieces, each as its own bicubic patch over ``[0, 1]^2``.
    """
    mu = restriction_matrices(*u)
    mv = restriction_matrices(*v)
    return np.einsum("nia,nabk,njb->nijk", mu, nets, mv, optimize=True)


def _unit(x: np.ndarray, *, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(n > 0, x / np.where(n > 0, n, 1.0), fallback)


def _any_normal(e: np.ndarray) -> np.ndarray:
    """A unit vector normal to each unit vector ``e``."""
    trial = np.where(np.abs(e[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    n = np.cross(e, trial)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class BezierSurface:
    """A set of bicubic Bezier patches over cells of a grid's index domain.

    The patches tile the cells they cover without overlapping; a trimmed surface leaves cells
    without data uncovered (no patch). Patches of different ``regions`` are separate sheets (the
    grid was cut between them): they are not joined, continuity is measured within a region.

    Parameters
    ----------
    control_nets : (P, 4, 4, 3) float
        ``net[a, b]``: control point ``a`` along u (grid rows), ``b`` along v (grid columns).
    cells : (P, 4) int
        ``r0, r1, c0, c1`` grid-index extent of each patch; on a periodic grid a patch that wraps
        has ``c1 > C`` or ``c1 == C``.
    levels : (P,) int
        Subdivision depth of each patch (0 = the initial control grid).
    grid_shape : (int, int)
        ``(R, C)`` of the grid the surface was fitted to.
    periodic : bool
        Column ``C`` is column 0.
    units : str
        Length unit of the control points.
    regions : (P,) int, optional
        Region (sheet) of each patch; default all 0.
    orientation : {1, -1} or (P,) array of them
        Which side of each patch is out: ``1`` when the outward normal is ``X_col x X_row``
        (``Q_v x Q_u``), ``-1`` when it is ``X_row x X_col`` (``Q_u x Q_v``); one value for all
        patches or one per patch (regions of a turntable scan can be seen the other way round).
        Meshes are wound, OBJ and STEP faces oriented by it.
    """

    control_nets: np.ndarray
    cells: np.ndarray
    levels: np.ndarray
    grid_shape: tuple[int, int]
    periodic: bool
    units: str = "mm"
    regions: np.ndarray = None  # type: ignore[assignment]  # None: all 0 (set in __post_init__)
    orientation: np.ndarray = 1  # type: ignore[assignment]  # one value for all (made per patch)

    def __post_init__(self) -> None:
        nets = np.asarray(self.control_nets, dtype=np.float64)
        cells = np.asarray(self.cells, dtype=np.int64)
        levels = np.asarray(self.levels, dtype=np.int64)
        regions = np.zeros(len(nets), dtype=np.int64) if self.regions is None else np.asarray(self.regions, dtype=np.int64)
        # (np.int64 arrays from here on: the type annotations say what the fields hold after this)
        if nets.ndim != 4 or nets.shape[1:] != (4, 4, 3):
            raise FitParameterError(f"control nets must have shape (P, 4, 4, 3), got {nets.shape}")
        if cells.shape != (len(nets), 4) or levels.shape != (len(nets),) or regions.shape != (len(nets),):
            raise FitParameterError(
                f"expected cells (P, 4), levels (P,) and regions (P,) for P={len(nets)}, "
                f"got {cells.shape}, {levels.shape} and {regions.shape}"
            )
        orientation = np.broadcast_to(np.asarray(self.orientation, dtype=np.int64), (len(nets),)).copy()
        if not np.isin(orientation, (1, -1)).all():
            raise FitParameterError(f"orientation must be 1 or -1 (per patch), got {self.orientation!r}")
        for name, arr in (("control_nets", nets), ("cells", cells), ("levels", levels), ("regions", regions),
                          ("orientation", orientation)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "grid_shape", (int(self.grid_shape[0]), int(self.grid_shape[1])))

    @property
    def patch_count(self) -> int:
        return len(self.control_nets)

    @property
    def cell_columns(self) -> int:
        """Cells per grid row: ``C`` on a periodic grid, ``C - 1`` otherwise."""
        return self.grid_shape[1] if self.periodic else self.grid_shape[1] - 1

    def oriented_nets(self) -> np.ndarray:
        """``(P, 4, 4, 3)``: the nets with u and v swapped where needed, so ``Q_u x Q_v`` points out."""
        return np.where((self.orientation == 1)[:, None, None, None], np.swapaxes(self.control_nets, 1, 2), self.control_nets)

    # -- evaluation -------------------------------------------------------------------------

    def evaluate(self, patch: np.ndarray, u: np.ndarray, v: np.ndarray, *, order: int = 0) -> list[np.ndarray]:
        """Evaluate patches at local parameters, in chunks (eq 1 of the seed paper).

        Parameters
        ----------
        patch : (N,) int
            Patch index of each point.
        u, v : (N,) float
            Local parameters in [0, 1].
        order : int
            0, 1 or 2: see :func:`evaluate_nets`.

        Returns
        -------
        list of (N, 3) float
        """
        patch = np.asarray(patch, dtype=np.int64)
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        count = 1 + 2 * (order >= 1) + 3 * (order >= 2)
        out = [np.empty((len(patch), 3)) for _ in range(count)]
        for start in range(0, len(patch), CHUNK):
            sl = slice(start, start + CHUNK)
            for dst, src in zip(out, evaluate_nets(np.take(self.control_nets, patch[sl], axis=0), u[sl], v[sl], order=order)):
                dst[sl] = src
        return out

    @cached_property
    def owner(self) -> np.ndarray:
        """``(R-1, C-1)`` (open) or ``(R-1, C)`` (periodic) int: the patch owning each grid cell, -1 for none."""
        owner = owner_map(self.cells, self.grid_shape, self.periodic)
        owner.setflags(write=False)
        return owner

    @cached_property
    def net_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each control net's box in the patch's own frame (it holds the patch: convex hull).

        Returns
        -------
        frame : (P, 3, 3) float
            Rows: the unit direction of the patch's u, the in-plane normal to it, the normal.
        lo, hi : (P, 3) float
            Extent of the 16 control points along those directions.
        """
        nets = self.control_nets
        du = (nets[:, 3, 0] + nets[:, 3, 3]) - (nets[:, 0, 0] + nets[:, 0, 3])
        dv = (nets[:, 0, 3] + nets[:, 3, 3]) - (nets[:, 0, 0] + nets[:, 3, 0])
        e1 = _unit(du, fallback=np.array([1.0, 0.0, 0.0]))
        e3 = _unit(np.cross(e1, dv), fallback=_any_normal(e1))
        e2 = np.cross(e3, e1)
        frame = np.stack([e1, e2, e3], axis=1)
        local = np.einsum("pij,pkj->pki", frame, nets.reshape(-1, 16, 3))
        return frame, local.min(axis=1), local.max(axis=1)

    def box_distance(self, patch: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``(N,)``: distance of each point to its patch's control-net box, a lower bound of its
        distance to the patch."""
        frame, lo, hi = self.net_frames
        y = np.einsum("nij,nj->ni", np.take(frame, patch, axis=0), points)
        gap = np.maximum(np.take(lo, patch, axis=0) - y, 0.0) + np.maximum(y - np.take(hi, patch, axis=0), 0.0)
        return np.sqrt(np.einsum("nk,nk->n", gap, gap))

    def locate(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Patch and local parameters of global fractional grid indices.

        Parameters
        ----------
        rows, cols : (N,) float
            Grid indices (fractional); columns wrap on a periodic grid.

        Returns
        -------
        patch : (N,) int
            -1 where no patch covers the point.
        u, v : (N,) float
        """
        nrows, ncols = self.grid_shape
        s = np.clip(np.asarray(rows, dtype=np.float64), 0.0, nrows - 1.0)
        t = np.asarray(cols, dtype=np.float64)
        if self.periodic:
            t = np.mod(t, ncols)
            cc = np.minimum(np.floor(t).astype(np.int64), ncols - 1)
        else:
            t = np.clip(t, 0.0, ncols - 1.0)
            cc = np.minimum(np.floor(t).astype(np.int64), ncols - 2)
        rc = np.minimum(np.floor(s).astype(np.int64), nrows - 2)
        patch = self.owner[rc, cc]
        safe = np.maximum(patch, 0)
        r0, r1, c0, c1 = self.cells[safe].T
        if self.periodic:
            t = c0 + np.mod(t - c0, ncols)
        u = np.clip((s - r0) / (r1 - r0), 0.0, 1.0)
        v = np.clip((t - c0) / (c1 - c0), 0.0, 1.0)
        return patch, u, v

    def evaluate_grid(self, rows: np.ndarray, cols: np.ndarray, *, order: int = 0) -> list[np.ndarray]:
        """Evaluate the surface at global fractional grid indices; derivatives per index unit.

        Points over uncovered cells (a trimmed surface) are NaN.

        Parameters
        ----------
        rows, cols : (N,) float
        order : int
            0 or 1.

        Returns
        -------
        list of (N, 3) float
            ``[X]`` or ``[X, dX/drow, dX/dcol]``.
        """
        patch, u, v = self.locate(rows, cols)
        out = self.evaluate(np.maximum(patch, 0), u, v, order=order)
        if order >= 1:
            r0, r1, c0, c1 = self.cells[np.maximum(patch, 0)].T
            out[1] = out[1] / (r1 - r0)[:, None]
            out[2] = out[2] / (c1 - c0)[:, None]
        for x in out:
            x[patch < 0] = np.nan
        return out

    def __call__(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Positions at global fractional grid indices, ``(N, 3)`` (NaN over uncovered cells)."""
        return self.evaluate_grid(rows, cols)[0]

    # -- tessellation -----------------------------------------------------------------------

    def tessellate(self, *, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the covered cells, watertight within each region (also at T-junctions).

        The lattice is every ``step`` samples plus every patch boundary, so each lattice cell lies
        in one patch and every patch corner is a lattice vertex; each lattice vertex is evaluated
        once per region, so neighbouring patches of a region share their mesh vertices, and the
        mesh opens along the cuts between regions. Triangles are wound so their normals point
        out (see ``orientation``).

        Parameters
        ----------
        step : float
            Lattice spacing in grid samples (1 = one mesh vertex per grid sample).

        Returns
        -------
        vertices : (V, 3) float
        triangles : (T, 3) int
        """
        if not step > 0:
            raise FitParameterError(f"tessellation step must be > 0, got {step}")
        nrows, ncols = self.grid_shape
        r0, r1, c0, c1 = self.cells.T
        s = np.unique(np.concatenate([np.arange(0.0, nrows - 1.0, step), [nrows - 1.0], r0, r1]).astype(np.float64))
        if self.periodic:
            t = np.unique(np.concatenate([np.arange(0.0, float(ncols), step), np.mod(c0, ncols), np.mod(c1, ncols)]))
            tq = np.append(t, float(ncols))  # the lattice closes on itself
        else:
            t = np.unique(np.concatenate([np.arange(0.0, ncols - 1.0, step), [ncols - 1.0], c0, c1]).astype(np.float64))
            tq = t
        ns, nt = len(s), len(t)
        mid_r = np.minimum(np.floor((s[:-1] + s[1:]) / 2).astype(np.int64), nrows - 2)
        mid_c = np.mod(np.floor((tq[:-1] + tq[1:]) / 2).astype(np.int64), self.cell_columns)
        cell_patch = self.owner[mid_r][:, mid_c]  # (ns-1, nq) patch of each lattice cell
        li, lj = np.nonzero(cell_patch >= 0)
        if len(li) == 0:
            return np.empty((0, 3)), np.empty((0, 3), dtype=np.int64)
        patch = cell_patch[li, lj]
        region = self.regions[patch]
        # the four corners (lattice i, j) of each kept lattice cell, keyed by region
        ci = np.stack([li, li + 1, li + 1, li], axis=1)
        cj = np.stack([lj, lj, lj + 1, lj + 1], axis=1)
        cjw = np.mod(cj, nt) if self.periodic else cj
        keys = (np.repeat(region, 4) * ns + ci.ravel()) * nt + cjw.ravel()
        uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        owner_patch = np.repeat(patch, 4)[first]
        vs = s[ci.ravel()[first]]
        vt = tq[cj.ravel()[first]]
        pr0, pr1, pc0, pc1 = self.cells[owner_patch].T
        if self.periodic:
            vt = pc0 + np.mod(vt - pc0, ncols)  # the vertex's column seen from its patch
        u = np.clip((vs - pr0) / (pr1 - pr0), 0.0, 1.0)
        v = np.clip((vt - pc0) / (pc1 - pc0), 0.0, 1.0)
        vertices = self.evaluate(owner_patch, u, v)[0]
        quads = inverse.reshape(-1, 4)  # corners (i, j), (i+1, j), (i+1, j+1), (i, j+1)
        along = (self.orientation[patch] == 1)[:, None]  # normals along X_col x X_row
        first = np.where(along, quads[:, [0, 2, 1]], quads[:, [0, 1, 2]])
        second = np.where(along, quads[:, [0, 3, 2]], quads[:, [0, 2, 3]])
        return vertices, np.concatenate([first, second])
