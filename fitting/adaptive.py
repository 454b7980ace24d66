"""Adaptive G1 bicubic Bezier fitting of a rectangular grid (sections II-IV of the seed paper).

1. An initial control grid of ``Nu x Nv`` squares whose vertices are data samples.
2. Each vertex gets a tangent plane and a stencil of eight control points on it (eq 8, 9-1...9-6;
   see :mod:`lasersurf.fitting.stencil`).
3. Every square is a bicubic Bernstein-Bezier patch (eq 1) built from its four corner stencils.
4. A square is accepted when every data sample inside it is within ``threshold`` of its patch
   (closest-point distance); otherwise it is split into four.
5. New vertices are snapped to the data sample at the split index and get a fresh tangent plane.
   Where the paper is silent: a new vertex on an edge of a square that is *not* split (a
   T-junction) is not snapped but takes position, derivatives and twist from that neighbour's
   patch at that point (de Casteljau), so the surface never cracks and stays G1 there.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from lasersurf.fitting.continuity import Continuity, measure_continuity
from lasersurf.fitting.errors import FitParameterError, GridError
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.projection import block_evaluation, closest_points
from lasersurf.fitting.stencil import PLANES, assemble_nets, collapsed_rows, fill_holes, vertex_data
from lasersurf.fitting.surface import BezierSurface, evaluate_nets

PENDING, ACCEPTED, FLAGGED = 0, 1, 2
DEFAULT_WORKERS = min(4, os.cpu_count() or 1)
PARALLEL_SAMPLES = 200_000


@dataclass(frozen=True)
class LevelStats:
    """One row of the seed paper's Table I, with errors over all valid samples.

    ``level`` counts passes: 0 is the initialisation, each later pass splits every rejected square
    once (a square's own depth, ``BezierSurface.levels``, never exceeds ``max_depth``).
    """

    level: int
    new_points: int
    accumulated_points: int
    squares: int
    accepted: int
    max_error: float
    rms_error: float
    seconds: float


@dataclass(frozen=True, eq=False)
class Vertices:
    """The control grid's vertices and their Hermite data (grid-index units).

    Attributes
    ----------
    rows, cols : (V,) int
        Grid indices.
    position, normal, tu, tv, twist : (V, 3) float
    derived : (V,) bool
        T-junction vertices, whose data come from the neighbouring patch they lie on.
    """

    rows: np.ndarray
    cols: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    tu: np.ndarray
    tv: np.ndarray
    twist: np.ndarray
    derived: np.ndarray


@dataclass(frozen=True, eq=False)
class FitResult:
    """What :func:`fit` found.

    Attributes
    ----------
    surface : BezierSurface
        The patches: ``surface.control_nets (P, 4, 4, 3)``, ``surface.cells (P, 4)``.
    grid : Grid
        The input.
    status : (P,) int
        1 accepted within the threshold, 2 flagged (accepted at minimum size or maximum depth
        without meeting it).
    vertices : Vertices
    levels : list of LevelStats
        Level 0 is the initialisation.
    errors : (R, C) float
        Closest-point distance of each sample to the surface (NaN where no sample).
    parametric_errors : (R, C) float
        Distance to the surface point at the sample's own grid parameter.
    continuity : Continuity
    params : dict
    seconds : float
    """

    surface: BezierSurface
    grid: Grid
    status: np.ndarray
    vertices: Vertices
    levels: list[LevelStats]
    errors: np.ndarray
    parametric_errors: np.ndarray
    continuity: Continuity
    params: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def control_nets(self) -> np.ndarray:
        """``(P, 4, 4, 3)`` control nets."""
        return self.surface.control_nets

    @property
    def cells(self) -> np.ndarray:
        """``(P, 4)`` grid cells ``r0, r1, c0, c1``."""
        return self.surface.cells

    def evaluate(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Surface points at global fractional grid indices, ``(N, 3)``."""
        return self.surface(rows, cols)

    def tessellate(self, *, step: float = 1.0, trim: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh; ``trim`` keeps only the data's footprint. See :meth:`BezierSurface.tessellate`."""
        return self.surface.tessellate(step=step, valid=self.grid.valid if trim else None)

    def report(self) -> dict[str, Any]:
        """The ``params``, ``levels`` and ``final`` parts of ``report.json``."""
        valid = self.grid.valid
        err = self.errors[valid]
        return {
            "params": dict(self.params),
            "levels": [asdict(level) for level in self.levels],
            "final": {
                "patches": self.surface.patch_count,
                "vertices": len(self.vertices.rows),
                "t_junctions": int(self.vertices.derived.sum()),
                "max_error": float(err.max()),
                "rms_error": float(np.sqrt(np.mean(err**2))),
                "max_parametric_error": float(self.parametric_errors[valid].max()),
                "g1_max_angle_deg": self.continuity.max_angle_deg,
                "max_gap": self.continuity.max_gap,
                "unaccepted": int((self.status == FLAGGED).sum()),
                "continuity_samples": self.continuity.samples,
                "degenerate_normals": self.continuity.degenerate,
            },
            "seconds": self.seconds,
        }


def _ragged(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Owner index and offset within its owner, for ``counts[i]`` consecutive items per owner."""
    owner = np.repeat(np.arange(len(counts)), counts)
    offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, offset


def _initial_lines(count: int, squares: int, *, periodic: bool) -> np.ndarray:
    if periodic:
        return np.floor(np.arange(squares + 1) * count / squares + 0.5).astype(np.int64)
    return np.floor(np.linspace(0, count - 1, squares + 1) + 0.5).astype(np.int64)


def _validate(grid: Grid, threshold: float, initial: tuple[int, int], plane: str, max_depth: int, quantile: float) -> None:
    if not isinstance(grid, Grid):
        raise GridError(f"fit expects a fitting.Grid, got {type(grid).__name__}")
    if not (isinstance(threshold, (int, float)) and np.isfinite(threshold) and threshold >= 0):
        raise FitParameterError(f"threshold must be a finite number >= 0, got {threshold!r}")
    if plane not in PLANES:
        raise FitParameterError(f"plane must be one of {PLANES}, got {plane!r}")
    if not (isinstance(max_depth, int) and 0 <= max_depth <= 30):
        raise FitParameterError(f"max_depth must be an integer in 0..30, got {max_depth!r}")
    if not 0.0 < quantile <= 1.0:
        raise FitParameterError(f"quantile must be in (0, 1], got {quantile!r}")
    nu, nv = initial
    rows, cols = grid.shape
    col_span = cols if grid.periodic else cols - 1
    if not (isinstance(nu, (int, np.integer)) and isinstance(nv, (int, np.integer)) and nu >= 1 and nv >= 1):
        raise FitParameterError(f"initial grid must be two positive integers, got {initial!r}")
    if grid.periodic and nv < 2:
        raise FitParameterError(f"a periodic grid needs at least 2 initial squares around, got {nv}")
    if nu > rows - 1 or nv > col_span:
        raise FitParameterError(
            f"initial grid {nu} x {nv} squares does not fit a {rows} x {cols} grid "
            f"(at most {rows - 1} x {col_span})"
        )


class _Fitter:
    """The mutable state of one fit: leaves of the quadtree and the vertices."""

    def __init__(self, grid: Grid, *, plane: str, radius: int, iterations: int) -> None:
        self.grid = grid
        self.rows, self.cols = grid.shape
        self.periodic = grid.periodic
        self.points = grid.points
        self.valid = grid.valid
        self.filled = fill_holes(np.nan_to_num(grid.points), self.valid)
        self.poles = collapsed_rows(grid.points, self.valid)
        self.plane = plane
        self.radius = radius
        self.iterations = iterations
        self.ncells = self.cols if self.periodic else self.cols - 1
        # vertices
        self.vkey = np.empty(0, dtype=np.int64)
        self.vrow = np.empty(0, dtype=np.int64)
        self.vcol = np.empty(0, dtype=np.int64)
        self.free_ready = np.empty(0, dtype=bool)
        self.free = {name: np.empty((0, 3)) for name in ("position", "normal", "tu", "tv")}
        self.data = {name: np.empty((0, 3)) for name in ("position", "normal", "tu", "tv", "twist")}
        self.derived = np.empty(0, dtype=bool)
        self.container = np.empty(0, dtype=np.int64)
        self.errors = np.full((self.rows, self.cols), np.nan)
        self.param_errors = np.full((self.rows, self.cols), np.nan)

    # -- vertices -----------------------------------------------------------------------------

    def key(self, r: np.ndarray, c: np.ndarray) -> np.ndarray:
        c = np.mod(c, self.cols) if self.periodic else c
        return r * self.cols + c

    def add_vertices(self, cells: np.ndarray) -> int:
        r0, r1, c0, c1 = cells.T
        keys = np.concatenate([self.key(r0, c0), self.key(r0, c1), self.key(r1, c0), self.key(r1, c1)])
        new = np.setdiff1d(np.unique(keys), self.vkey, assume_unique=True)
        self.vkey = np.concatenate([self.vkey, new])
        self.vrow = np.concatenate([self.vrow, new // self.cols])
        self.vcol = np.concatenate([self.vcol, new % self.cols])
        self.free_ready = np.concatenate([self.free_ready, np.zeros(len(new), dtype=bool)])
        for store in (self.free, self.data):
            for name in store:
                store[name] = np.concatenate([store[name], np.full((len(new), 3), np.nan)])
        self.order = np.argsort(self.vkey)
        return len(new)

    def vertex_index(self, keys: np.ndarray) -> np.ndarray:
        pos = np.searchsorted(self.vkey[self.order], keys)
        return self.order[pos]

    def corners(self, cells: np.ndarray) -> np.ndarray:
        r0, r1, c0, c1 = cells.T
        return np.stack(
            [self.vertex_index(self.key(r, c)) for r, c in ((r0, c0), (r0, c1), (r1, c0), (r1, c1))], axis=1
        )

    # -- quadtree ------------------------------------------------------------------------------

    def owner_map(self, cells: np.ndarray) -> np.ndarray:
        r0, r1, c0, c1 = cells.T
        hr, hc = r1 - r0, c1 - c0
        leaf, local = _ragged(hr * hc)
        owner = np.full((self.rows - 1, self.ncells), -1, dtype=np.int64)
        owner[r0[leaf] + local // hc[leaf], np.mod(c0[leaf] + local % hc[leaf], self.ncells)] = leaf
        return owner

    def classify(self, cells: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Find T-junction vertices: container leaf and local (u, v) on its edge (-1 when free)."""
        nv = len(self.vkey)
        container = np.full(nv, -1, dtype=np.int64)
        cu = np.zeros(nv)
        cv = np.zeros(nv)
        r, c = self.vrow, self.vcol
        for dr, dc in ((0, 0), (-1, 0), (0, -1), (-1, -1)):
            rr, cc = r + dr, c + dc
            ok = (rr >= 0) & (rr < self.rows - 1)
            if self.periodic:
                cc = np.mod(cc, self.cols)
            else:
                ok &= (cc >= 0) & (cc < self.cols - 1)
            idx = np.flatnonzero(ok)
            leaf = owner[rr[idx], cc[idx]]
            l0, l1, m0, m1 = cells[leaf].T
            # the vertex's column seen from this leaf (unwrapped into the leaf's range)
            col = c[idx]
            if self.periodic:
                col = m0 + np.mod(col - m0 - (dc < 0), self.cols) + (dc < 0)
            row = r[idx]
            on_row_edge = ((row == l0) | (row == l1)) & (col > m0) & (col < m1)
            on_col_edge = ((col == m0) | (col == m1)) & (row > l0) & (row < l1)
            hit = on_row_edge | on_col_edge
            sel = idx[hit]
            container[sel] = leaf[hit]
            cu[sel] = (row[hit] - l0[hit]) / (l1[hit] - l0[hit])
            cv[sel] = (col[hit] - m0[hit]) / (m1[hit] - m0[hit])
        return container, cu, cv

    def update_data(self, cells: np.ndarray, levels: np.ndarray, corners: np.ndarray, owner: np.ndarray) -> None:
        container, cu, cv = self.classify(cells, owner)
        derived = container >= 0
        need = np.flatnonzero(~derived & ~self.free_ready)
        if len(need):
            pos, nrm, tu, tv = vertex_data(
                self.points, self.valid, self.filled, self.vrow[need], self.vcol[need],
                periodic=self.periodic, plane=self.plane, radius=self.radius, poles=self.poles,
            )
            for name, value in (("position", pos), ("normal", nrm), ("tu", tu), ("tv", tv)):
                self.free[name][need] = value
            self.free_ready[need] = True
        for name in ("position", "normal", "tu", "tv"):
            self.data[name][~derived] = self.free[name][~derived]
        self.data["twist"][~derived] = 0.0
        self.derived = derived
        self.container = container
        if not derived.any():
            return
        dlev = np.where(derived, levels[np.maximum(container, 0)], -1)
        hu_all = (cells[:, 1] - cells[:, 0]).astype(np.float64)
        hv_all = (cells[:, 3] - cells[:, 2]).astype(np.float64)
        for lev in np.unique(dlev[derived]):
            sel = np.flatnonzero(dlev == lev)
            leaf = container[sel]
            nets = assemble_nets(
                corners[leaf], self.data["position"], self.data["tu"], self.data["tv"], self.data["twist"],
                hu_all[leaf], hv_all[leaf],
            )
            q, qu, qv, _, quv, _ = evaluate_nets(nets, cu[sel], cv[sel], order=2)
            hu, hv = hu_all[leaf][:, None], hv_all[leaf][:, None]
            tu, tv = qu / hu, qv / hv
            n = np.cross(tu, tv)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
            self.data["position"][sel] = q
            self.data["tu"][sel] = tu
            self.data["tv"][sel] = tv
            self.data["twist"][sel] = quv / (hu * hv)
            self.data["normal"][sel] = n

    # -- errors --------------------------------------------------------------------------------

    def samples(self, nets: np.ndarray, cells: np.ndarray) -> tuple[
            np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
        """Valid samples owned by each leaf, with the patch evaluated at their grid parameters.

        Cells are half-open (the grid's last row and column close them). Leaves of equal shape are
        evaluated together on their tensor grid of parameters (:func:`block_evaluation`).
        """
        r0, r1, c0, c1 = cells.T
        nr = r1 - r0 + (r1 == self.rows - 1)
        nc = c1 - c0 + ((c1 == self.cols - 1) & (not self.periodic))
        shapes = np.stack([r1 - r0, c1 - c0, nr, nc], axis=1)
        kinds, group = np.unique(shapes, axis=0, return_inverse=True)
        parts = []
        for g, (hu, hv, n_r, n_c) in enumerate(kinds):
            leaf = np.flatnonzero(group.ravel() == g)
            rr = r0[leaf, None] + np.arange(n_r)[None, :]  # (p, n_r)
            cu = c0[leaf, None] + np.arange(n_c)[None, :]
            cc = np.mod(cu, self.cols)
            keep = self.valid[rr[:, :, None], cc[:, None, :]]  # (p, n_r, n_c)
            if not keep.any():
                continue
            flat = np.flatnonzero(keep)
            p_i, ij = np.divmod(flat, n_r * n_c)
            i_i, j_i = np.divmod(ij, n_c)
            evals = [e.reshape(-1, 3) for e in block_evaluation(nets[leaf], np.arange(n_r) / hu, np.arange(n_c) / hv)]
            if len(flat) < keep.size:
                evals = [e[flat] for e in evals]
            parts.append((leaf[p_i], rr[p_i, i_i], cc[p_i, j_i], i_i / hu, j_i / hv, evals))
        if not parts:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty, empty, np.empty(0), np.empty(0), [np.empty((0, 3))] * 6
        if len(parts) == 1:
            return (*parts[0][:5], parts[0][5])
        leaf, rr, cc, u, v = (np.concatenate([p[k] for p in parts]) for k in range(5))
        seed = [np.concatenate([p[5][k] for p in parts]) for k in range(6)]
        return leaf, rr, cc, u, v, seed

    def test(
        self, nets: np.ndarray, cells: np.ndarray, which: np.ndarray, quantile: float, tol: float,
        pool: ThreadPoolExecutor | None = None, workers: int = 1,
    ) -> np.ndarray:
        """Per-leaf error statistic (max or quantile) for leaves ``which``; NaN when no samples.

        With a ``pool`` and at least :data:`PARALLEL_SAMPLES` samples the leaves are shared out in
        groups of about equal sample counts: each group's work is numpy on its own arrays (the GIL
        is released), the results are the same. Fewer samples are not worth the threads.
        """
        r0, r1, c0, c1 = cells[which].T
        load = np.cumsum((r1 - r0 + 1) * (c1 - c0 + 1))
        if pool is None or workers < 2 or len(which) < 2 or load[-1] < PARALLEL_SAMPLES:
            return self._test(nets, cells, which, quantile, tol)
        parts = np.searchsorted(load, load[-1] * np.arange(1, workers) / workers)
        groups = [g for g in np.split(np.arange(len(which)), parts) if len(g)]
        stats = list(pool.map(lambda g: self._test(nets, cells, which[g], quantile, tol), groups))
        out = np.empty(len(which))
        for g, stat in zip(groups, stats):
            out[g] = stat
        return out

    def _test(self, nets: np.ndarray, cells: np.ndarray, which: np.ndarray, quantile: float, tol: float) -> np.ndarray:
        leaf, rr, cc, u, v, seed = self.samples(nets[which], cells[which])
        param, closest = closest_points(
            nets[which], leaf, self.points[rr, cc], u, v, seed=seed, iterations=self.iterations, tol=tol
        )
        self.errors[rr, cc] = closest  # each sample belongs to one leaf: groups write disjoint entries
        self.param_errors[rr, cc] = param
        stat = np.full(len(which), np.nan)
        if len(leaf) == 0:
            return stat
        # each leaf's samples are contiguous (see samples)
        starts = np.flatnonzero(np.r_[True, leaf[1:] != leaf[:-1]])
        owners = leaf[starts]
        if quantile >= 1.0:
            stat[owners] = np.maximum.reduceat(closest, starts)
            return stat
        # the order statistic that leaves floor((1 - q) n) samples above it: a square of n
        # samples may have that many outliers (none while n < 1 / (1 - q))
        order = np.lexsort((closest, leaf))  # by leaf, then by error
        leaf_s, err_s = leaf[order], closest[order]
        starts = np.flatnonzero(np.r_[True, leaf_s[1:] != leaf_s[:-1]])
        counts = np.diff(np.r_[starts, len(leaf_s)])
        pick = starts + counts - 1 - np.floor((1.0 - quantile) * counts + 1e-9).astype(np.int64)
        stat[leaf_s[starts]] = err_s[pick]
        return stat


def fit(
    grid: Grid,
    *,
    threshold: float,
    initial: tuple[int, int] = (3, 6),
    plane: str = "tls",
    max_depth: int = 8,
    quantile: float = 1.0,
    window: int = 3,
    newton_iterations: int = 8,
    progress: Callable[[LevelStats], None] | None = None,
    workers: int = DEFAULT_WORKERS,
) -> FitResult:
    """Fit adaptive G1 bicubic Bezier patches to a grid (the seed paper's method).

    Parameters
    ----------
    grid : Grid
        ``points : (R, C, 3)`` with NaN holes; rows are the paper's u, columns its v.
    threshold : float
        A square is accepted when its samples are within this closest-point distance of its
        patch (grid units).
    initial : (int, int)
        ``Nu x Nv`` initial squares (the paper uses 3 x 6).
    plane : {"tls", "paper"}
        Tangent plane estimate: total least squares (default; works for vertical planes) or the
        paper's ``z = ax + by + c`` (eq 8).
    max_depth : int
        Maximum subdivision level.
    quantile : float
        Acceptance statistic: 1.0 is the paper's maximum; e.g. 0.99 lets a square of ``n`` samples
        have ``floor(0.01 n)`` outliers beyond the threshold.
    window : int
        Half size, in samples, of the neighbourhood used for tangent planes and derivatives (a
        local cubic fit: needs at least 3).
    newton_iterations : int
        Steps of the closest-point projection.
    progress : callable, optional
        Called with each level's :class:`LevelStats` as it completes.
    workers : int
        Threads sharing the error computation (default: the machine's cores, at most 4); the
        result does not depend on it.

    Returns
    -------
    FitResult
    """
    initial = tuple(initial)  # type: ignore[assignment]
    if len(initial) != 2:
        raise FitParameterError(f"initial grid must be (Nu, Nv), got {initial!r}")
    _validate(grid, threshold, initial, plane, max_depth, quantile)
    if not (isinstance(window, int) and window >= 3):
        raise FitParameterError(f"window must be an integer >= 3, got {window!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise FitParameterError(f"workers must be an integer >= 1, got {workers!r}")
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        return _fit(grid, threshold=threshold, initial=initial, plane=plane, max_depth=max_depth, quantile=quantile,
                    window=window, newton_iterations=newton_iterations, progress=progress, pool=pool, workers=workers)


def _fit(
    grid: Grid, *, threshold: float, initial: tuple[int, int], plane: str, max_depth: int, quantile: float,
    window: int, newton_iterations: int, progress: Callable[[LevelStats], None] | None,
    pool: ThreadPoolExecutor | None, workers: int,
) -> FitResult:
    start = time.perf_counter()
    tol = 1e-3 * threshold if threshold > 0 else 1e-9 * grid.extent()
    state = _Fitter(grid, plane=plane, radius=window, iterations=newton_iterations)
    rows_i = _initial_lines(grid.shape[0], initial[0], periodic=False)
    cols_i = _initial_lines(grid.shape[1], initial[1], periodic=grid.periodic)
    rr, cc = np.meshgrid(np.arange(initial[0]), np.arange(initial[1]), indexing="ij")
    cells = np.stack([rows_i[rr.ravel()], rows_i[rr.ravel() + 1], cols_i[cc.ravel()], cols_i[cc.ravel() + 1]], axis=1)
    levels = np.zeros(len(cells), dtype=np.int64)
    status = np.full(len(cells), PENDING)
    tested = np.full((len(cells), 4, 4, 3), np.nan)
    table: list[LevelStats] = []
    level = 0
    while True:
        t0 = time.perf_counter()
        new_points = state.add_vertices(cells)
        owner = state.owner_map(cells)
        corners = state.corners(cells)
        state.update_data(cells, levels, corners, owner)
        hu = (cells[:, 1] - cells[:, 0]).astype(np.float64)
        hv = (cells[:, 3] - cells[:, 2]).astype(np.float64)
        d = state.data
        nets = assemble_nets(corners, d["position"], d["tu"], d["tv"], d["twist"], hu, hv)
        dirty = np.flatnonzero(~(nets == tested).all(axis=(1, 2, 3)))
        if len(dirty):
            stat = state.test(nets, cells, dirty, quantile, tol, pool, workers)
            ok = np.isnan(stat) | (stat <= threshold)
            stuck = (hu[dirty] < 2) | (hv[dirty] < 2) | (levels[dirty] >= max_depth)
            status[dirty] = np.where(ok, ACCEPTED, np.where(stuck, FLAGGED, PENDING))
            tested[dirty] = nets[dirty]
        err = state.errors[state.valid]
        stats = LevelStats(
            level=level,
            new_points=new_points,
            accumulated_points=len(state.vkey),
            squares=len(cells),
            accepted=int((status == ACCEPTED).sum()),
            max_error=float(err.max()),
            rms_error=float(np.sqrt(np.mean(err**2))),
            seconds=time.perf_counter() - t0,
        )
        table.append(stats)
        if progress is not None:
            progress(stats)
        # A failing square cannot improve along an edge pinned to a coarser neighbour's patch
        # (its T-junction vertices follow that patch): split the neighbour too.
        pinned = state.container[corners[status != ACCEPTED].ravel()]
        pinned = np.unique(pinned[pinned >= 0])
        pinned = pinned[(hu[pinned] >= 2) & (hv[pinned] >= 2) & (levels[pinned] < max_depth)]
        split = np.union1d(np.flatnonzero(status == PENDING), pinned)
        if len(split) == 0:
            break
        cells, levels, status, tested = _split(cells, levels, status, tested, split)
        level += 1
    surface = BezierSurface(nets, cells, levels, grid.shape, grid.periodic, grid.units)
    continuity = measure_continuity(surface)
    vertices = Vertices(
        rows=state.vrow, cols=state.vcol, derived=state.derived, **{k: v.copy() for k, v in state.data.items()}
    )
    params = {
        "threshold": float(threshold),
        "initial": [int(initial[0]), int(initial[1])],
        "plane": plane,
        "max_depth": max_depth,
        "quantile": quantile,
        "window": window,
    }
    return FitResult(
        surface=surface,
        grid=grid,
        status=status,
        vertices=vertices,
        levels=table,
        errors=state.errors,
        parametric_errors=state.param_errors,
        continuity=continuity,
        params=params,
        seconds=time.perf_counter() - start,
    )


def _split(
    cells: np.ndarray, levels: np.ndarray, status: np.ndarray, tested: np.ndarray, split: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Replace the leaves ``split`` by their four children (split at the middle sample)."""
    keep = np.ones(len(cells), dtype=bool)
    keep[split] = False
    r0, r1, c0, c1 = cells[split].T
    rm = (r0 + r1) // 2
    cm = (c0 + c1) // 2
    children = np.concatenate(
        [
            np.stack([r0, rm, c0, cm], axis=1),
            np.stack([r0, rm, cm, c1], axis=1),
            np.stack([rm, r1, c0, cm], axis=1),
            np.stack([rm, r1, cm, c1], axis=1),
        ]
    )
    child_levels = np.tile(levels[split] + 1, 4)
    return (
        np.concatenate([cells[keep], children]),
        np.concatenate([levels[keep], child_levels]),
        np.concatenate([status[keep], np.full(len(children), PENDING)]),
        np.concatenate([tested[keep], np.full((len(children), 4, 4, 3), np.nan)]),
    )
