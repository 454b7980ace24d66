"""Closest-point projection of data samples on their Bezier patches (Newton / Gauss-Newton)."""

from __future__ import annotations

import numpy as np

from lasersurf.fitting.surface import CHUNK, bernstein, evaluate_nets

RELATIVE_TOL = 1e-3


def block_evaluation(nets: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """Evaluate patches on a tensor grid of parameters, with derivatives up to order 2.

    Parameters
    ----------
    nets : (P, 4, 4, 3) float
    u : (I,) float
    v : (J,) float

    Returns
    -------
    list of (P, I, J, 3) float
        ``Q, Q_u, Q_v, Q_uu, Q_uv, Q_vv``.
    """
    bu = bernstein(u, 2)
    bv = bernstein(v, 2)
    rows = [np.einsum("ia,pabk->pibk", b, nets, optimize=True) for b in bu]
    pairs = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
    return [np.einsum("jb,pibk->pijk", bv[j], rows[i], optimize=True) for i, j in pairs]


def closest_points(
    nets: np.ndarray,
    patch: np.ndarray,
    targets: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    *,
    seed: list[np.ndarray] | None = None,
    iterations: int = 8,
    tol: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each target to its patch: parametric and closest-point.

    Newton iterations on ``(Q - x) . Q_u = (Q - x) . Q_v = 0`` seeded at the sample's grid
    parameter, clamped to the patch, with the Jacobian and Hessian frozen at the seed (the chord
    method: each further step costs one position evaluation); where the Hessian is not positive
    definite it is the Gauss-Newton matrix. A sample stops when its next step would move the
    surface point by less than ``tol`` or than 1e-3 of its distance. The best distance seen is
    kept, so the result never exceeds the parametric distance.

    Parameters
    ----------
    nets : (P, 4, 4, 3) float
        Control nets.
    patch : (N,) int
        Patch of each target.
    targets : (N, 3) float
        Data samples.
    u, v : (N,) float
        Seed parameters (the sample's position in its grid cell).
    seed : list of (N, 3) float, optional
        ``Q, Q_u, Q_v, Q_uu, Q_uv, Q_vv`` at the seed, when already known
        (:func:`block_evaluation`).
    iterations : int
        Maximum steps.
    tol : float
        Convergence tolerance on the surface point (units of the targets).

    Returns
    -------
    parametric : (N,) float
        ``|Q(u0, v0) - x|``.
    closest : (N,) float
        ``min |Q(u, v) - x|`` over the iterations.
    """
    if seed is None:
        seed = _evaluate(nets, patch, u, v)
    q, qu, qv, quu, quv, qvv = seed
    r = q - targets
    parametric = _norm(r)
    closest = parametric.copy()
    a, b, c = _hessian(r, qu, qv, quu, quv, qvv)
    det = a * c - b * b
    ok = det > 1e-30 * np.maximum(a * c, 1e-300)
    active = np.flatnonzero(ok)
    a, b, c, det = (x[active, None] for x in (a, b, c, det))
    qu, qv, r = qu[active], qv[active], r[active]
    # frozen per sample: J = [Q_u Q_v] and the step rows M^-1 J^T, so a step is two dot products
    frozen = np.concatenate([qu, qv, (c * qu - b * qv) / det, (a * qv - b * qu) / det], axis=1)  # (n, 12)
    uu = np.asarray(u, dtype=np.float64)[active]
    vv = np.asarray(v, dtype=np.float64)[active]
    for _ in range(iterations):
        nu = np.clip(uu - np.einsum("nk,nk->n", frozen[:, 6:9], r), 0.0, 1.0)
        nv = np.clip(vv - np.einsum("nk,nk->n", frozen[:, 9:12], r), 0.0, 1.0)
        # the closest point is about |J step| away on the surface: stop when that is below tol
        # or below 1e-3 of the distance itself (far samples need no more precision than that)
        shift = _norm(frozen[:, 0:3] * (nu - uu)[:, None] + frozen[:, 3:6] * (nv - vv)[:, None])
        going = shift > np.maximum(tol, RELATIVE_TOL * closest[active])
        if not going.any():
            break
        active, uu, vv, frozen = active[going], nu[going], nv[going], frozen[going]
        r = _positions(nets, patch[active], uu, vv) - targets[active]
        closest[active] = np.minimum(closest[active], _norm(r))
    return parametric, closest


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("nk,nk->n", x, x))


def _positions(nets: np.ndarray, patch: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty((len(patch), 3))
    for start in range(0, len(patch), CHUNK):
        sl = slice(start, start + CHUNK)
        out[sl] = evaluate_nets(nets[patch[sl]], u[sl], v[sl])[0]
    return out


def _evaluate(nets: np.ndarray, patch: np.ndarray, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    out = [np.empty((len(patch), 3)) for _ in range(6)]
    for start in range(0, len(patch), CHUNK):
        sl = slice(start, start + CHUNK)
        for dst, src in zip(out, evaluate_nets(nets[patch[sl]], u[sl], v[sl], order=2)):
            dst[sl] = src
    return out


def _hessian(
    r: np.ndarray, qu: np.ndarray, qv: np.ndarray, quu: np.ndarray, quv: np.ndarray, qvv: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[[a, b], [b, c]]``: Newton's Hessian of ``|Q - x|^2 / 2``, or Gauss-Newton's where not PD."""
    a = np.einsum("nk,nk->n", qu, qu)
    b = np.einsum("nk,nk->n", qu, qv)
    c = np.einsum("nk,nk->n", qv, qv)
    an = a + np.einsum("nk,nk->n", r, quu)
    bn = b + np.einsum("nk,nk->n", r, quv)
    cn = c + np.einsum("nk,nk->n", r, qvv)
    newton = (an > 0) & (an * cn - bn * bn > 0)
    return np.where(newton, an, a), np.where(newton, bn, b), np.where(newton, cn, c)
