"""Least-squares vertex data: the stencils placed to fit the samples, not snapped to them.

The seed paper snaps every vertex to a data sample and takes its tangent plane from the samples
around it (eq 8): with noise, each patch then passes exactly through noisy corners and the
subdivision goes on until it reaches the noise. Here the same surface model is kept - bicubic
patches whose corners share Hermite data ``(O, T_u, T_v, T_uv)`` per vertex, so the eight stencil
points around a vertex keep eq 9-1...9-6 and N, S, E, W stay on the vertex's tangent plane
``span(T_u, T_v)`` - but the data of all free vertices are chosen together to minimise the squared
distances of the samples to the surface at their own grid parameters:

    min_f  sum_i |S(u_i, v_i; f) - x_i|^2  +  lambda sum_k w_k |f_k - f0_k|^2

``S`` is linear in the vertex data (a bicubic Hermite patch is), T-junction vertices are linear in
the data of the patch they lie on (so the surface stays C1 there), and the small Tikhonov term
pulls towards the paper's stencil ``f0`` so that vertices over holes keep their fill values.
The three coordinates share one sparse normal matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

#: Weight of the pull towards the paper's stencil, against one sample's.
REGULARISATION = 1e-3
KINDS = 4  # position, T_u, T_v, T_uv
CORNERS = ((0, 0), (0, 1), (1, 0), (1, 1))  # (a, b): a along u (rows), b along v (columns)


def _hermite(t: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` value and slope Hermite functions of the two ends, or their ``order``-th derivative."""
    if order == 0:
        h = np.stack([2 * t**3 - 3 * t**2 + 1, -2 * t**3 + 3 * t**2], axis=1)
        g = np.stack([t**3 - 2 * t**2 + t, t**3 - t**2], axis=1)
    else:
        h = np.stack([6 * t**2 - 6 * t, -6 * t**2 + 6 * t], axis=1)
        g = np.stack([3 * t**2 - 4 * t + 1, 3 * t**2 - 2 * t], axis=1)
    return h, g


def hermite_weights(u: np.ndarray, v: np.ndarray, hu: np.ndarray, hv: np.ndarray, *, du: int = 0, dv: int = 0) -> np.ndarray:
    """Weights of the 4 corners x 4 kinds of vertex data in ``S`` (or a derivative) at ``(u, v)``.

    With per-index data ``T_u = dX/drow`` etc., a patch of ``hu x hv`` samples is
    ``S = sum_ab H_a(u) H_b(v) O_ab + hu G_a(u) H_b(v) T_u,ab + hv H_a(u) G_b(v) T_v,ab
    + hu hv G_a(u) G_b(v) T_uv,ab`` (the Bezier net of :func:`~lasersurf.fitting.stencil.assemble_nets`).

    Returns
    -------
    (N, 4, 4) float
        ``[n, corner, kind]``; derivatives are per unit of local parameter.
    """
    hu_f, gu_f = _hermite(u, du)
    hv_f, gv_f = _hermite(v, dv)
    out = np.empty((len(u), 4, KINDS))
    for k, (a, b) in enumerate(CORNERS):
        out[:, k, 0] = hu_f[:, a] * hv_f[:, b]
        out[:, k, 1] = hu * gu_f[:, a] * hv_f[:, b]
        out[:, k, 2] = hv * hu_f[:, a] * gv_f[:, b]
        out[:, k, 3] = hu * hv * gu_f[:, a] * gv_f[:, b]
    return out


def vertex_map(
    free: np.ndarray, data: np.ndarray, container: np.ndarray, cu: np.ndarray, cv: np.ndarray,
    leaf_corners: np.ndarray, hu: np.ndarray, hv: np.ndarray, leaf_levels: np.ndarray,
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Every vertex's data as ``M f + c``: ``f`` the unknowns, T-junctions resolved.

    Parameters
    ----------
    free : (V, 4) bool
        Which data (position, T_u, T_v, T_uv) of each vertex are unknowns; T-junction vertices
        have none (their data follow the patch they lie on).
    data : (V, 4, 3) float
        Current data; those of the fixed entries make ``c``.
    container, cu, cv : (V,) arrays
        For a T-junction vertex, the leaf it lies on and its local parameters there (-1: none).
    leaf_corners : (L, 4) int
    hu, hv, leaf_levels : (L,) arrays

    Returns
    -------
    m : (4 V, n) sparse
    c : (4 V, 3) float
    """
    count = len(free)
    derived = container >= 0
    free = free & ~derived[:, None]
    flat_free = np.flatnonzero(free.ravel())
    m = sp.csr_matrix(
        (np.ones(len(flat_free)), (flat_free, np.arange(len(flat_free)))), shape=(count * KINDS, len(flat_free))
    )
    c = np.where((~free & ~derived[:, None])[..., None], data, 0.0).reshape(count * KINDS, 3)
    sel_all = np.flatnonzero(derived)
    if len(sel_all) == 0:
        return m, c
    level = leaf_levels[container[sel_all]]
    for lev in np.unique(level):  # coarser containers first: their corners are already resolved
        sel = sel_all[level == lev]
        leaf = container[sel]
        ones = np.ones(len(sel))
        r, col, w = [], [], []
        for kind_out, (du, dv, scale) in enumerate(((0, 0, ones), (1, 0, hu[leaf]), (0, 1, hv[leaf]),
                                                    (1, 1, hu[leaf] * hv[leaf]))):
            weights = hermite_weights(cu[sel], cv[sel], hu[leaf], hv[leaf], du=du, dv=dv) / scale[:, None, None]
            for corner in range(4):
                for kind_in in range(KINDS):
                    r.append(sel * KINDS + kind_out)
                    col.append(leaf_corners[leaf, corner] * KINDS + kind_in)
                    w.append(weights[:, corner, kind_in])
        compose = sp.csr_matrix(
            (np.concatenate(w), (np.concatenate(r), np.concatenate(col))), shape=(count * KINDS, count * KINDS)
        )
        m = (m + compose @ m).tocsr()
        c = c + compose @ c
    return m, c


def _leaf_basis(h: int, scale: float) -> np.ndarray:
    """``(h + 1, 4)``: ``[H_0, H_1, h G_0, h G_1]`` at the ``h + 1`` samples ``i / h`` of a leaf side."""
    value, slope = _hermite(np.arange(h + 1) / h, 0)
    return np.concatenate([value, scale * slope], axis=1)


#: Local index ``corner * 4 + kind`` of the products ``phi_alpha(u) psi_beta(v)``, where
#: ``alpha = a + 2 k_u`` (``a`` the corner along u, ``k_u`` 1 for a slope) and likewise ``beta``:
#: corner ``2 a + b``, kind ``k_u + 2 k_v`` (position, T_u, T_v, T_uv).
_LOCAL = np.array([[(2 * (al % 2) + be % 2) * 4 + al // 2 + 2 * (be // 2) for be in range(4)] for al in range(4)])


def normal_equations(
    points: np.ndarray, valid: np.ndarray, cells: np.ndarray, corners: np.ndarray, vertex_count: int, *, periodic: bool
) -> tuple[sp.csr_matrix, np.ndarray]:
    """``K = W^T W`` and ``b = W^T x`` of the samples' Hermite weights ``W`` (:func:`hermite_weights`).

    ``W`` has a row per valid sample, at its own grid parameter on the leaf owning its half-open
    cell (the grid's last row and column close the cells next to them), and a column per vertex
    datum (``vertex * 4 + kind``). The weights are products of one Hermite function of ``u`` and
    one of ``v``, so each leaf's ``16 x 16`` block of ``K`` is a sum over its lattice of samples
    of tensor products; the leaves of one shape are summed together as small dense products, and
    no ``N``-row matrix is formed.

    Parameters
    ----------
    points : (R, C, 3) float
    valid : (R, C) bool
    cells : (L, 4) int
        Leaves ``r0, r1, c0, c1`` tiling the grid's cells.
    corners : (L, 4) int
        Vertex index of each leaf's corners ``(r0, c0), (r0, c1), (r1, c0), (r1, c1)``.
    vertex_count : int
    periodic : bool
        Columns wrap.

    Returns
    -------
    gram : (4 V, 4 V) sparse
    moment : (4 V, 3) float
    """
    rows, cols = valid.shape
    size = vertex_count * KINDS
    hu_all = cells[:, 1] - cells[:, 0]
    hv_all = cells[:, 3] - cells[:, 2]
    shapes, group = np.unique(np.stack([hu_all, hv_all], axis=1), axis=0, return_inverse=True)
    group = group.ravel()
    g_rows, g_cols, g_vals = [], [], []
    moment = np.zeros((size, 3))
    flat_data = np.where(valid[..., None], points, 0.0).reshape(-1, 3)
    flat_valid = valid.ravel()
    for g, (h_u, h_v) in enumerate(shapes):
        leaves = np.flatnonzero(group == g)
        r0, r1, c0, c1 = cells[leaves].T
        i = np.arange(h_u + 1)
        j = np.arange(h_v + 1)
        ri = r0[:, None] + i[None, :]  # (p, I)
        cj = c0[:, None] + j[None, :]  # (p, J)
        # a sample on a shared side belongs to the leaf after it, except on the grid's last row/column
        own_i = (i[None, :] < h_u) | (r1[:, None] == rows - 1)
        own_j = (j[None, :] < h_v) | ((c1[:, None] == cols - 1) & (not periodic))
        if periodic:
            cj = np.mod(cj, cols)
        at = ri[:, :, None] * cols + cj[:, None, :]  # (p, I, J): flat grid index of each lattice sample
        mask = np.take(flat_valid, at) & own_i[:, :, None] & own_j[:, None, :]  # (p, I, J)
        x = np.take(flat_data, at, axis=0)  # (p, I, J, 3)
        bu = _leaf_basis(int(h_u), float(h_u))  # (I, 4)
        bv = _leaf_basis(int(h_v), float(h_v))  # (J, 4)
        weight = mask.astype(np.float64)
        t = np.einsum("pij,jb,jd->pibd", weight, bv, bv, optimize=True)
        block = np.einsum("ia,ic,pibd->pabcd", bu, bu, t, optimize=True)  # (p, alpha, beta, alpha', beta')
        mom = np.einsum("ia,jb,pijk->pabk", bu, bv, x * weight[..., None], optimize=True)  # (p, alpha, beta, 3)
        # global datum index of each local product, per leaf
        index = corners[leaves][:, _LOCAL // 4] * KINDS + _LOCAL % 4  # (p, 4, 4)
        flat = index.reshape(len(leaves), 16)
        g_rows.append(np.repeat(flat, 16, axis=1).ravel())
        g_cols.append(np.tile(flat, (1, 16)).ravel())
        g_vals.append(block.reshape(len(leaves), 256).ravel())
        for k in range(3):
            moment[:, k] += np.bincount(flat.ravel(), weights=mom[..., k].ravel(), minlength=size)
    gram = sp.csr_matrix(
        (np.concatenate(g_vals), (np.concatenate(g_rows), np.concatenate(g_cols))), shape=(size, size)
    )
    return gram, moment


def solve(
    m: sp.csr_matrix, c: np.ndarray, gram: sp.csr_matrix, moment: np.ndarray, prior: np.ndarray, scale: np.ndarray
) -> np.ndarray:
    """``argmin |W (M f + c) - x|^2 + lambda |S (f - prior)|^2`` for the three coordinates at once.

    Parameters
    ----------
    m : (4 V, F) sparse
    c : (4 V, 3) float
        Every vertex datum as ``M f + c`` (:func:`vertex_map`).
    gram, moment : (4 V, 4 V) sparse, (4 V, 3) float
        ``W^T W`` and ``W^T x`` (:func:`normal_equations`).
    prior : (F, 3) float
    scale : (F,) float
        Per unknown, the length it moves the surface by per unit (so the pull is in lengths).
    """
    weight = REGULARISATION * scale**2
    mt = m.T.tocsr()
    normal = (mt @ gram @ m + sp.diags(weight)).tocsc()
    rhs = mt @ (moment - gram @ c) + weight[:, None] * prior
    solver = spl.splu(normal)
    return solver.solve(rhs)
