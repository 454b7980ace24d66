"""Measured continuity of a patch surface: positional gaps and normal angles across every edge.

Only edges between two patches of the same region are measured: the cuts between regions are
discontinuities by design, and the borders of a trimmed surface have nothing across them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lasersurf.fitting.surface import BezierSurface


@dataclass(frozen=True)
class Continuity:
    """Largest defects found on the sampled patch edges.

    Attributes
    ----------
    max_gap : float
        Largest distance between the two sides of an edge, in the surface's units.
    max_angle_deg : float
        Largest angle between the two sides' normals (G1 defect), degrees.
    edges : int
        Patch sides sampled (a patch's first-row and first-column sides with a patch of its
        region across; T-junction edges included).
    samples : int
        Points compared.
    degenerate : int
        Points skipped for the angle because a side's normal is undefined (collapsed edge, pole).
    """

    max_gap: float
    max_angle_deg: float
    edges: int
    samples: int
    degenerate: int


def measure_continuity(surface: BezierSurface, *, samples_per_edge: int = 17) -> Continuity:
    """Compare both sides of every interior edge at ``samples_per_edge`` points.

    Each patch's first-row edge and first-column edge are sampled along their whole length and the
    surface on the other side is found by grid index, so an edge against several smaller patches
    (a T-junction) is checked against each of them.

    Parameters
    ----------
    surface : BezierSurface
    samples_per_edge : int
        At least 16 points per edge; the ends are included.

    Returns
    -------
    Continuity
    """
    nrows, ncols = surface.grid_shape
    r0, r1, c0, c1 = surface.cells.T
    t = np.linspace(0.0, 1.0, max(int(samples_per_edge), 2))
    k = len(t)
    pids, own_u, own_v, other_r, other_c = [], [], [], [], []

    top = np.flatnonzero(r0 > 0)  # edge at row r0, other side at rows < r0
    pids.append(np.repeat(top, k))
    own_u.append(np.zeros(len(top) * k))
    own_v.append(np.tile(t, len(top)))
    other_r.append(np.repeat(r0[top], k).astype(np.float64))
    other_c.append((c0[top, None] + (c1 - c0)[top, None] * t[None, :]).ravel())
    side_top = np.ones(len(top) * k, dtype=bool)

    left = np.arange(surface.patch_count) if surface.periodic else np.flatnonzero(c0 > 0)
    pids.append(np.repeat(left, k))
    own_u.append(np.tile(t, len(left)))
    own_v.append(np.zeros(len(left) * k))
    other_r.append((r0[left, None] + (r1 - r0)[left, None] * t[None, :]).ravel())
    other_c.append(np.repeat(c0[left], k).astype(np.float64))
    side_top = np.concatenate([side_top, np.zeros(len(left) * k, dtype=bool)])

    pid = np.concatenate(pids)
    q1, u1, v1 = surface.evaluate(pid, np.concatenate(own_u), np.concatenate(own_v), order=1)
    rows = np.concatenate(other_r)
    cols = np.concatenate(other_c)
    # the cell just across the edge: one row up for top edges, one column left for left edges
    cell_r = np.where(side_top, rows - 1, np.minimum(np.floor(rows), nrows - 2)).astype(np.int64)
    cell_r = np.clip(cell_r, 0, nrows - 2)
    if surface.periodic:
        cell_c = np.where(side_top, np.floor(np.mod(cols, ncols)), np.mod(cols - 1, ncols)).astype(np.int64)
        cell_c = np.minimum(cell_c, ncols - 1)
    else:
        cell_c = np.where(side_top, np.minimum(np.floor(cols), ncols - 2), cols - 1).astype(np.int64)
    other = surface.owner[cell_r, cell_c]
    joined = (other >= 0) & (surface.regions[np.maximum(other, 0)] == surface.regions[pid])
    pid, other, rows, cols, side_top = pid[joined], other[joined], rows[joined], cols[joined], side_top[joined]
    q1, u1, v1 = q1[joined], u1[joined], v1[joined]
    o0, o1, oc0, oc1 = surface.cells[other].T
    ou = np.clip((rows - o0) / (o1 - o0), 0.0, 1.0)
    if surface.periodic:
        ocols = oc0 + np.mod(cols - oc0, ncols)
        ocols = np.where(~side_top & (ocols == oc0), ocols + ncols, ocols)  # left edge at c0 = right end
    else:
        ocols = cols
    ov = np.clip((ocols - oc0) / (oc1 - oc0), 0.0, 1.0)
    q2, u2, v2 = surface.evaluate(other, ou, ov, order=1)
    gap = np.linalg.norm(q1 - q2, axis=1)
    n1 = np.cross(u1 / (r1 - r0)[pid, None], v1 / (c1 - c0)[pid, None])
    n2 = np.cross(u2 / (o1 - o0)[:, None], v2 / (oc1 - oc0)[:, None])
    l1 = np.linalg.norm(n1, axis=1)
    l2 = np.linalg.norm(n2, axis=1)
    scale = max(float(np.abs(surface.control_nets).max()), 1e-300)
    good = (l1 > 1e-9 * scale**2) & (l2 > 1e-9 * scale**2)
    cross = np.linalg.norm(np.cross(n1[good], n2[good]), axis=1)
    dot = np.einsum("nk,nk->n", n1[good], n2[good])
    angle = np.degrees(np.arctan2(cross, dot))
    return Continuity(
        max_gap=float(gap.max()) if len(gap) else 0.0,
        max_angle_deg=float(angle.max()) if len(angle) else 0.0,
        edges=len(np.unique(pid * 2 + side_top)) if len(pid) else 0,
        samples=len(gap),
        degenerate=int((~good).sum()),
    )
