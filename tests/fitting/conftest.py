"""An independent measure of the distance of samples to a patch surface, for checking the fit's.

Written apart from ``lasersurf.fitting.closest`` on purpose: every patch is evaluated with the
seed paper's eq 1 in the power basis (``[u^3 u^2 u 1][Bez][P][Bez]^T[v^3 v^2 v 1]^T``), the
candidates are all the patches of the surface whose control-net box is nearer than a dense
lattice's nearest point (so nothing is missed, whatever the grid), and each candidate is refined
from its nearest lattice point by scipy's trust-region reflective least squares with bounds
(``scipy.optimize.least_squares``), a different algorithm from the fit's projected Newton.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

BEZ = np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 3.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
LATTICE = 17


def _power(t: np.ndarray, derivative: int = 0) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if derivative == 0:
        return np.stack([t**3, t**2, t, np.ones_like(t)], axis=-1)
    return np.stack([3 * t**2, 2 * t, np.ones_like(t), np.zeros_like(t)], axis=-1)


def eq1(net: np.ndarray, u: np.ndarray, v: np.ndarray, du: int = 0, dv: int = 0) -> np.ndarray:
    """``Q(u, v)`` (or a first derivative) of one patch by eq 1: ``(N, 3)``."""
    left = _power(u, du) @ BEZ  # (N, 4) weights along u (the net's first index)
    right = _power(v, dv) @ BEZ
    return np.einsum("na,abk,nb->nk", left, net, right)


def independent_distances(nets: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance of each point to the union of the patches ``nets (P, 4, 4, 3)``: ``(N,)``."""
    nets = np.asarray(nets, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    t = np.linspace(0.0, 1.0, LATTICE)
    uu, vv = (a.ravel() for a in np.meshgrid(t, t, indexing="ij"))
    lattice = np.concatenate([eq1(net, uu, vv) for net in nets])  # (P * L^2, 3)
    upper, nearest = cKDTree(lattice).query(points)
    lo = nets.reshape(len(nets), -1, 3).min(axis=1)
    hi = nets.reshape(len(nets), -1, 3).max(axis=1)
    out = np.empty(len(points))
    per = LATTICE * LATTICE
    for i, x in enumerate(points):
        gap = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)
        candidates = np.flatnonzero(np.linalg.norm(gap, axis=1) <= upper[i])
        best = upper[i]
        for p in candidates:
            d2 = ((lattice[p * per:(p + 1) * per] - x) ** 2).sum(axis=1)
            k = int(np.argmin(d2))
            start = np.array([uu[k], vv[k]])
            net = nets[p]

            def residual(uv: np.ndarray, net: np.ndarray = net) -> np.ndarray:
                return eq1(net, uv[:1], uv[1:])[0] - x

            def jacobian(uv: np.ndarray, net: np.ndarray = net) -> np.ndarray:
                return np.stack([eq1(net, uv[:1], uv[1:], du=1)[0], eq1(net, uv[:1], uv[1:], dv=1)[0]], axis=1)

            fit = least_squares(residual, start, jac=jacobian, bounds=([0.0, 0.0], [1.0, 1.0]),
                                method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15)
            best = min(best, float(np.linalg.norm(fit.fun)))
        out[i] = best
    return out


@pytest.fixture(scope="session")
def independent():
    """:func:`independent_distances`."""
    return independent_distances
