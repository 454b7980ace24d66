"""Vertex data of the control grid: tangent planes (eq 8 or total least squares) and stencils.

A vertex ``O`` of the control grid carries Hermite data in grid-index units: its position, the
partial derivatives ``T_u = dX/drow`` and ``T_v = dX/dcol`` and the twist ``T_uv``. A patch of
``h_u x h_v`` samples takes from each corner the 2 x 2 block of its control net

    O,   O + h_u/3 T_u,   O + h_v/3 T_v,   O + h_u/3 T_u + h_v/3 T_v + h_u h_v/9 T_uv

(signs flipped at the far corners). Around a vertex the eight control points of its four patches
are then N, S = O +- h/3 T_u and E, W = O +- h/3 T_v, collinear through O with
``E - O = beta (O - W)``, ``beta = h_E / h_W`` (eq 9-2, 9-5); with zero twist the diagonals are
``NE = N + E - O`` and so on, which is eq 9-1, 9-3, 9-4, 9-6, and all nine lie on the tangent plane.
Because each beta is a ratio of square sizes it is the same along every grid line, as the seed
paper requires, and two patches sharing an edge share its boundary curve and have collinear
cross-boundary derivatives: the surface is G1 (in fact C1 in grid-index parameters).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import zoom

from lasersurf.fitting.errors import FitParameterError

PLANES = ("tls", "paper")


def fill_holes(points: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill missing samples by pull-push (multiresolution averaging of the valid ones, bilinear push).

    Only used to give vertices inside holes a position and derivatives; data errors always use the
    valid samples alone.

    Parameters
    ----------
    points : (R, C, 3) float
    valid : (R, C) bool

    Returns
    -------
    (R, C, 3) float
        ``points`` where valid, a smooth fill elsewhere.
    """
    filled = np.where(valid[..., None], points, 0.0)
    if valid.all():
        return filled
    return _pull_push(filled, valid.astype(np.float64))


def _pull_push(values: np.ndarray, weight: np.ndarray) -> np.ndarray:
    rows, cols = weight.shape
    if rows <= 1 and cols <= 1:
        return values
    pr, pc = rows + rows % 2, cols + cols % 2
    v = np.zeros((pr, pc, 3))
    w = np.zeros((pr, pc))
    v[:rows, :cols] = values * weight[..., None]
    w[:rows, :cols] = weight
    wc = w.reshape(pr // 2, 2, pc // 2, 2).sum(axis=(1, 3))
    vc = v.reshape(pr // 2, 2, pc // 2, 2, 3).sum(axis=(1, 3))
    mean = np.where(wc[..., None] > 0, vc / np.maximum(wc, 1e-300)[..., None], 0.0)
    coarse = _pull_push(mean, np.minimum(wc, 1.0))
    # bilinear push (cell centres aligned), so fills are smooth and have usable derivatives
    up = zoom(coarse, (2, 2, 1), order=1, mode="nearest", grid_mode=True)[:rows, :cols]
    return np.where(weight[..., None] > 0, values, up)


def _window(radius: int) -> tuple[np.ndarray, np.ndarray]:
    d = np.arange(-radius, radius + 1)
    di, dj = np.meshgrid(d, d, indexing="ij")
    return di.ravel(), dj.ravel()


def vertex_data(
    points: np.ndarray,
    valid: np.ndarray,
    filled: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    *,
    periodic: bool,
    plane: str = "tls",
    radius: int = 3,
    degree: int = 3,
    poles: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, tangent plane normal, in-plane derivatives and twist of new vertices.

    A weighted polynomial ``X(i + di, j + dj) ~ a0 + a1 di + a2 dj + ...`` of ``degree`` (2 or 3)
    over the ``(2 radius + 1)^2`` window gives the derivatives (cubic by default: its derivative
    error is third order, and one-sided windows at grid boundaries stay determined for
    ``radius >= 3``); the tangent plane is the total least squares (PCA) plane of the window's
    samples less the fitted higher-order terms, or the seed paper's
    ``z = ax + by + c`` of the raw samples (eq 8); the derivatives are projected on it, so the
    eight stencil points lie on it.

    Parameters
    ----------
    points : (R, C, 3) float
        Grid samples (NaN where missing).
    valid : (R, C) bool
    filled : (R, C, 3) float
        :func:`fill_holes` of ``points``: weighs 1e-3 where a sample is missing.
    rows, cols : (V,) int
        Grid indices of the vertices.
    periodic : bool
    plane : {"tls", "paper"}
    radius : int
        Half size of the window, in samples.
    degree : int
        Degree of the local polynomial, 2 or 3.
    poles : (R,) bool, optional
        Collapsed rows (:func:`collapsed_rows`): their vertices get ``T_v = 0``.

    Returns
    -------
    position : (V, 3) float
        The data sample (the paper snaps vertices to the data) or, in a hole, the local fit.
    normal : (V, 3) float
        Unit normal of the tangent plane, oriented as ``T_u x T_v``.
    tu, tv : (V, 3) float
        Derivatives per grid index along rows and columns, in the tangent plane.
    twist : (V, 3) float
        The cross derivative ``d2X / drow dcol`` of the local fit.
    """
    if plane not in PLANES:
        raise FitParameterError(f"plane must be one of {PLANES}, got {plane!r}")
    if degree not in (2, 3):
        raise FitParameterError(f"local fit degree must be 2 or 3, got {degree!r}")
    nrows, ncols = valid.shape
    di, dj = _window(radius)
    ri = rows[:, None] + di[None, :]
    cj = cols[:, None] + dj[None, :]
    inside = (ri >= 0) & (ri < nrows)
    if periodic:
        cj = np.mod(cj, ncols)
    else:
        inside &= (cj >= 0) & (cj < ncols)
    ri = np.clip(ri, 0, nrows - 1)
    cj = np.clip(cj, 0, ncols - 1)
    x = filled[ri, cj]  # (V, K, 3)
    w = np.where(valid[ri, cj], 1.0, 1e-3) * inside
    terms = [np.ones_like(di), di, dj, di * di, di * dj, dj * dj]
    if degree >= 3:
        terms += [di**3, di * di * dj, di * dj * dj, dj**3]
    design = np.stack(terms, axis=1).astype(np.float64)
    outer = design[:, :, None] * design[:, None, :]
    normal_eq = np.einsum("vk,kab->vab", w, outer) + 1e-9 * np.eye(len(terms))
    rhs = np.einsum("vk,ka,vkd->vad", w, design, x)
    coef = np.linalg.solve(normal_eq, rhs)  # (V, 6, 3)
    tu, tv, twist = coef[:, 1], coef[:, 2], coef[:, 4]

    wsum = w.sum(axis=1, keepdims=True)
    if plane == "tls":
        # TLS (PCA) plane of the neighbourhood with its fitted curvature removed: unbiased also
        # where the window is one-sided (grid boundaries), unlike PCA of the raw samples.
        flat = x - np.einsum("ka,vad->vkd", design[:, 3:], coef[:, 3:])
        centroid = np.einsum("vk,vkd->vd", w, flat) / wsum
        dx = flat - centroid[:, None, :]
        cov = np.einsum("vk,vkd,vke->vde", w, dx, dx)
        _, vecs = np.linalg.eigh(cov)
        normal = vecs[:, :, 0]
    else:
        # eq 8: least squares z = a x + b y + c; fails (ill-posed) on vertical tangent planes.
        dx = x - (np.einsum("vk,vkd->vd", w, x) / wsum)[:, None, :]
        a = np.stack([dx[..., 0], dx[..., 1]], axis=-1)
        ata = np.einsum("vk,vka,vkb->vab", w, a, a) + 1e-12 * np.eye(2)
        atb = np.einsum("vk,vka,vk->va", w, a, dx[..., 2])
        ab = np.linalg.solve(ata, atb[..., None])[..., 0]
        normal = np.stack([-ab[:, 0], -ab[:, 1], np.ones(len(ab))], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    orient = np.einsum("vd,vd->v", normal, np.cross(tu, tv))
    normal = np.where(orient[:, None] < 0, -normal, normal)
    tu = tu - np.einsum("vd,vd->v", tu, normal)[:, None] * normal
    tv = tv - np.einsum("vd,vd->v", tv, normal)[:, None] * normal
    position = np.where(valid[rows, cols][:, None], points[rows, cols], coef[:, 0])
    if poles is not None:
        tv[poles[rows]] = 0.0  # a collapsed row (a pole): the surface must not move along it
    return position, normal, tu, tv, twist


def collapsed_rows(points: np.ndarray, valid: np.ndarray, *, rtol: float = 1e-9) -> np.ndarray:
    """``(R,) bool``: rows whose valid samples all coincide (poles of a surface of revolution).

    Parameters
    ----------
    points : (R, C, 3) float
    valid : (R, C) bool
    rtol : float
        Coincidence tolerance relative to the grid's extent.
    """
    lo = np.empty((len(points), 3))
    hi = np.empty((len(points), 3))
    for k in range(3):  # a coordinate at a time: a row's reduction then runs along contiguous values
        coord = np.where(valid, points[..., k], np.nan)
        lo[:, k] = np.fmin.reduce(coord, axis=1, initial=np.inf)  # NaN (no sample) passed over
        hi[:, k] = np.fmax.reduce(coord, axis=1, initial=-np.inf)
    spread = np.where(valid.sum(axis=1)[:, None] >= 2, hi - lo, np.inf).max(axis=1)
    extent = np.linalg.norm(hi.max(axis=0) - lo.min(axis=0))
    return spread <= rtol * extent


def assemble_nets(
    corners: np.ndarray, pos: np.ndarray, tu: np.ndarray, tv: np.ndarray, twist: np.ndarray, hu: np.ndarray, hv: np.ndarray
) -> np.ndarray:
    """Bezier control nets from the corners' Hermite data (the 2 x 2 corner blocks above).

    Parameters
    ----------
    corners : (P, 4) int
        Vertex index at ``(r0, c0), (r0, c1), (r1, c0), (r1, c1)``.
    pos, tu, tv, twist : (V, 3) float
        Vertex data.
    hu, hv : (P,) float
        Patch sizes in samples along rows and columns.

    Returns
    -------
    (P, 4, 4, 3) float
    """
    nets = np.empty((len(corners), 4, 4, 3))
    for k, (a, b, su, sv) in enumerate(((0, 0, 1, 1), (0, 3, 1, -1), (3, 0, -1, 1), (3, 3, -1, -1))):
        vid = corners[:, k]
        du = (su * hu / 3.0)[:, None] * tu[vid]
        dv = (sv * hv / 3.0)[:, None] * tv[vid]
        dd = (su * sv * hu * hv / 9.0)[:, None] * twist[vid]
        o = pos[vid]
        nets[:, a, b] = o
        nets[:, a + su, b] = o + du
        nets[:, a, b + sv] = o + dv
        nets[:, a + su, b + sv] = o + du + dv + dd
    return nets
