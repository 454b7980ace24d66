"""Exact closest-point distance of samples to a patch surface.

The distance of a sample ``x`` to the surface is ``min |Q(u, v) - x|`` over its own patch and the
patches around it: every patch owning one of the grid cells in a window of :data:`WINDOW` cells
on each side of the sample, so across patch edges, T-junctions, the periodic wrap and cuts
between regions. On each candidate patch the minimum over ``[0, 1]^2`` is found by projected
Newton iterations with an Armijo line search (on ``f = |Q - x|^2 / 2``, Gauss-Newton's matrix
where the Hessian is not positive definite; a variable on a bound whose gradient points out of
the box is held there), from the sample's own grid parameter and from the point of a small lattice of the patch nearest
to it (on neighbours always; on the own patch where that lattice point is nearer than the
minimum found, or the first solution lies on the patch's border or did not converge). A candidate
is skipped only when a lower bound of its distance (to the axis-aligned box
of its control net, which holds the patch by the convex hull property) is no better than the
best distance found. Each solution is checked for the first-order (KKT) conditions: ``r = Q - x``
orthogonal to every free tangent to within :data:`KKT_COS` (relative), the gradient pointing out
of the box on the bounds, or Newton's quadratic model promising less than :data:`GAIN_TOL` of the
distance (all the rounding of the evaluation leaves to gain); a sample whose best solution meets
none of these is counted as not converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasersurf.fitting.surface import CHUNK, BezierSurface, bernstein, evaluate_nets

#: Cells on each side of a sample whose patches are candidates for its closest point.
WINDOW = 2
#: Points per side of the lattice whose nearest point seeds a second search on a patch.
SEED_LATTICE = 8
#: A sample farther from the surface than this fraction of its patch's size is searched again
#: from a :data:`FINE_LATTICE` lattice.
FAR_FRACTION = 0.125
FINE_LATTICE = 24
#: First-order test: ``|r . Q_u| <= KKT_COS |r| |Q_u|`` for a free direction (the distance is
#: then within about ``KKT_COS^2 / 2 = 5e-9`` of its minimum, relatively).
KKT_COS = 1e-4
#: Relative movement on the surface (of the patch size) below which the iteration stops.
STEP_TOL = 1e-12
#: A sample closer than this (relative to the surface's scale) is on it: rounding decides the rest.
ON_SURFACE = 1e-11
#: Converged when Newton's model promises less than this fraction of the distance.
GAIN_TOL = 1e-12
MAX_ITERATIONS = 50
ARMIJO = 1e-4
MAX_HALVINGS = 40


@dataclass(frozen=True, eq=False)
class Closest:
    """Closest points of samples on a surface.

    Attributes
    ----------
    distance : (N,) float
        ``|Q - x|`` at the closest point, the units of the surface.
    patch : (N,) int
        Patch holding the closest point (-1 when no patch is near the sample).
    u, v : (N,) float
        Local parameters of the closest point on that patch.
    converged : (N,) bool
        The closest point passed the first-order test.
    parametric : (N,) float
        Distance to the point of the sample's own patch at its own grid parameter (NaN where
        its cell has no patch): an upper bound of ``distance``.
    """

    distance: np.ndarray
    patch: np.ndarray
    u: np.ndarray
    v: np.ndarray
    converged: np.ndarray
    parametric: np.ndarray


def project(
    nets: np.ndarray, patch: np.ndarray, targets: np.ndarray, u: np.ndarray, v: np.ndarray, *, scale: float,
    seed: list[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest point of each target on one patch each, from a seed, by projected Newton.

    Parameters
    ----------
    nets : (P, 4, 4, 3) float
    patch : (N,) int
        Patch of each target.
    targets : (N, 3) float
    u, v : (N,) float
        Seeds in ``[0, 1]``.
    scale : float
        Length scale of the surface, for the tolerances (:data:`STEP_TOL`, :data:`ON_SURFACE`).
    seed : list of (N, 3) float, optional
        ``Q, Q_u, Q_v, Q_uu, Q_uv, Q_vv`` at the seeds when already known.

    Returns
    -------
    u, v : (N,) float
        Local minimisers of ``|Q(u, v) - x|`` over ``[0, 1]^2``.
    distance : (N,) float
    converged : (N,) bool
        The first-order conditions hold there (see the module docstring).
    initial : (N,) float
        Distance at the seed.
    """
    n = len(patch)
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0).copy()
    v = np.clip(np.asarray(v, dtype=np.float64), 0.0, 1.0).copy()
    dist = np.empty(n)
    initial = np.empty(n)
    converged = np.zeros(n, dtype=bool)
    for start in range(0, n, CHUNK):
        sl = slice(start, start + CHUNK)
        ev = None if seed is None else [e[sl] for e in seed]
        uu, vv, dd, cc, d0 = _project_chunk(nets, patch[sl], targets[sl], u[sl], v[sl], scale, ev)
        u[sl], v[sl], dist[sl], converged[sl], initial[sl] = uu, vv, dd, cc, d0
    return u, v, dist, converged, initial


def _first_order(
    r: np.ndarray, qu: np.ndarray, qv: np.ndarray, u: np.ndarray, v: np.ndarray, rn: np.ndarray, on_surface: float
) -> tuple[np.ndarray, ...]:
    """Gradient, free variables and the first-order (KKT) test at points with ``Q_u, Q_v`` known."""
    gu = np.einsum("nk,nk->n", r, qu)
    gv = np.einsum("nk,nk->n", r, qv)
    free_u = ~(((u <= 0.0) & (gu > 0.0)) | ((u >= 1.0) & (gu < 0.0)))
    free_v = ~(((v <= 0.0) & (gv > 0.0)) | ((v >= 1.0) & (gv < 0.0)))
    nu2 = np.einsum("nk,nk->n", qu, qu)
    nv2 = np.einsum("nk,nk->n", qv, qv)
    ok_u = ~free_u | (np.abs(gu) <= KKT_COS * rn * np.sqrt(nu2))
    ok_v = ~free_v | (np.abs(gv) <= KKT_COS * rn * np.sqrt(nv2))
    # on the surface to within rounding: the direction of r is noise
    stationary = (ok_u & ok_v) | (rn <= on_surface)
    return gu, gv, free_u, free_v, nu2, nv2, stationary


def _project_chunk(
    nets: np.ndarray, patch: np.ndarray, x: np.ndarray, u: np.ndarray, v: np.ndarray, scale: float,
    ev: list[np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = len(x)
    on_surface = ON_SURFACE * scale
    step_tol = STEP_TOL * scale
    kkt = np.zeros(n, dtype=bool)
    active = np.arange(n)
    if ev is None:
        ev = evaluate_nets(np.take(nets, patch, axis=0), u, v, order=2)
    r = ev[0] - x
    dist = np.sqrt(np.einsum("nk,nk->n", r, r))
    initial = dist.copy()
    for _ in range(MAX_ITERATIONS):
        q, qu, qv, quu, quv, qvv = ev
        rn = dist[active]
        ua, va = u[active], v[active]
        gu, gv, free_u, free_v, nu2, nv2, stationary = _first_order(r, qu, qv, ua, va, rn, on_surface)
        # Newton's matrix, or Gauss-Newton's (positive semi-definite) where it is not positive definite
        guv = np.einsum("nk,nk->n", qu, qv)
        a = nu2 + np.einsum("nk,nk->n", r, quu)
        b = guv + np.einsum("nk,nk->n", r, quv)
        c = nv2 + np.einsum("nk,nk->n", r, qvv)
        newton = (a > 0) & (c > 0) & (a * c - b * b > 1e-12 * a * c)
        ridge = 1e-12 * (nu2 + nv2) + 1e-300
        a = np.where(newton, a, nu2 + ridge)
        b = np.where(newton, b, guv)
        c = np.where(newton, c, nv2 + ridge)
        both = free_u & free_v
        det = np.where(both, a * c - b * b, 1.0)
        du = np.where(both, (-c * gu + b * gv) / det, np.where(free_u, -gu / a, 0.0))
        dv = np.where(both, (-a * gv + b * gu) / det, np.where(free_v, -gv / c, 0.0))
        # Newton's model predicts how much closer the next step gets: when that is below the
        # rounding of the distance itself (or the step does not move the point), it has converged
        gain = -0.5 * (gu * du + gv * dv) / np.maximum(rn, 1e-300)
        move = np.sqrt(np.maximum(du * du * nu2 + dv * dv * nv2 + 2 * du * dv * guv, 0.0))
        done = stationary | (newton & ((gain <= GAIN_TOL * rn + on_surface) | (move <= step_tol)))
        kkt[active] = done
        keep = np.flatnonzero(~done)
        if len(keep) == 0:
            break
        # Armijo backtracking along the projected step, with first derivatives at the trial
        # points: where the first-order test passes there, no second derivatives are needed
        idx = active[keep]
        base_u, base_v, du, dv = ua[keep], va[keep], du[keep], dv[keep]
        fk, guk, gvk = 0.5 * rn[keep] ** 2, gu[keep], gv[keep]
        accepted = np.zeros(len(idx), dtype=bool)
        stat1 = np.zeros(len(idx), dtype=bool)
        pending = np.arange(len(idx))
        alpha = 1.0
        for _ in range(MAX_HALVINGS):
            tu = np.clip(base_u[pending] + alpha * du[pending], 0.0, 1.0)
            tv = np.clip(base_v[pending] + alpha * dv[pending], 0.0, 1.0)
            at = idx[pending]
            q1, qu1, qv1 = evaluate_nets(np.take(nets, patch[at], axis=0), tu, tv, order=1)
            rt = q1 - np.take(x, at, axis=0)
            ft = 0.5 * np.einsum("nk,nk->n", rt, rt)
            slope = guk[pending] * (tu - base_u[pending]) + gvk[pending] * (tv - base_v[pending])
            good = ft <= fk[pending] + ARMIJO * np.minimum(slope, 0.0)
            hit = pending[good]
            u[idx[hit]], v[idx[hit]] = tu[good], tv[good]
            dist[idx[hit]] = np.sqrt(2.0 * ft[good])
            *_, ok = _first_order(
                np.compress(good, rt, axis=0), np.compress(good, qu1, axis=0), np.compress(good, qv1, axis=0),
                tu[good], tv[good], dist[idx[hit]], on_surface,
            )
            stat1[hit] = ok
            accepted[hit] = True
            pending = pending[~good]
            if len(pending) == 0:
                break
            alpha *= 0.5
        # no decrease along the step even when tiny: numerically at the minimum
        kkt[idx[accepted]] = stat1[accepted]
        active = idx[accepted & ~stat1]
        if len(active) == 0:
            break
        ev = evaluate_nets(np.take(nets, patch[active], axis=0), u[active], v[active], order=2)
        r = ev[0] - np.take(x, active, axis=0)
    return u, v, dist, kkt, initial


def lattice_seeds(
    nets: np.ndarray, patch: np.ndarray, targets: np.ndarray, *, size: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The point of a ``size`` x ``size`` lattice (default :data:`SEED_LATTICE`) of each target's
    patch nearest to it: its parameters and its distance (a start in the basin of the patch's
    global minimum, and an upper bound of it).

    Each patch's lattice is evaluated once. The targets of a patch are compared with its lattice
    in one product of matrices, ``|L - x|^2 = |L|^2 - 2 L . x + |x|^2`` in the frame of the
    patch's first lattice point (the patches of similar target counts batched together); the
    distance returned is ``|L - x|`` of the point chosen.
    """
    size = size or SEED_LATTICE
    t = np.linspace(0.0, 1.0, size)
    basis = bernstein(t)[0]  # (L, 4)
    used, inverse, counts = np.unique(patch, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    lattice = np.einsum("ia,nabk,jb->nijk", basis, nets[used], basis, optimize=True).reshape(len(used), -1, 3)
    origin = lattice[:, 0]
    local = lattice - origin[:, None, :]
    lengths = np.einsum("npk,npk->np", local, local)
    across = np.ascontiguousarray(-2.0 * local.transpose(0, 2, 1))  # (U, 3, L)
    nearest = np.empty(len(patch), dtype=np.int64)
    order = np.argsort(inverse, kind="stable")  # targets by patch
    first = np.cumsum(counts) - counts
    bucket = np.ceil(np.log2(counts)).astype(np.int64)  # patches of up to 2^b targets together
    for b in np.unique(bucket):
        group = np.flatnonzero(bucket == b)
        width = int(counts[group].max())
        step = max(1, CHUNK * 16 // (width * size**2))
        for start in range(0, len(group), step):
            ps = group[start:start + step]
            owner, offset = ragged(counts[ps])
            which = order[first[ps][owner] + offset]  # (n,) targets of these patches, by patch
            x = np.zeros((len(ps), width, 3))
            x[owner, offset] = np.take(targets, which, axis=0) - np.take(origin, ps[owner], axis=0)
            score = np.matmul(x, across[ps])  # (p, width, L): |L - x|^2 - |x|^2
            score += lengths[ps][:, None, :]
            nearest[which] = np.argmin(score, axis=2)[owner, offset]
    d = lattice[inverse, nearest] - targets
    return t[nearest // size], t[nearest % size], np.sqrt(np.einsum("nk,nk->n", d, d))


def ragged(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Owner index and offset within its owner, for ``counts[i]`` consecutive items per owner."""
    owner = np.repeat(np.arange(len(counts)), counts)
    offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return owner, offset


def _candidates(surface: BezierSurface, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """``(N, K) int``: distinct patches owning the cells within ``window`` of each sample (-1 pads)."""
    nrows, ncols = surface.grid_shape
    owner = surface.owner
    ncells = owner.shape[1]
    d = np.arange(-window, window)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    rr = np.clip(rows[:, None] + dr.ravel()[None, :], 0, nrows - 2)
    cc = cols[:, None] + dc.ravel()[None, :]
    if surface.periodic:
        cc = np.mod(cc, ncols)
    else:
        cc = np.clip(cc, 0, ncells - 1)
    cand = np.sort(owner[rr, cc], axis=1)
    dup = np.zeros_like(cand, dtype=bool)
    dup[:, 1:] = cand[:, 1:] == cand[:, :-1]
    cand[dup] = -1
    return cand


def _near_border(surface: BezierSurface, own: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """Indices of the samples within ``window`` cells of their own patch's border, or with no patch."""
    ncols = surface.grid_shape[1]
    safe = np.maximum(own, 0)
    r0, r1, c0, c1 = np.take(surface.cells, safe, axis=0).T
    t = cols
    if surface.periodic:
        t = c0 + np.mod(cols - c0, ncols)
    inner = (rows - r0 >= window) & (r1 - rows >= window) & (t - c0 >= window) & (c1 - t >= window)
    return np.flatnonzero((own < 0) | ~inner)


def tensor_seeds(
    surface: BezierSurface, patch: np.ndarray, rows: np.ndarray, cols: np.ndarray, *, order: int = 2
) -> list[np.ndarray]:
    """``Q, Q_u, Q_v, Q_uu, Q_uv, Q_vv`` of each sample's patch at its own grid parameter.

    Samples sit on their patch's lattice of grid indices, so the patches of one shape are
    evaluated together on their whole tensor grid of parameters (two products of small dense
    matrices), then the samples' points are picked out; where a patch has few samples for its
    lattice, their points alone are evaluated.

    Parameters
    ----------
    patch : (N,) int
        Each sample's own patch (>= 0).
    rows, cols : (N,) int
        Its grid index, inside that patch's cell.
    order : int
        0: ``Q`` only; 1: also ``Q_u, Q_v``; 2: all six.

    Returns
    -------
    list of (N, 3) float
    """
    ncols = surface.grid_shape[1]
    r0, r1, c0, c1 = np.take(surface.cells, patch, axis=0).T
    i = rows - r0
    j = np.mod(cols - c0, ncols) if surface.periodic else cols - c0
    pairs = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))[: (1, 3, 6)[order]]
    out = [np.empty((len(patch), 3)) for _ in pairs]
    # group the patches (not the samples) by shape
    counts = np.bincount(patch, minlength=surface.patch_count)
    present = np.flatnonzero(counts)
    pr0, pr1, pc0, pc1 = surface.cells[present].T
    shapes, patch_group = np.unique(np.stack([pr1 - pr0, pc1 - pc0], axis=1), axis=0, return_inverse=True)
    patch_group = patch_group.ravel()
    slot = np.zeros(surface.patch_count, dtype=np.int64)
    # a patch with few of its lattice's points wanted has those alone evaluated (decided per
    # patch, so a sample's values do not depend on the other samples of the call)
    few = np.zeros(surface.patch_count, dtype=bool)
    few[present] = 4 * counts[present] < (pr1 - pr0 + 1) * (pc1 - pc0 + 1)
    alone = few[patch]
    if alone.any():
        sel = np.flatnonzero(alone)
        ev = surface.evaluate(patch[sel], i[sel] / (r1 - r0)[sel], j[sel] / (c1 - c0)[sel], order=order)
        for k in range(len(pairs)):
            out[k][sel] = ev[k]
    # the lattices of all patches of a shape in one (J, I, patch) block each, the blocks end to
    # end: one take per derivative picks every sample's point
    lattice = ~few[present]
    size = (pr1 - pr0 + 1) * (pc1 - pc0 + 1)
    total = int(size[lattice].sum())
    blocks = np.empty((len(pairs), total, 3))
    # a sample's row in the blocks: its patch's block start + slot, then (j, i) strided by the
    # block's patch count
    stride = np.zeros(surface.patch_count, dtype=np.int64)
    width = np.zeros(surface.patch_count, dtype=np.int64)
    start = 0
    for g, (h_u, h_v) in enumerate(shapes):
        used = present[(patch_group == g) & lattice]
        if len(used) == 0:
            continue
        p = len(used)
        slot[used] = start + np.arange(p)
        stride[used] = p
        width[used] = h_u + 1
        bu = bernstein(np.arange(h_u + 1) / h_u, order)
        bv = bernstein(np.arange(h_v + 1) / h_v, order)
        nets = surface.control_nets[used].transpose(1, 0, 2, 3).reshape(4, -1)  # (a, p * b * k)
        # contract u (a) then v (b), each as one product of matrices: (b, I * p * k) then (J, I * p * k)
        rows_u = [(b @ nets).reshape(h_u + 1, p, 4, 3).transpose(2, 0, 1, 3).reshape(4, -1) for b in bu]
        stop = start + p * (h_u + 1) * (h_v + 1)
        for k, (du, dv) in enumerate(pairs):
            np.matmul(bv[dv], rows_u[du], out=blocks[k, start:stop].reshape(h_v + 1, -1))
        start = stop
    if total and not alone.any():
        where = slot[patch] + (j * width[patch] + i) * stride[patch]
        out = [np.take(blocks[k], where, axis=0) for k in range(len(pairs))]
    elif total:
        rest = np.flatnonzero(~alone)
        pr = patch[rest]
        where = slot[pr] + (j[rest] * width[pr] + i[rest]) * stride[pr]
        for k in range(len(pairs)):
            out[k][rest] = np.take(blocks[k], where, axis=0)
    return out


def parametric_distance(
    surface: BezierSurface, targets: np.ndarray, rows: np.ndarray, cols: np.ndarray, *, patch: np.ndarray | None = None
) -> np.ndarray:
    """``|Q(u_i, v_i) - x_i|`` on each sample's own patch at its own grid parameter.

    Any point of the surface is at least as far from a sample as its closest point, so this is
    an upper bound of the exact distance (:func:`surface_distance`), and its ``parametric``
    value. Every sample's cell must have a patch.

    Parameters
    ----------
    targets : (N, 3) float
    rows, cols : (N,) int
        Grid index of each sample.
    patch : (N,) int, optional
        Each sample's own patch (the owner of its cell, :func:`own_cells`) when already known.

    Returns
    -------
    (N,) float
    """
    if patch is None:
        r, c = own_cells(surface, rows, cols)
        patch = surface.owner[r, c]
    (q,) = tensor_seeds(surface, patch, rows, cols, order=0)
    d = q - targets
    return np.sqrt(np.einsum("nk,nk->n", d, d))  # as the projection's own start: bit for bit


def own_cells(surface: BezierSurface, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The half-open cell of each sample: ``(row, col)`` with the grid's last row/column closing it."""
    nrows, ncols = surface.grid_shape
    ncells = surface.owner.shape[1]
    r = np.minimum(rows, nrows - 2)
    c = np.mod(cols, ncols) if surface.periodic else np.minimum(cols, ncells - 1)
    return r, c


def local_parameters(surface: BezierSurface, patch: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local ``(u, v)`` of grid points on given patches, clamped into ``[0, 1]^2``."""
    ncols = surface.grid_shape[1]
    r0, r1, c0, c1 = np.take(surface.cells, patch, axis=0).T
    t = np.asarray(cols, dtype=np.float64)
    if surface.periodic:
        t = c0 + np.mod(t - c0, ncols)
        # a point just left of a wrapping cell's start is at its far end
        t = np.where(t > c1 + 0.5 * (ncols - (c1 - c0)), t - ncols, t)
    u = np.clip((rows - r0) / (r1 - r0), 0.0, 1.0)
    v = np.clip((t - c0) / (c1 - c0), 0.0, 1.0)
    return u, v


def surface_distance(
    surface: BezierSurface,
    targets: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    *,
    window: int = WINDOW,
    scale: float | None = None,
) -> Closest:
    """Exact distance of samples to the surface: their own patch and the patches around them.

    Parameters
    ----------
    surface : BezierSurface
        May cover only part of the grid (trimmed): cells without a patch are skipped.
    targets : (N, 3) float
        The samples, in the surface's units.
    rows, cols : (N,) int
        Grid index of each sample.
    window : int
        Cells on each side of the sample whose patches are candidates.
    scale : float, optional
        Length scale for the stopping tolerance; default the control nets' bounding-box diagonal.

    Returns
    -------
    Closest
    """
    targets = np.asarray(targets, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    n = len(targets)
    nets = surface.control_nets
    if scale is None:
        flat = nets.reshape(-1, 3)
        scale = float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))) if len(flat) else 1.0
    best = np.full(n, np.inf)
    best_patch = np.full(n, -1, dtype=np.int64)
    best_u = np.zeros(n)
    best_v = np.zeros(n)
    best_ok = np.zeros(n, dtype=bool)
    parametric = np.full(n, np.nan)
    if n == 0 or surface.patch_count == 0:
        return Closest(best, best_patch, best_u, best_v, best_ok, parametric)

    def consider(
        sample: np.ndarray, patch: np.ndarray, u0: np.ndarray, v0: np.ndarray, seed: list[np.ndarray] | None = None
    ) -> tuple[np.ndarray, ...]:
        u, v, d, ok, d0 = project(nets, patch, np.take(targets, sample, axis=0), u0, v0, scale=scale, seed=seed)
        # several pairs per sample: keep the smallest distance of each sample
        before = best[sample]
        np.minimum.at(best, sample, d)
        win = (d == best[sample]) & (d < before)
        s = sample[win]
        best_patch[s], best_u[s], best_v[s], best_ok[s] = patch[win], u[win], v[win], ok[win]
        return d0, u, v, ok

    # 1. the sample's own patch, from its own grid parameter
    r, c = own_cells(surface, rows, cols)
    own = surface.owner[r, c]
    has = np.flatnonzero(own >= 0)
    own_edge = np.zeros(n, dtype=bool)  # the own patch's solution on its border, or unconverged
    if len(has):
        u0, v0 = local_parameters(surface, own[has], rows[has], cols[has])
        seed = tensor_seeds(surface, own[has], rows[has], cols[has])
        parametric[has], ou, ov, ook = consider(has, own[has], u0, v0, seed)
        own_edge[has] = (ou <= 0.0) | (ou >= 1.0) | (ov <= 0.0) | (ov >= 1.0) | ~ook
    # 2. every other candidate that could be closer. Only samples within `window` cells of their
    #    own patch's border (or without one) have other patches in their window; a candidate is
    #    skipped when the box of its control net (in the patch's own frame) is farther away than
    #    the best distance found: the patch lies in that box (convex hull property)
    border = _near_border(surface, own, rows, cols, window)
    cand = _candidates(surface, rows[border], cols[border], window)
    cand = np.where(cand == own[border, None], -1, cand)
    sample, slot = np.nonzero(cand >= 0)
    patch = cand[sample, slot]
    sample = border[sample]
    near = surface.box_distance(patch, np.take(targets, sample, axis=0)) < best[sample]
    sample, patch = sample[near], patch[near]
    if len(sample):
        u0, v0 = local_parameters(surface, patch, rows[sample], cols[sample])
        consider(sample, patch, u0, v0)
        u0, v0, _ = lattice_seeds(nets, patch, np.take(targets, sample, axis=0))
        consider(sample, patch, u0, v0)
    # 3. the own patch again from its lattice point nearest to the sample, wherever that point is
    #    nearer than the minimum found (another basin: a patch curved enough to hold two minima)
    #    or the first solution lies on the patch's border or did not converge
    if len(has):
        lu, lv, ld = lattice_seeds(nets, own[has], np.take(targets, has, axis=0))
        again = (ld < best[has]) | own_edge[has]
        if again.any():
            consider(has[again], own[has][again], lu[again], lv[again])
        # a sample far from the surface for the size of its patch can have a minimum in a basin
        # narrower than that lattice: a finer one
        corners = nets[:, [0, 0, 3, 3], [0, 3, 0, 3]]  # (P, 4, 3)
        size = np.maximum(np.linalg.norm(corners[:, 3] - corners[:, 0], axis=1),
                          np.linalg.norm(corners[:, 2] - corners[:, 1], axis=1))  # the patch's diagonal
        far = has[best[has] > FAR_FRACTION * size[own[has]]]
        if len(far):
            lu, lv, ld = lattice_seeds(nets, own[far], np.take(targets, far, axis=0), size=FINE_LATTICE)
            finer = ld < best[far]
            if finer.any():
                consider(far[finer], own[far][finer], lu[finer], lv[finer])
    return Closest(best, best_patch, best_u, best_v, best_ok, parametric)
