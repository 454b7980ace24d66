"""Adaptive G1 bicubic Bezier fitting of a rectangular grid (sections II-IV of the seed paper).

The paper's method, inside each region of the grid:

1. The grid is cut at its discontinuities into regions, one smooth sheet each
   (:mod:`lasersurf.fitting.discontinuities`); samples of regions too small to fit (mixed pixels)
   are rejected. The paper assumes one sheet; each region is fitted on its own, the other
   regions' samples being holes to it.
2. An initial control grid of ``Nu x Nv`` squares over the region, whose vertices are data samples.
3. Each vertex gets a tangent plane and a stencil of eight control points on it (eq 8, 9-1...9-6;
   see :mod:`lasersurf.fitting.stencil`).
4. Every square is a bicubic Bernstein-Bezier patch (eq 1) built from its four corner stencils.
5. A square is accepted when every data sample in it is within ``threshold`` of the surface: the
   exact closest-point distance over its patch and the patches around it
   (:mod:`lasersurf.fitting.closest`); otherwise it is split into four.
6. New vertices are snapped to the data sample at the split index and get a fresh tangent plane.
   Where the paper is silent: a new vertex on an edge of a square that is *not* split (a
   T-junction) is not snapped but takes position, derivatives and twist from that neighbour's
   patch at that point (de Casteljau), so the surface never cracks and stays G1 there.
7. The surface is trimmed to the data (:mod:`lasersurf.fitting.trimming`) and oriented so that
   its normals point out of the object; the final distances are those of every sample to the
   emitted surface.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.ndimage import maximum_filter

from lasersurf.fitting.blas import one_blas_thread
from lasersurf.fitting.closest import WINDOW, Closest, own_cells, parametric_distance, surface_distance
from lasersurf.fitting.continuity import Continuity, measure_continuity
from lasersurf.fitting.discontinuities import Segmentation, circular_span, segment
from lasersurf.fitting.errors import FitParameterError, GridError
from lasersurf.fitting.grid import MIN_SAMPLES, Grid
from lasersurf.fitting.least_squares import normal_equations, solve, vertex_map
from lasersurf.fitting.options import FitOptions
from lasersurf.fitting.stencil import assemble_nets, collapsed_rows, fill_holes, vertex_data
from lasersurf.fitting.surface import BezierSurface, evaluate_nets, owner_map, with_owner
from lasersurf.fitting.trimming import bridged_coverage, data_triangles, stray_cells, suspect_cells, trim

PENDING, ACCEPTED, FLAGGED = 0, 1, 2
DEFAULT_WORKERS = min(4, os.cpu_count() or 1)
#: Fewer samples to project exactly than this are not worth sharing out over threads.
PARALLEL_SAMPLES = 20_000
#: Fewer samples' bounds than this are not worth sharing out over threads.
PARALLEL_BOUNDS = 200_000
#: Samples per piece of a shared-out measure (its memory grows with it).
PIECE_SAMPLES = 1 << 17


@dataclass(frozen=True)
class LevelStats:
    """One row of the seed paper's Table I, with the errors of the samples to that level's surface.

    In :attr:`FitResult.levels` a row is a subdivision depth (0 is the initialisation); in
    :attr:`FitResult.passes` a row is one pass of the algorithm (every rejected square split
    once), ``depth`` being the deepest square after it. They differ only where a pass splits
    no square deeper (a coarse neighbour pinning a T-junction, see :func:`fit`). Errors are
    those of the fitted samples to the untrimmed surfaces of that level: ``max_error`` is the
    exact maximum; ``rms_bound`` is an upper bound of the exact RMS, from the exact distance where
    acceptance needed it and the distance at the sample's own grid parameter elsewhere (so is
    the final ``rms_bound`` of :meth:`FitResult.report`; the exact RMS is that of :attr:`FitResult.errors`).
    """

    level: int
    depth: int
    new_points: int
    accumulated_points: int
    squares: int
    accepted: int
    max_error: float
    rms_bound: float
    seconds: float


@dataclass(frozen=True, eq=False)
class Vertices:
    """The control grid's vertices and their Hermite data (grid-index units), all regions.

    Attributes
    ----------
    rows, cols : (V,) int
        Grid indices.
    region : (V,) int
    position, normal, tu, tv, twist : (V, 3) float
    derived : (V,) bool
        T-junction vertices, whose data come from the neighbouring patch they lie on.
    """

    rows: np.ndarray
    cols: np.ndarray
    region: np.ndarray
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
        The emitted (trimmed, oriented) patches: ``surface.control_nets (P, 4, 4, 3)``,
        ``surface.cells (P, 4)``, ``surface.regions (P,)``.
    grid : Grid
        The input.
    segmentation : Segmentation
        Cuts, regions and rejected samples.
    leaf_cells : (L, 4) int
        The fitted squares (quadtree leaves) of all regions, global cells.
    leaf_nets : (L, 4, 4, 3) float
        Their patches, untrimmed (each region's quadtree tiles its bounding box).
    status : (L,) int
        Per square: 1 accepted within the threshold, 2 flagged (left at the minimum size or the
        maximum depth without meeting it).
    leaf_levels, leaf_regions : (L,) int
    patch_leaf : (P,) int
        The square each emitted patch comes from.
    vertices : Vertices
    levels, passes : list of LevelStats
        By subdivision depth (the paper's Table I) and by pass.
    error_bounds : (R, C) float
        Per sample (NaN where none; rejected samples included, see ``segmentation.rejected``):
        the exact closest-point distance to the emitted surface where ``exact``, elsewhere the
        distance at the sample's own grid parameter, an upper bound of it. Every sample whose
        exact distance could change the report's ``max_error``, ``p99_error`` or
        ``over_threshold`` is exact (see :func:`final_errors`).
    exact : (R, C) bool
    exact_converged : (R, C) bool
        Where ``exact``: the closest point passed the first-order test.
    parametric_errors : (R, C) float
        Distance to the surface point at the sample's own grid parameter (NaN where no patch).
    continuity : Continuity
    options : FitOptions
    seconds : float
    workers : int
        Threads for :attr:`errors`.
    errors : (R, C) float
        Exact closest-point distance of every sample (NaN where none), computed on first use:
        on a large grid this costs about as much as the fit itself.
    converged : (R, C) bool
        With :attr:`errors`: the closest point of the sample passed the first-order test.
    """

    surface: BezierSurface
    grid: Grid
    segmentation: Segmentation
    leaf_cells: np.ndarray
    leaf_nets: np.ndarray
    status: np.ndarray
    leaf_levels: np.ndarray
    leaf_regions: np.ndarray
    patch_leaf: np.ndarray
    vertices: Vertices
    levels: list[LevelStats]
    passes: list[LevelStats]
    error_bounds: np.ndarray
    exact: np.ndarray
    exact_converged: np.ndarray
    parametric_errors: np.ndarray
    continuity: Continuity
    options: FitOptions
    seconds: float = 0.0
    workers: int = 1

    @cached_property
    def _closest(self) -> Closest:
        rr, cc = np.nonzero(self.grid.valid)
        with one_blas_thread(), ThreadPoolExecutor(self.workers) if self.workers > 1 else nullcontext() as pool:
            return measure_distances(
                self.surface, _samples(self.grid), rr, cc, scale=self.grid.extent(), pool=pool,
                workers=self.workers,
            )

    @cached_property
    def errors(self) -> np.ndarray:
        """``(R, C) float``: exact closest-point distance of every sample (NaN where none)."""
        out = np.full(self.grid.shape, np.nan)
        out[self.grid.valid] = self._closest.distance
        return out

    @cached_property
    def converged(self) -> np.ndarray:
        """``(R, C) bool``: the closest point of the sample (:attr:`errors`) passed the first-order test."""
        out = np.zeros(self.grid.shape, dtype=bool)
        out[self.grid.valid] = self._closest.converged
        return out

    @property
    def control_nets(self) -> np.ndarray:
        """``(P, 4, 4, 3)`` control nets."""
        return self.surface.control_nets

    @property
    def cells(self) -> np.ndarray:
        """``(P, 4)`` grid cells ``r0, r1, c0, c1``."""
        return self.surface.cells

    @property
    def fitted(self) -> np.ndarray:
        """``(R, C) bool``: the samples the surface represents (valid and not rejected)."""
        return self.grid.valid & ~self.segmentation.rejected

    def evaluate(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Surface points at global fractional grid indices, ``(N, 3)`` (NaN where trimmed)."""
        return self.surface(rows, cols)

    def tessellate(self, *, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh of the emitted surface. See :meth:`BezierSurface.tessellate`."""
        return self.surface.tessellate(step=step)

    def report(self) -> dict[str, Any]:
        """The ``params``, ``levels``, ``passes``, ``cuts`` and ``final`` parts of ``report.json``."""
        fitted = self.fitted
        err = self.error_bounds[fitted]  # exact wherever it decides max, p99 and over_threshold
        threshold = self.options.threshold
        seg = self.segmentation
        over = err > threshold
        finite = err[np.isfinite(err)]
        param = self.parametric_errors[fitted]
        param = param[np.isfinite(param)]
        depth_counts = np.bincount(self.surface.levels, minlength=1) if self.surface.patch_count else np.zeros(1)
        return {
            "params": asdict(self.options) | {"initial": list(self.options.initial)},
            "levels": [asdict(level) for level in self.levels],
            "passes": [asdict(level) for level in self.passes],
            "cuts": {
                "cut_edges": seg.cut_edges,
                "regions": seg.regions,
                "region_samples": seg.region_sizes().tolist(),
                "rejected_samples": int(seg.rejected.sum()),
                "rejected_small_regions": int(seg.small.sum()),
                "rejected_isolated": int((seg.rejected & ~seg.small & ~seg.trimmed).sum()),
                "rejected_trimmed": int(seg.trimmed.sum()),
            },
            "final": {
                "patches": self.surface.patch_count,
                "squares": len(self.status),
                "patches_per_depth": depth_counts.tolist(),
                "vertices": len(self.vertices.rows),
                "t_junctions": int(self.vertices.derived.sum()),
                "fitted_samples": int(fitted.sum()),
                "vertex_fraction": len(self.vertices.rows) / max(int(fitted.sum()), 1),
                "max_error": float(finite.max()) if len(finite) else float("nan"),
                "rms_bound": float(np.sqrt(np.mean(finite**2))) if len(finite) else float("nan"),
                "p99_error": float(np.percentile(finite, 99)) if len(finite) else float("nan"),
                "max_parametric_error": float(param.max()) if len(param) else float("nan"),
                "over_threshold": int(over.sum()),
                "over_threshold_fraction": float(over.mean()) if len(over) else 0.0,
                "unaccepted": int((self.status == FLAGGED).sum()),
                "exact_samples": int(self.exact[fitted].sum()),
                "not_converged": int((self.exact & ~self.exact_converged)[fitted].sum()),
                "g1_max_angle_deg": self.continuity.max_angle_deg,
                "max_gap": self.continuity.max_gap,
                "continuity_samples": self.continuity.samples,
                "degenerate_normals": self.continuity.degenerate,
                "outward_x_col_x_row": float(np.mean(self.surface.orientation == 1)) if self.surface.patch_count else 1.0,
            },
            "seconds": self.seconds,
        }

    def warning(self) -> str | None:
        """A one-line warning when samples remain beyond the threshold, else None."""
        final = self.report()["final"]
        if final["over_threshold"] == 0:
            return None
        return (
            f"{final['over_threshold']} of {final['fitted_samples']} samples "
            f"({100 * final['over_threshold_fraction']:.2f} %) are beyond the threshold {self.options.threshold:g} "
            f"{self.grid.units} (p99 {final['p99_error']:.4g}, max {final['max_error']:.4g}); "
            f"{final['unaccepted']} squares were left at their minimum size or the maximum depth"
        )


def _samples(grid: Grid) -> np.ndarray:
    """``(N, 3)``: the valid samples in the order of ``np.nonzero(grid.valid)`` (row by row)."""
    return np.compress(grid.valid.ravel(), grid.points.reshape(-1, 3), axis=0)


def _initial_lines(count: int, squares: int, *, periodic: bool) -> np.ndarray:
    if periodic:
        return np.floor(np.arange(squares + 1) * count / squares + 0.5).astype(np.int64)
    return np.floor(np.linspace(0, count - 1, squares + 1) + 0.5).astype(np.int64)


def measure_distances(
    surface: BezierSurface, points: np.ndarray, rows: np.ndarray, cols: np.ndarray, *,
    scale: float, pool: ThreadPoolExecutor | None = None, workers: int = 1,
) -> Closest:
    """:func:`~lasersurf.fitting.closest.surface_distance`, in pieces shared out over threads when
    worth it.

    From :data:`PARALLEL_SAMPLES` samples on, the samples go in pieces of whole patches (each
    sample's own) of about :data:`PIECE_SAMPLES`, which bounds the memory; each thread works on
    its own pieces with numpy, which releases the GIL. The result does not depend on the number
    of threads or pieces.
    """
    n = len(rows)
    if n < PARALLEL_SAMPLES:
        return surface_distance(surface, points, rows, cols, scale=scale)
    _ = surface.owner, surface.net_frames  # computed once, before the threads read them
    own = surface.owner[own_cells(surface, rows, cols)]
    order = np.argsort(own, kind="stable")
    ranked = own[order]
    pieces = max(workers, -(-n // PIECE_SAMPLES))
    cuts = np.linspace(0, n, pieces + 1).astype(np.int64)[1:-1]
    bounds = np.unique(np.r_[0, np.searchsorted(ranked, ranked[cuts], side="left"), n])
    parts = list((map if pool is None or workers < 2 else pool.map)(
        lambda k: surface_distance(
            surface, np.take(points, order[bounds[k]:bounds[k + 1]], axis=0), rows[order[bounds[k]:bounds[k + 1]]],
            cols[order[bounds[k]:bounds[k + 1]]], scale=scale,
        ),
        range(len(bounds) - 1),
    ))  # fmt: skip
    out = {}
    for name in Closest.__dataclass_fields__:
        joined = np.concatenate([getattr(p, name) for p in parts])
        out[name] = np.empty_like(joined)
        out[name][order] = joined
    return Closest(**out)


def bound_distances(
    surface: BezierSurface, points: np.ndarray, rows: np.ndarray, cols: np.ndarray, own: np.ndarray, *,
    pool: ThreadPoolExecutor | None = None, workers: int = 1,
) -> np.ndarray:
    """:func:`~lasersurf.fitting.closest.parametric_distance`, shared out over threads when worth it.

    From :data:`PARALLEL_BOUNDS` samples on, each of ``workers`` threads takes the samples of a
    run of consecutive patches (about as many samples each): a patch's samples stay together,
    so every value is the one of a single call (each patch's lattice is evaluated as in it).

    Parameters
    ----------
    points : (N, 3) float
    rows, cols : (N,) int
        Grid index of each sample.
    own : (N,) int
        Its own patch, the owner of its cell (there must be one).

    Returns
    -------
    (N,) float
    """
    n = len(rows)
    if pool is None or workers < 2 or n < PARALLEL_BOUNDS:
        return parametric_distance(surface, points, rows, cols, patch=own)
    reach = np.cumsum(np.bincount(own, minlength=surface.patch_count))
    first = np.searchsorted(reach, np.arange(1, workers) * (n / workers))  # the last patch of each run
    piece = np.searchsorted(first, own, side="left")
    out = np.empty(n)

    def run(k: int) -> None:
        take = np.flatnonzero(piece == k)
        if len(take):
            out[take] = parametric_distance(
                surface, np.take(points, take, axis=0), rows[take], cols[take], patch=own[take]
            )

    list(pool.map(run, range(workers)))
    return out


class _Region:
    """The mutable state of one region's fit: the leaves of its quadtree and its vertices.

    Works in the region's own grid (its bounding box, other samples NaN).
    """

    def __init__(self, grid: Grid, options: FitOptions, scale: float) -> None:
        self.grid = grid
        self.rows, self.cols = grid.shape
        self.periodic = grid.periodic
        self.points = grid.points
        self.valid = grid.valid
        self.filled = fill_holes(np.nan_to_num(grid.points), self.valid)
        self.poles = collapsed_rows(grid.points, self.valid)
        self.plane = options.plane
        self.radius = options.window
        self.scale = scale
        self.ncells = self.cols if self.periodic else self.cols - 1
        # vertices
        self.vkey = np.empty(0, dtype=np.int64)
        self.vrow = np.empty(0, dtype=np.int64)
        self.vcol = np.empty(0, dtype=np.int64)
        self.free_ready = np.empty(0, dtype=bool)
        self.free = {name: np.empty((0, 3)) for name in _DATA}
        self.data = {name: np.empty((0, 3)) for name in ("position", "normal", "tu", "tv", "twist")}
        self.derived = np.empty(0, dtype=bool)
        self.container = np.empty(0, dtype=np.int64)
        self.sample_rows, self.sample_cols = np.nonzero(self.valid)
        self.sample_points = _samples(grid)
        # each sample's half-open cell (the grid's last row and column close the cells next to them), flat
        cell_c = np.mod(self.sample_cols, self.ncells) if self.periodic else np.minimum(self.sample_cols, self.ncells - 1)
        self.sample_cell = np.minimum(self.sample_rows, self.rows - 2) * self.ncells + cell_c
        self.error = np.full(len(self.sample_rows), np.nan)  # per sample: exact, or an upper bound
        self.exact = np.zeros(len(self.sample_rows), dtype=bool)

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
            pos, nrm, tu, tv, twist = vertex_data(
                self.points, self.valid, self.filled, self.vrow[need], self.vcol[need],
                periodic=self.periodic, plane=self.plane, radius=self.radius, poles=self.poles,
            )
            for name, value in (("position", pos), ("normal", nrm), ("tu", tu), ("tv", tv), ("twist", twist)):
                self.free[name][need] = value
            self.free_ready[need] = True
        for name in _DATA:
            self.data[name][~derived] = self.free[name][~derived]
        self.derived = derived
        self.container = container
        self.cu, self.cv = cu, cv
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

    def least_squares(self, cells: np.ndarray, levels: np.ndarray, corners: np.ndarray, owner: np.ndarray) -> None:
        """Replace the vertex data by the least-squares fit of the samples (:mod:`.least_squares`).

        Unknowns: every datum of every vertex that is no T-junction, except on a collapsed row
        (a pole), whose position and ``T_v`` stay (the pole must close). All of them at every
        pass: where the quadtree refines, the vertices around move too. The pull goes to the
        paper's stencil data.
        """
        count = len(self.vkey)
        names = ("position", "tu", "tv", "twist")
        data = np.stack([self.data[k] for k in names], axis=1)
        prior = np.stack([self.free[k] for k in names], axis=1)
        free = np.ones((count, 4), dtype=bool)
        pole = self.poles[self.vrow]
        free[pole, 0] = False
        free[pole, 2] = False
        hu = (cells[:, 1] - cells[:, 0]).astype(np.float64)
        hv = (cells[:, 3] - cells[:, 2]).astype(np.float64)
        m, c = vertex_map(free, data, self.container, self.cu, self.cv, corners, hu, hv, levels)
        if m.shape[1] == 0:
            return
        gram, moment = normal_equations(self.points, self.valid, cells, corners, count, periodic=self.periodic)
        # how far a unit of each unknown moves the surface: 1 for positions, the vertex's smallest
        # neighbouring square for derivatives (its T_u moves the surface by h_u / 3 per unit)
        size_u = np.full(count, np.inf)
        size_v = np.full(count, np.inf)
        for k in range(4):
            np.minimum.at(size_u, corners[:, k], hu)
            np.minimum.at(size_v, corners[:, k], hv)
        scale = np.stack([np.ones(count), size_u, size_v, size_u * size_v], axis=1)
        unknown = np.flatnonzero((free & ~self.derived[:, None]).ravel())
        f = solve(m, c, gram, moment, prior.reshape(-1, 3)[unknown], scale.ravel()[unknown])
        new = (m @ f + c).reshape(count, 4, 3)
        for k, name in enumerate(names):
            self.data[name] = new[:, k].copy()
        normal = np.cross(new[:, 1], new[:, 2])
        length = np.linalg.norm(normal, axis=1, keepdims=True)
        self.data["normal"] = np.where(length > 0, normal / np.where(length > 0, length, 1.0), self.data["normal"])

    # -- errors --------------------------------------------------------------------------------

    def measure(
        self, surface: BezierSurface, dirty: np.ndarray | None, leaf: np.ndarray, pool: ThreadPoolExecutor | None,
        workers: int,
    ) -> None:
        """Upper bounds of the distances of the samples whose candidate patches include a changed leaf.

        ``dirty`` holds the changed leaves (None: all samples). A sample's distance depends on the
        patches within :data:`~lasersurf.fitting.closest.WINDOW` cells of it, so those around a
        changed leaf are measured again too. The bound is the distance to the sample's own patch
        at its own grid parameter (:func:`~lasersurf.fitting.closest.parametric_distance`);
        :meth:`leaf_statistic` and :meth:`exact_max` replace it by the exact distance where
        it decides something.
        """
        rr, cc = self.sample_rows, self.sample_cols
        take: slice | np.ndarray = slice(None)
        if dirty is not None and len(dirty) < surface.patch_count:
            changed = np.zeros(surface.patch_count, dtype=bool)
            changed[dirty] = True
            cells = changed[surface.owner]
            mode = ("nearest", "wrap") if self.periodic else "nearest"
            near = maximum_filter(cells, size=2 * WINDOW + 1, mode=mode)
            r_hi = np.minimum(rr, self.rows - 2)
            r_lo = np.maximum(rr - 1, 0)
            if self.periodic:
                c_hi, c_lo = np.mod(cc, self.ncells), np.mod(cc - 1, self.ncells)
            else:
                c_hi, c_lo = np.minimum(cc, self.ncells - 1), np.maximum(cc - 1, 0)
            hit = near[r_lo, c_lo] | near[r_lo, c_hi] | near[r_hi, c_lo] | near[r_hi, c_hi]
            if not hit.all():
                take = np.flatnonzero(hit)
                if len(take) == 0:
                    return
        points = self.sample_points if isinstance(take, slice) else np.take(self.sample_points, take, axis=0)
        self.error[take] = bound_distances(surface, points, rr[take], cc[take], leaf[take], pool=pool, workers=workers)
        self.exact[take] = False

    def project(self, surface: BezierSurface, take: np.ndarray, pool: ThreadPoolExecutor | None, workers: int) -> None:
        """Exact distances of the samples ``take`` (indices into ``sample_rows``)."""
        closest = measure_distances(
            surface, np.take(self.sample_points, take, axis=0), self.sample_rows[take], self.sample_cols[take], scale=self.scale,
            pool=pool, workers=workers,
        )
        self.error[take] = closest.distance
        self.exact[take] = True

    def sample_leaves(self, surface: BezierSurface) -> np.ndarray:
        """The leaf of each sample: the one owning its half-open cell (the grid's last row and
        column close the cells next to them)."""
        return np.take(surface.owner.ravel(), self.sample_cell)

    def leaf_statistic(
        self, surface: BezierSurface, leaf: np.ndarray, threshold: float, quantile: float,
        pool: ThreadPoolExecutor | None, workers: int,
    ) -> np.ndarray:
        """Per leaf: the maximum (or the quantile statistic) of its samples' errors; NaN when none.

        Errors start as upper bounds (:meth:`measure`): a leaf whose statistic of bounds is within
        ``threshold`` is within it exactly. Elsewhere the samples over the threshold are projected
        exactly, the largest bounds first (for the maximum, one exact sample over the threshold
        rejects the leaf), until every leaf's answer is the one the exact distances give: the
        returned statistic is then over the threshold exactly where the exact one is.
        """
        count = surface.patch_count
        if quantile >= 1.0:
            present = np.bincount(leaf, minlength=count) > 0
        else:
            by_leaf = np.argsort(leaf, kind="stable")
            leaf_sorted = leaf[by_leaf]
            starts = np.flatnonzero(np.r_[True, leaf_sorted[1:] != leaf_sorted[:-1]]) if len(leaf) else np.zeros(0, int)
        per_leaf = 1
        while True:
            err, exact = self.error, self.exact
            if quantile >= 1.0:
                stat = _leaf_max(leaf, err, present)
            else:
                stat = _leaf_quantile(leaf_sorted, starts, err[by_leaf], count, quantile)
            over = stat > threshold
            bounded = ~exact & (err > threshold)
            if quantile >= 1.0:
                settled = np.zeros(surface.patch_count, dtype=bool)
                settled[leaf[exact & (err > threshold)]] = True
                over &= ~settled
            cand = np.flatnonzero(bounded & over[leaf])
            if len(cand) == 0:
                return stat
            if quantile >= 1.0 and per_leaf == 1:
                # the largest bound of each undecided leaf (the first such sample on ties), by leaf:
                # one exact sample over decides it
                top = _leaf_max(leaf[cand], err[cand], np.ones(count, dtype=bool))
                hit = cand[err[cand] == top[leaf[cand]]]
                _, first = np.unique(leaf[hit], return_index=True)
                cand = hit[first]
                per_leaf *= 4
            elif quantile >= 1.0:
                # then the next largest bounds of each leaf still undecided
                order = np.lexsort((-err[cand], leaf[cand]))
                cand = cand[order]
                lc = leaf[cand]
                first = np.flatnonzero(np.r_[True, lc[1:] != lc[:-1]])
                rank = np.arange(len(cand)) - np.repeat(first, np.diff(np.r_[first, len(cand)]))
                cand = cand[rank < per_leaf]
                per_leaf *= 4
            self.project(surface, cand, pool, workers)

    def exact_max(self, surface: BezierSurface, pool: ThreadPoolExecutor | None, workers: int) -> float:
        """The exact maximum distance of the samples: projected in decreasing order of their
        bounds until no bound exceeds the largest exact distance found."""
        batch = 256
        while True:
            err, exact = self.error, self.exact
            found = float(err[exact].max()) if exact.any() else -np.inf
            cand = np.flatnonzero(~exact & (err > found))
            if len(cand) == 0:
                return float(err.max())
            if len(cand) > batch:
                cand = cand[np.argpartition(-err[cand], batch)[:batch]]
            self.project(surface, cand, pool, workers)
            batch *= 4


def _leaf_max(leaf: np.ndarray, err: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Per leaf: the maximum of ``err`` (NaN if one is); NaN where not ``present`` (no sample)."""
    top = np.full(len(present), -np.inf)
    np.maximum.at(top, leaf, err)
    return np.where(present, top, np.nan)


def _leaf_quantile(leaf: np.ndarray, starts: np.ndarray, err: np.ndarray, count: int, quantile: float) -> np.ndarray:
    """Per leaf of ``count``: the quantile statistic of ``err``; NaN when none.

    ``leaf`` and ``err`` are sorted by leaf, ``starts`` the first index of each leaf's run.
    """
    stat = np.full(count, np.nan)
    if len(leaf) == 0:
        return stat
    order = np.lexsort((err, leaf))  # by leaf, then by error
    err_s = err[order]
    counts = np.diff(np.r_[starts, len(leaf)])
    # the order statistic that leaves floor((1 - q) n) samples above it: a square of n
    # samples may have that many outliers (none while n < 1 / (1 - q))
    pick = starts + counts - 1 - np.floor((1.0 - quantile) * counts + 1e-9).astype(np.int64)
    stat[leaf[starts]] = err_s[pick]
    return stat


@dataclass
class _RegionFit:
    """What one region's fit produced (local cells)."""

    cells: np.ndarray
    levels: np.ndarray
    status: np.ndarray
    nets: np.ndarray
    state: _Region
    passes: list[dict[str, Any]] = field(default_factory=list)


def _fit_region(
    grid: Grid, options: FitOptions, scale: float, pool: ThreadPoolExecutor | None, workers: int
) -> _RegionFit:
    state = _Region(grid, options, scale)
    rows, cols = grid.shape
    nu = min(options.initial[0], rows - 1)
    nv = min(options.initial[1], cols if grid.periodic else cols - 1)
    if grid.periodic:
        nv = max(nv, 2)
    rows_i = _initial_lines(rows, nu, periodic=False)
    cols_i = _initial_lines(cols, nv, periodic=grid.periodic)
    rr, cc = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    cells = np.stack([rows_i[rr.ravel()], rows_i[rr.ravel() + 1], cols_i[cc.ravel()], cols_i[cc.ravel() + 1]], axis=1)
    levels = np.zeros(len(cells), dtype=np.int64)
    tested = np.full((len(cells), 4, 4, 3), np.nan)
    valid_count = max(int(state.valid.sum()), 1)
    passes = []
    first = True
    while True:
        t0 = time.perf_counter()
        new_points = state.add_vertices(cells)
        owner = owner_map(cells, grid.shape, grid.periodic)
        corners = state.corners(cells)
        state.update_data(cells, levels, corners, owner)
        if options.stencil == "lsq":
            state.least_squares(cells, levels, corners, owner)
        hu = (cells[:, 1] - cells[:, 0]).astype(np.float64)
        hv = (cells[:, 3] - cells[:, 2]).astype(np.float64)
        d = state.data
        nets = assemble_nets(corners, d["position"], d["tu"], d["tv"], d["twist"], hu, hv)
        surface = with_owner(BezierSurface(nets, cells, levels, grid.shape, grid.periodic, grid.units), owner)
        dirty = None if first else np.flatnonzero(~(nets == tested).all(axis=(1, 2, 3)))
        leaf = state.sample_leaves(surface)
        state.measure(surface, dirty, leaf, pool, workers)
        first = False
        stat = state.leaf_statistic(surface, leaf, options.threshold, options.quantile, pool, workers)
        ok = np.isnan(stat) | (stat <= options.threshold)
        stuck = (hu < 2) | (hv < 2) | (levels >= options.max_depth)
        status = np.where(ok, ACCEPTED, np.where(stuck, FLAGGED, PENDING))
        tested = nets
        max_error = state.exact_max(surface, pool, workers)
        err = state.error
        passes.append({
            "depth": int(levels.max()), "new_points": new_points, "accumulated_points": len(state.vkey),
            "squares": len(cells), "accepted": int((status == ACCEPTED).sum()), "max_error": max_error,
            "sumsq": float(np.sum(err**2)), "count": valid_count, "seconds": time.perf_counter() - t0,
        })  # fmt: skip
        # A failing square cannot improve along an edge pinned to a coarser neighbour's patch
        # (its T-junction vertices follow that patch): split the neighbour too.
        pinned = state.container[corners[status != ACCEPTED].ravel()]
        pinned = np.unique(pinned[pinned >= 0])
        pinned = pinned[(hu[pinned] >= 2) & (hv[pinned] >= 2) & (levels[pinned] < options.max_depth)]
        split = np.union1d(np.flatnonzero(status == PENDING), pinned)
        if len(split) == 0:
            break
        cells, levels, status, tested = _split(cells, levels, status, tested, split)
    return _RegionFit(cells=cells, levels=levels, status=status, nets=nets, state=state, passes=passes)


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


def _check(grid: Grid, options: FitOptions) -> None:
    if not isinstance(grid, Grid):
        raise GridError(f"fit expects a lasersurf.fitting.Grid, got {type(grid).__name__}")
    nu, nv = options.initial
    rows, cols = grid.shape
    col_span = cols if grid.periodic else cols - 1
    if grid.periodic and nv < 2:
        raise FitParameterError(f"initial: a periodic grid needs at least 2 initial squares around, got {nv}")
    if nu > rows - 1 or nv > col_span:
        raise FitParameterError(
            f"initial: {nu} x {nv} squares do not fit a {rows} x {cols} grid (at most {rows - 1} x {col_span})"
        )


def fit(
    grid: Grid,
    options: FitOptions | None = None,
    *,
    progress: Callable[[LevelStats], None] | None = None,
    workers: int = DEFAULT_WORKERS,
    **changes: Any,
) -> FitResult:
    """Fit adaptive G1 bicubic Bezier patches to a grid (the seed paper's method, per region).

    Parameters
    ----------
    grid : Grid
        ``points : (R, C, 3)`` with NaN holes; rows are the paper's u, columns its v.
    options : FitOptions, optional
        Default :class:`FitOptions()`; single fields can be given as keywords
        (``fit(grid, threshold=0.05)``), which replace those of ``options``.
    progress : callable, optional
        Called with each pass's :class:`LevelStats` as it completes.
    workers : int
        Threads sharing the distance computation (default: the machine's cores, at most 4); the
        result does not depend on it.

    Returns
    -------
    FitResult

    Raises
    ------
    GridError
        No region of the grid can be fitted (every sample rejected).
    FitParameterError
        An option out of range.
    """
    options = (options or FitOptions()).replace(**changes) if changes else (options or FitOptions())
    _check(grid, options)
    if not (isinstance(workers, int) and workers >= 1):
        raise FitParameterError(f"workers: expected an integer >= 1, got {workers!r}")
    start = time.perf_counter()
    fits: list[tuple[int, _RegionFit, tuple[int, int]]] = []
    with one_blas_thread(), ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        seg = segment(
            grid, jump=options.jump if options.cuts else np.inf, fold_deg=options.fold_deg if options.cuts else 180.0,
            min_region=options.min_region if options.cuts else 1, pool=pool,
        )
        if seg.regions == 0:
            raise GridError(
                f"no region of the {grid.shape[0]} x {grid.shape[1]} grid can be fitted: all {grid.valid_count} "
                f"samples were rejected (cuts at {seg.cut_edges} edges leave no region of {options.min_region} "
                f"samples and {MIN_SAMPLES} x {MIN_SAMPLES} extent; try a larger --jump or a smaller min_region)"
            )
        scale = grid.extent()
        for k in range(seg.regions):
            sub, offset = _region_grid(grid, seg, k)
            fits.append((k, _fit_region(sub, options, scale, pool, workers), offset))
        surface, leaf_info, vertices = _emit(grid, seg, fits, options)
        seg = seg.with_trimmed(~_touches_own_patch(surface, seg))
        rr, cc = np.nonzero(grid.valid)
        fitted = ~seg.rejected[rr, cc]
        final = final_errors(
            surface, _samples(grid), rr, cc, fitted, options.threshold, scale=scale, pool=pool, workers=workers
        )
    bound, error, exact, converged = (np.full(grid.shape, fill) for fill in (np.nan, np.nan, False, False))
    for out, values in zip((bound, error, exact, converged), final):
        out[rr, cc] = values
    passes = _combine_passes(fits)
    if progress is not None:
        for row in passes:
            progress(row)
    return FitResult(
        surface=surface,
        grid=grid,
        segmentation=seg,
        leaf_cells=leaf_info["cells"],
        leaf_nets=leaf_info["nets"],
        status=leaf_info["status"],
        leaf_levels=leaf_info["levels"],
        leaf_regions=leaf_info["regions"],
        patch_leaf=leaf_info["patch_leaf"],
        vertices=vertices,
        levels=_by_depth(passes),
        passes=passes,
        error_bounds=error,
        exact=exact,
        exact_converged=converged,
        parametric_errors=bound,
        continuity=measure_continuity(surface),
        options=options,
        seconds=time.perf_counter() - start,
        workers=workers,
    )


#: Relative rounding between a sample's bound and its exact distance (the projection recomputes
#: the bound as ``sqrt(2 f)`` of ``f = |r|^2 / 2``, which may differ from it in the last bit).
ROUNDING = 1e-12


def final_errors(
    surface: BezierSurface, points: np.ndarray, rows: np.ndarray, cols: np.ndarray, fitted: np.ndarray,
    threshold: float, *, scale: float, pool: ThreadPoolExecutor | None = None, workers: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The samples' errors for the report: exact wherever they decide its maximum, 99th
    percentile and count over the threshold, an upper bound elsewhere.

    Each sample's bound is its distance at its own grid parameter
    (:func:`~lasersurf.fitting.closest.parametric_distance`). Measured exactly: the samples
    without one (no patch on their cell), those whose bound is over ``threshold`` (any other is
    within it exactly), and, of the ``fitted`` samples, the largest bounds (in batches) until
    every bound left is below the ``m``-th largest exact distance found (``m`` the order
    statistics :func:`numpy.percentile` (linear) at 99 and the maximum read): the samples left
    have smaller exact distances, so those order statistics are the ones of the exact distances
    of all samples.

    Returns
    -------
    bound, error : (N,) float
        The bound (NaN without one); the exact distance where measured, else the bound.
    exact, converged : (N,) bool
        Measured exactly; there, its closest point passed the first-order test.
    """
    n = len(rows)
    bound = np.full(n, np.nan)
    own = surface.owner[own_cells(surface, rows, cols)]
    has = own >= 0
    if has.all():
        bound = bound_distances(surface, points, rows, cols, own, pool=pool, workers=workers)
    else:
        bound[has] = bound_distances(
            surface, np.compress(has, points, axis=0), rows[has], cols[has], own[has], pool=pool, workers=workers
        )
    error = bound.copy()
    exact = np.zeros(n, dtype=bool)
    converged = np.zeros(n, dtype=bool)

    def measure(take: np.ndarray) -> None:
        if len(take) == 0:
            return
        closest = measure_distances(surface, np.take(points, take, axis=0), rows[take], cols[take], scale=scale, pool=pool, workers=workers)
        error[take] = closest.distance
        exact[take] = True
        converged[take] = closest.converged

    measure(np.flatnonzero(~has | (bound * (1.0 + ROUNDING) > threshold)))
    mine = np.flatnonzero(fitted)
    finite = int(np.isfinite(error[mine]).sum())  # a sample without a patch near has none
    if finite == 0:
        return bound, error, exact, converged
    top = min(finite, finite - int(np.floor(0.99 * (finite - 1))) + 1)  # the order statistics the report reads
    # largest bounds first, until every bound left is below the top-th largest exact distance
    # found (a lower bound of the true one): a sample below it cannot be in the top
    level = -np.inf
    batch = 2 * top
    while True:
        rest = mine[~exact[mine]]
        rest = rest[bound[rest] * (1.0 + ROUNDING) >= level]
        if len(rest) == 0:
            break
        if len(rest) > batch:
            rest = rest[np.argpartition(-bound[rest], batch - 1)[:batch]]
            batch *= 2
        measure(rest)
        known = error[mine[exact[mine]]]
        known = known[np.isfinite(known)]
        if len(known) >= top:
            level = np.partition(known, len(known) - top)[len(known) - top]
    return bound, error, exact, converged


def _touches_own_patch(surface: BezierSurface, seg: Segmentation) -> np.ndarray:
    """``(R, C) bool``: samples with an emitted patch of their own region on a cell they are a corner of."""
    rows, cols = seg.labels.shape
    ncells = surface.cell_columns
    region_of_cell = np.where(surface.owner >= 0, surface.regions[np.maximum(surface.owner, 0)], -1)
    out = np.zeros((rows, cols), dtype=bool)
    r = np.arange(rows)[:, None]
    c = np.arange(cols)[None, :]
    for dr in (0, -1):
        for dc in (0, -1):
            rr = r + dr
            cc = np.mod(c + dc, cols) if surface.periodic else c + dc
            ok = (rr >= 0) & (rr < rows - 1) & (cc >= 0) & (cc < ncells)
            cell = region_of_cell[np.clip(rr, 0, rows - 2), np.clip(cc, 0, ncells - 1)]
            out |= ok & (cell == seg.labels) & (seg.labels >= 0)
    return out


def _region_grid(grid: Grid, seg: Segmentation, region: int) -> tuple[Grid, tuple[int, int]]:
    """The region's own grid (its bounding box, other samples NaN) and its offset in the grid.

    On a periodic grid a region spanning every column is periodic itself; one that does not is
    cut open at its widest gap of columns, so it may cross the seam.
    """
    rows, cols = grid.shape
    mine = seg.labels == region
    r_any = np.flatnonzero(mine.any(axis=1))
    c_any = mine.any(axis=0)
    r0, r1 = int(r_any[0]), int(r_any[-1]) + 1
    if grid.periodic and c_any.all():
        c0, width, periodic = 0, cols, True
    elif grid.periodic:
        c0, width = circular_span(c_any)
        periodic = False
    else:
        c_idx = np.flatnonzero(c_any)
        c0, width, periodic = int(c_idx[0]), int(c_idx[-1]) - int(c_idx[0]) + 1, False
    if c0 == 0 and width == cols:
        pts, inside = grid.points[r0:r1], mine[r0:r1]
    else:
        take_c = np.mod(c0 + np.arange(width), cols)
        pts, inside = grid.points[r0:r1][:, take_c], mine[r0:r1][:, take_c]
    pts = np.where(inside[..., None], pts, np.nan)
    return Grid(pts, periodic=periodic, units=grid.units), (r0, c0)


def _emit(
    grid: Grid, seg: Segmentation, fits: list[tuple[int, _RegionFit, tuple[int, int]]], options: FitOptions
) -> tuple[BezierSurface, dict[str, np.ndarray], Vertices]:
    """Trim every region to its coverage, in global cells, orient; gather leaves and vertices."""
    _, cols = grid.shape
    nets, cells, levels, regions, patch_leaf = [], [], [], [], []
    leaf_cells, leaf_nets, leaf_status, leaf_levels, leaf_regions = [], [], [], [], []
    vert: dict[str, list[np.ndarray]] = {k: [] for k in ("rows", "cols", "region", "derived", *_DATA)}
    base = 0
    coverages = [bridged_coverage(seg.cell_region, seg.cell_cut, k, options.bridge, periodic=grid.periodic) for k, _, _ in fits]
    suspects = [suspect_cells(seg, k) for k, _, _ in fits]
    data: tuple[np.ndarray, np.ndarray] = (np.empty((0, 3)), np.empty((0, 3), dtype=np.int64))
    tolerance = 0.0
    if any((coverage & suspect).any() for coverage, suspect in zip(coverages, suspects)):
        # the data's triangles only where some cell is to be looked at (a whole sheet has none)
        data = data_triangles(grid, seg)
        # straying: farther from the data's triangles than drift thresholds, and than a sample
        # spacing (the triangles are chords: a true surface may bulge off them by a fraction of one)
        v, t = data
        spacing = float(np.median(np.linalg.norm(v[t[:, 1]] - v[t[:, 0]], axis=1))) if len(t) else 0.0
        tolerance = max(options.drift * options.threshold, spacing)
    for (k, rf, (r0, c0)), coverage, suspect in zip(fits, coverages, suspects):
        g = rf.cells.copy()
        g[:, :2] += r0
        g[:, 2:] += c0
        if grid.periodic:
            wrap = np.floor_divide(g[:, 2], cols) * cols
            g[:, 2] -= wrap
            g[:, 3] -= wrap
        whole = BezierSurface(rf.nets, g, rf.levels, grid.shape, grid.periodic, grid.units)
        coverage &= ~stray_cells(whole, coverage, *data, tolerance, suspect)
        piece = trim(rf.nets, g, coverage, periodic=grid.periodic)
        nets.append(piece.nets)
        cells.append(piece.cells)
        levels.append(rf.levels[piece.leaf])
        regions.append(np.full(len(piece.leaf), k))
        patch_leaf.append(piece.leaf + base)
        leaf_cells.append(g)
        leaf_nets.append(rf.nets)
        leaf_status.append(rf.status)
        leaf_levels.append(rf.levels)
        leaf_regions.append(np.full(len(g), k))
        base += len(g)
        st = rf.state
        vert["rows"].append(st.vrow + r0)
        vc = st.vcol + c0
        vert["cols"].append(np.mod(vc, cols) if grid.periodic else vc)
        vert["region"].append(np.full(len(st.vrow), k))
        vert["derived"].append(st.derived)
        for name in _DATA:
            vert[name].append(st.data[name])
    surface = BezierSurface(
        np.concatenate(nets), np.concatenate(cells), np.concatenate(levels), grid.shape, grid.periodic, grid.units,
        regions=np.concatenate(regions),
    )
    surface = orient(surface, grid)
    info = {
        "cells": np.concatenate(leaf_cells), "nets": np.concatenate(leaf_nets), "status": np.concatenate(leaf_status),
        "levels": np.concatenate(leaf_levels), "regions": np.concatenate(leaf_regions),
        "patch_leaf": np.concatenate(patch_leaf),
    }  # fmt: skip
    vertices = Vertices(**{name: np.concatenate(parts) for name, parts in vert.items()})
    return surface, info, vertices


_DATA = ("position", "normal", "tu", "tv", "twist")


def orient(surface: BezierSurface, grid: Grid) -> BezierSurface:
    """The surface with its ``orientation`` set so that its normals point out of the object.

    When the grid knows where each column was seen from (``viewpoints``), out is, for each region,
    the side facing the sensor: the flux of ``viewpoint - p`` through the region's patches is
    positive. A turntable scan of an object that is not star-shaped has regions seen the other
    way round in grid parameters (the inner side of a leg, the far wall behind a rim), so each
    region gets its own. Without viewpoints (a range image file), out is, for the whole surface,
    the side that makes the flux of ``p - c`` positive, ``c`` the centroid of the samples: for a
    closed surface that flux is three times the enclosed volume (the divergence theorem),
    whatever the shape; a tube open at both ends or a range image's sheet seen from its scanner
    (bulging towards it) keeps its sign. Fluxes are integrated with 3 x 3 Gauss points per patch
    on ``X_col x X_row``.
    """
    count = surface.patch_count
    if count == 0:
        return surface
    g = np.array([0.5 - np.sqrt(0.15), 0.5, 0.5 + np.sqrt(0.15)])
    w = np.array([5.0, 8.0, 5.0]) / 18.0
    gu, gv = np.meshgrid(g, g, indexing="ij")
    gw = np.tile(np.outer(w, w).ravel(), count)
    p = np.repeat(np.arange(count), 9)
    q, qu, qv = surface.evaluate(p, np.tile(gu.ravel(), count), np.tile(gv.ravel(), count), order=1)
    normal = np.cross(qv, qu) * gw[:, None]
    if grid.viewpoints is not None:
        r0, r1, c0, c1 = surface.cells[p].T
        col = np.mod(np.rint(c0 + np.tile(gv.ravel(), count) * (c1 - c0)).astype(np.int64), grid.shape[1])
        flux = np.einsum("nk,nk->n", normal, grid.viewpoints[col] - q)
        per_region = np.bincount(surface.regions[p], weights=flux, minlength=int(surface.regions.max()) + 1)
        orientation = np.where(per_region[surface.regions] >= 0, 1, -1)
    else:
        centre = grid.points[grid.valid].mean(axis=0)
        flux = float(np.einsum("nk,nk->n", normal, q - centre).sum())
        orientation = np.full(count, 1 if flux >= 0 else -1)
    return BezierSurface(
        surface.control_nets, surface.cells, surface.levels, surface.grid_shape, surface.periodic, surface.units,
        regions=surface.regions, orientation=orientation,
    )


def _combine_passes(fits: list[tuple[int, _RegionFit, tuple[int, int]]]) -> list[LevelStats]:
    """Per pass, all regions together (a region that has finished keeps its last state)."""
    count = max(len(rf.passes) for _, rf, _ in fits)
    out = []
    for p in range(count):
        rows = [rf.passes[min(p, len(rf.passes) - 1)] for _, rf, _ in fits]
        fresh = [rf.passes[p] for _, rf, _ in fits if p < len(rf.passes)]
        sumsq = sum(r["sumsq"] for r in rows)
        n = sum(r["count"] for r in rows)
        out.append(LevelStats(
            level=p, depth=max(r["depth"] for r in rows), new_points=sum(r["new_points"] for r in fresh),
            accumulated_points=sum(r["accumulated_points"] for r in rows), squares=sum(r["squares"] for r in rows),
            accepted=sum(r["accepted"] for r in rows), max_error=max(r["max_error"] for r in rows),
            rms_bound=float(np.sqrt(sumsq / max(n, 1))), seconds=sum(r["seconds"] for r in fresh),
        ))  # fmt: skip
    return out


def _by_depth(passes: list[LevelStats]) -> list[LevelStats]:
    """The paper's Table I: one row per subdivision depth (the last pass at that depth)."""
    out: list[LevelStats] = []
    for row in passes:
        if out and out[-1].depth == row.depth:
            prev = out[-1]
            out[-1] = LevelStats(**{
                **asdict(row), "level": row.depth, "new_points": prev.new_points + row.new_points,
                "seconds": prev.seconds + row.seconds,
            })  # fmt: skip
        else:
            out.append(LevelStats(**{**asdict(row), "level": row.depth}))
    return out
