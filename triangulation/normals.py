"""Surface normals of a scan from its grid neighbourhood, oriented toward the camera that saw each point.

A turntable scan is a grid: one column per table step (the camera at one viewpoint in the object
frame), one row per image row or height. The neighbours of a sample on the grid are its neighbours
on the surface as long as they are close (a depth jump, where the laser line leaves one part of
the object for another, separates grid neighbours that are not surface neighbours), so the normal
is the cross product of the grid's two tangents, each from the close neighbours along its grid
line: no k-d tree, no neighbour from the other side of a thin wall. Its sign is the one facing the viewpoint of the sample's column: the camera
saw the surface from its outside.
"""

from __future__ import annotations

import numpy as np

from lasersurf.triangulation.errors import TriangulationError


class NormalsError(TriangulationError, ValueError):
    """Grid and viewpoints that do not go together."""


def grid_spacing(points: np.ndarray, *, periodic: bool) -> tuple[float, float]:
    """Median distance between neighbouring samples along the rows and along the columns, mm.

    Parameters
    ----------
    points : (R, C, 3) float
        NaN holes.
    periodic : bool
        The last column neighbours the first.
    """
    down = np.linalg.norm(points[1:] - points[:-1], axis=2)
    nxt = np.concatenate([points[:, 1:], points[:, :1]], axis=1) if periodic else points[:, 1:]
    across = np.linalg.norm(nxt - points[:, : nxt.shape[1]], axis=2)
    down, across = down[np.isfinite(down) & (down > 0)], across[np.isfinite(across) & (across > 0)]
    return (float(np.median(down)) if len(down) else np.inf, float(np.median(across)) if len(across) else np.inf)


def _shifted(points: np.ndarray, dr: int, dc: int, *, periodic: bool) -> np.ndarray:
    """``out[r, c] = points[r + dr, c + dc]`` (NaN beyond the border; columns wrap when periodic)."""
    rows, cols = points.shape[:2]
    out = np.full_like(points, np.nan)
    r0, r1 = max(0, -dr), min(rows, rows - dr)
    if r1 <= r0:
        return out
    if periodic:
        out[r0:r1] = np.roll(points[r0 + dr:r1 + dr], -dc, axis=1)
        return out
    c0, c1 = max(0, -dc), min(cols, cols - dc)
    if c1 > c0:
        out[r0:r1, c0:c1] = points[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
    return out


def _tangent(p: np.ndarray, offsets: list[tuple[int, int]], reach: float, *, periodic: bool) -> np.ndarray:
    """Least-squares derivative of the grid along one direction: ``sum k d_k / sum k^2`` over the
    close neighbours ``d_k = p[k] - p`` at ``k`` steps (both sides where both are close: the
    central difference, exact in direction for a circle sampled evenly; one side at a border or
    a hole). NaN where no neighbour is close."""
    num = np.zeros(p.shape)
    den = np.zeros(p.shape[:2])
    for dr, dc in offsets:
        k = dr + dc  # one of them is 0
        d = _shifted(p, dr, dc, periodic=periodic) - p
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(d).all(axis=2) & (np.linalg.norm(d, axis=2) <= reach * abs(k))
        num += np.where(keep[..., None], k * d, 0.0)
        den += keep * k * k
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den[..., None] > 0, num / den[..., None], np.nan)


def grid_normals(
    points: np.ndarray, viewpoints: np.ndarray, *, periodic: bool, half_rows: int = 2, half_cols: int = 1,
    jump: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a grid's samples, facing the viewpoint of their column.

    The normal is the cross product of the grid's two tangents at the sample, each the
    least-squares derivative over the close neighbours along its grid line (not a plane fitted to
    a window: on a turntable grid the columns are often ten times farther apart than the rows,
    and such a window's curvature across the columns outweighs its extent along them).

    Parameters
    ----------
    points : (R, C, 3) float
        NaN holes, mm.
    viewpoints : (C, 3) float
        The camera centre that saw each column, same frame, mm.
    periodic : bool
        The columns go all the way round (the last neighbours the first).
    half_rows, half_cols : int
        Neighbours up to this many rows (columns) away on either side.
    jump : float
        A neighbour ``k`` grid steps away counts when it lies within ``jump * k`` times the
        grid's median spacing in that direction (farther: a depth jump, another surface).

    Returns
    -------
    normals : (R, C, 3) float
        Unit vectors; NaN where ``points`` is.
    estimated : (R, C) bool
        True where the normal comes from both tangents; elsewhere (close neighbours along one
        grid line only, or none) it is the direction toward the camera, made perpendicular to
        that line if there is one.
    """
    p = np.asarray(points, dtype=np.float64)
    v = np.asarray(viewpoints, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 3:
        raise NormalsError(f"points: expected (R, C, 3), got {p.shape}")
    if v.shape != (p.shape[1], 3):
        raise NormalsError(f"viewpoints: expected ({p.shape[1]}, 3), one per column, got {v.shape}")
    valid = np.isfinite(p[..., 0]) & np.isfinite(p[..., 1]) & np.isfinite(p[..., 2])
    row_step, col_step = grid_spacing(p, periodic=periodic)
    rows = [(k, 0) for k in range(-half_rows, half_rows + 1) if k]
    cols = [(0, k) for k in range(-half_cols, half_cols + 1) if k]
    t_row = _tangent(p, rows, jump * row_step, periodic=periodic)[valid]
    t_col = _tangent(p, cols, jump * col_step, periodic=periodic)[valid]
    view: np.ndarray = v[None, :, :] - np.where(valid[..., None], p, 0.0)
    view = view[valid] / np.maximum(np.linalg.norm(view[valid], axis=1, keepdims=True), 1e-12)
    cross = np.cross(np.nan_to_num(t_row), np.nan_to_num(t_col))
    size = np.linalg.norm(cross, axis=1)
    scale = np.linalg.norm(np.nan_to_num(t_row), axis=1) * np.linalg.norm(np.nan_to_num(t_col), axis=1)
    planar = np.isfinite(t_row).all(axis=1) & np.isfinite(t_col).all(axis=1) & (size > 1e-6 * scale) & (scale > 0)
    normal = cross / np.maximum(size, 1e-300)[:, None]
    # neighbours along one grid line only: perpendicular to it, as close to the view as can be
    line = np.where(np.isfinite(t_row), t_row, np.nan_to_num(t_col))
    line_len = np.linalg.norm(line, axis=1, keepdims=True)
    line = line / np.maximum(line_len, 1e-300)
    across = view - np.einsum("ij,ij->i", view, line)[:, None] * line
    across_len = np.linalg.norm(across, axis=1, keepdims=True)
    lined = (line_len[:, 0] > 0) & (across_len[:, 0] > 1e-6)
    fallback = np.where(lined[:, None], across / np.maximum(across_len, 1e-300), view)
    normal = np.where(planar[:, None], normal, fallback)
    normal *= np.where(np.einsum("ij,ij->i", normal, view) < 0, -1.0, 1.0)[:, None]
    normals = np.full(p.shape, np.nan)
    normals[valid] = normal
    estimated = np.zeros(valid.shape, dtype=bool)
    estimated[valid] = planar
    return normals, estimated
