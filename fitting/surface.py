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
    out = [np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=-1)]
    if order >= 1:
        out.append(np.stack([-3 * s**2, 3 * s**2 - 6 * t * s, 6 * t * s - 3 * t**2, 3 * t**2], axis=-1))
    if order >= 2:
        out.append(np.stack([6 * s, 6 * t - 12 * s, 6 * s - 12 * t, 6 * t], axis=-1))
    return out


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
    bu = bernstein(u, order)
    bv = bernstein(v, order)
    rows = [np.einsum("na,nabk->nbk", b, nets) for b in bu]  # contract u first: (N, 4, 3)
    out = [np.einsum("nb,nbk->nk", bv[0], rows[0])]
    if order >= 1:
        out += [np.einsum("nb,nbk->nk", bv[0], rows[1]), np.einsum("nb,nbk->nk", bv[1], rows[0])]
    if order >= 2:
        out += [
            np.einsum("nb,nbk->nk", bv[0], rows[2]),
            np.einsum("nb,nbk->nk", bv[1], rows[1]),
            np.einsum("nb,nbk->nk", bv[2], rows[0]),
        ]
    return out


@dataclass(frozen=True, eq=False)
class BezierSurface:
    """A set of bicubic Bezier patches tiling a grid's index domain.

    Parameters
    ----------
    control_nets : (P, 4, 4, 3) float
        ``net[a, b]``: control point ``a`` along u (grid rows), ``b`` along v (grid columns).
    cells : (P, 4) int
        ``r0, r1, c0, c1`` grid-index extent of each patch; on a periodic grid the patch that wraps
        has ``c1 == C``.
    levels : (P,) int
        Subdivision level of each patch (0 = the initial control grid).
    grid_shape : (int, int)
        ``(R, C)`` of the grid the surface was fitted to.
    periodic : bool
        Column ``C`` is column 0.
    units : str
        Length unit of the control points.
    """

    control_nets: np.ndarray
    cells: np.ndarray
    levels: np.ndarray
    grid_shape: tuple[int, int]
    periodic: bool
    units: str = "mm"

    def __post_init__(self) -> None:
        nets = np.asarray(self.control_nets, dtype=np.float64)
        cells = np.asarray(self.cells, dtype=np.int64)
        levels = np.asarray(self.levels, dtype=np.int64)
        if nets.ndim != 4 or nets.shape[1:] != (4, 4, 3):
            raise FitParameterError(f"control nets must have shape (P, 4, 4, 3), got {nets.shape}")
        if cells.shape != (len(nets), 4) or levels.shape != (len(nets),):
            raise FitParameterError(
                f"expected cells (P, 4) and levels (P,) for P={len(nets)}, got {cells.shape} and {levels.shape}"
            )
        for name, arr in (("control_nets", nets), ("cells", cells), ("levels", levels)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "grid_shape", (int(self.grid_shape[0]), int(self.grid_shape[1])))

    @property
    def patch_count(self) -> int:
        return len(self.control_nets)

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
            for dst, src in zip(out, evaluate_nets(self.control_nets[patch[sl]], u[sl], v[sl], order=order)):
                dst[sl] = src
        return out

    @cached_property
    def owner(self) -> np.ndarray:
        """``(R-1, C-1)`` (open) or ``(R-1, C)`` (periodic) int: the patch owning each grid cell."""
        rows, cols = self.grid_shape
        ncols = cols if self.periodic else cols - 1
        owner = np.full((rows - 1, ncols), -1, dtype=np.int64)
        r0, r1, c0, c1 = self.cells.T
        hr, hc = r1 - r0, c1 - c0
        n = hr * hc
        pid = np.repeat(np.arange(self.patch_count), n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        rr = r0[pid] + local // hc[pid]
        cc = (c0[pid] + local % hc[pid]) % ncols
        owner[rr, cc] = pid
        if (owner < 0).any():
            raise FitParameterError("the patches do not tile the grid (a cell has no patch)")
        return owner

    def locate(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Patch and local parameters of global fractional grid indices.

        Parameters
        ----------
        rows, cols : (N,) float
            Grid indices (fractional); columns wrap on a periodic grid.

        Returns
        -------
        patch : (N,) int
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
        r0, r1, c0, c1 = self.cells[patch].T
        u = np.clip((s - r0) / (r1 - r0), 0.0, 1.0)
        v = np.clip((t - c0) / (c1 - c0), 0.0, 1.0)
        return patch, u, v

    def evaluate_grid(self, rows: np.ndarray, cols: np.ndarray, *, order: int = 0) -> list[np.ndarray]:
        """Evaluate the surface at global fractional grid indices; derivatives per index unit.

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
        out = self.evaluate(patch, u, v, order=order)
        if order >= 1:
            r0, r1, c0, c1 = self.cells[patch].T
            out[1] = out[1] / (r1 - r0)[:, None]
            out[2] = out[2] / (c1 - c0)[:, None]
        return out

    def __call__(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Positions at global fractional grid indices, ``(N, 3)``."""
        return self.evaluate_grid(rows, cols)[0]

    # -- tessellation -----------------------------------------------------------------------

    def tessellate(self, *, step: float = 1.0, valid: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh on a uniform lattice of grid indices (watertight across T-junctions).

        Every lattice vertex is evaluated once, so neighbouring patches share their mesh vertices.
        Triangles are wound so their normals follow ``dX/dcol x dX/drow``.

        Parameters
        ----------
        step : float
            Lattice spacing in grid samples (1 = one mesh vertex per grid sample).
        valid : (R, C) bool, optional
            Keep only the quads over grid cells with at least three valid corner samples (the
            data's footprint, without the fringe around isolated samples); all quads when omitted.

        Returns
        -------
        vertices : (V, 3) float
        triangles : (T, 3) int
        """
        if not step > 0:
            raise FitParameterError(f"tessellation step must be > 0, got {step}")
        nrows, ncols = self.grid_shape
        s = np.unique(np.append(np.arange(0.0, nrows - 1.0, step), nrows - 1.0))
        if self.periodic:
            t = np.arange(0.0, float(ncols), step)
        else:
            t = np.unique(np.append(np.arange(0.0, ncols - 1.0, step), ncols - 1.0))
        ss, tt = np.meshgrid(s, t, indexing="ij")
        vertices = self(ss.ravel(), tt.ravel())
        ns, nt = len(s), len(t)
        idx = np.arange(ns * nt).reshape(ns, nt)
        if self.periodic:
            idx = np.concatenate([idx, idx[:, :1]], axis=1)
            tq = np.append(t, float(ncols))
        else:
            tq = t
        a, b = idx[:-1, :-1], idx[1:, :-1]
        c, d = idx[1:, 1:], idx[:-1, 1:]
        keep = np.ones(a.shape, dtype=bool)
        if valid is not None:
            valid = np.asarray(valid, dtype=bool)
            if valid.shape != (nrows, ncols):
                raise FitParameterError(f"valid mask must have shape {(nrows, ncols)}, got {valid.shape}")
            mid_r = np.clip(np.floor((s[:-1] + s[1:]) / 2).astype(np.int64), 0, nrows - 2)
            mid_c = np.floor((tq[:-1] + tq[1:]) / 2).astype(np.int64)
            c_next = (mid_c + 1) % ncols if self.periodic else np.minimum(mid_c + 1, ncols - 1)
            mid_c = mid_c % ncols
            corners = (
                valid[mid_r][:, mid_c].astype(np.int8) + valid[mid_r + 1][:, mid_c] + valid[mid_r][:, c_next]
                + valid[mid_r + 1][:, c_next]
            )
            keep = corners >= 3
        quads = np.stack([a[keep], b[keep], c[keep], d[keep]], axis=1)
        # wound so normals follow X_col x X_row: outwards on turntable scans (rows up, columns
        # counter-clockwise) and towards the scanner on range images
        triangles = np.concatenate([quads[:, [0, 2, 1]], quads[:, [0, 3, 2]]])
        used = np.unique(triangles)
        remap = np.full(len(vertices), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return vertices[used], remap[triangles]
