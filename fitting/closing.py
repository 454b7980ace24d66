"""A closed, printable mesh of a turntable scan, and the measures that say a mesh is one.

A turntable scan is a tube: its grid goes all the way round (periodic) and is open at the top and
the bottom, where the camera saw no further. :func:`closed_mesh` tessellates the main region's
fitted surface over its whole band of rows, holes included (the fit spans them), and caps each of
its two open rims with a fan of triangles from the rim's centroid, so the mesh is watertight and,
wound outwards, encloses a positive volume. A rim collapsed to a point (a pole) needs no cap: its
vertices are merged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lasersurf.fitting.errors import FittingError
from lasersurf.fitting.surface import BezierSurface


class ClosingError(FittingError, ValueError):
    """The surface cannot be closed (not a turntable scan that goes all the way round)."""


def mesh_measures(vertices: np.ndarray, triangles: np.ndarray) -> dict[str, Any]:
    """Whether a triangle mesh is closed and consistently wound, and the volume it encloses.

    Returns
    -------
    dict
        ``boundary_edges`` (used by one triangle), ``nonmanifold_edges`` (by more than two, or
        twice the same way round), ``watertight`` (neither), ``volume`` (signed, by the divergence
        theorem: positive when closed and wound outwards; meaningful only when watertight).
    """
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) == 0:
        return {"boundary_edges": 0, "nonmanifold_edges": 0, "watertight": False, "volume": 0.0}
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    n = int(t.max()) + 1
    key_u = undirected[:, 0] * n + undirected[:, 1]
    key_d = directed[:, 0] * n + directed[:, 1]
    _, count_u = np.unique(key_u, return_counts=True)
    _, count_d = np.unique(key_d, return_counts=True)
    boundary = int((count_u == 1).sum())
    nonmanifold = int((count_u > 2).sum()) + int((count_d > 1).sum())
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    volume = float(np.einsum("nk,nk->n", a, np.cross(b, c)).sum() / 6.0)
    return {
        "boundary_edges": boundary, "nonmanifold_edges": nonmanifold,
        "watertight": boundary == 0 and nonmanifold == 0, "volume": volume,
    }  # fmt: skip


def require_tube(grid: Any) -> None:
    """Raise :class:`ClosingError` unless the grid can be closed: a full turn (before fitting)."""
    if not grid.periodic:
        raise ClosingError("--close needs a turntable scan (a periodic grid going all the way round); this grid is open")


def closed_mesh(result: Any, *, step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The main region's surface over its whole band of rows, capped top and bottom.

    Parameters
    ----------
    result : FitResult
        A fit of a periodic grid whose largest region goes all the way round.
    step : float
        Lattice spacing in samples (see :meth:`BezierSurface.tessellate`).

    Returns
    -------
    vertices : (V, 3) float
    triangles : (T, 3) int
        Wound outwards.

    Raises
    ------
    ClosingError
        The grid is not periodic, or its main region does not go all the way round.
    """
    grid = result.grid
    require_tube(grid)
    main = result.leaf_regions == 0
    cells = result.leaf_cells[main]
    covered = np.zeros(grid.shape[1], dtype=bool)
    for c0, c1 in cells[:, 2:]:
        covered[np.arange(c0, c1) % grid.shape[1]] = True
    if not covered.all():
        raise ClosingError(
            "--close needs the scan's main region to go all the way round; the cuts split it "
            f"({int((~covered).sum())} of {grid.shape[1]} columns are not in it): try a larger jump or without --close"
        )
    tube = BezierSurface(
        result.leaf_nets[main], cells, result.leaf_levels[main], grid.shape, True, grid.units,
        orientation=np.asarray(result.surface.orientation[result.surface.regions == 0][:1].sum() or 1),
    )
    vertices, triangles = tube.tessellate(step=step)
    return _cap(vertices, triangles, scale=grid.extent())


def _cap(vertices: np.ndarray, triangles: np.ndarray, *, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop with a fan from its centroid (or merge it when it is a point)."""
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    n = len(vertices)
    key = np.sort(directed, axis=1)
    key = key[:, 0] * n + key[:, 1]
    uniq, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    border = directed[count[inverse] == 1]  # boundary edges as the triangles run them
    if len(border) == 0:
        return vertices, triangles
    following = np.full(n, -1, dtype=np.int64)
    following[border[:, 0]] = border[:, 1]
    seen = np.zeros(n, dtype=bool)
    new_vertices = [vertices]
    new_triangles = [triangles]
    merge = np.arange(n)
    next_index = n
    for start in border[:, 0]:
        if seen[start]:
            continue
        loop = [start]
        seen[start] = True
        node = following[start]
        while node != start and node >= 0 and not seen[node]:  # one loop, a rim's length long
            loop.append(node)
            seen[node] = True
            node = following[node]
        ring = np.array(loop)
        pts = vertices[ring]
        centre = pts.mean(axis=0)
        if np.linalg.norm(pts - centre, axis=1).max() <= 1e-9 * scale:  # a pole: one point
            merge[ring] = ring[0]
            continue
        # the cap runs each rim edge the other way round: triangle (b, a, centre)
        a, b = ring, np.roll(ring, -1)
        new_vertices.append(centre[None, :])
        new_triangles.append(np.stack([b, a, np.full(len(ring), next_index)], axis=1))
        next_index += 1
    v = np.concatenate(new_vertices)
    merge_full = np.concatenate([merge, np.arange(n, len(v))])
    t = merge_full[np.concatenate(new_triangles)]
    keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return v, t[keep]
