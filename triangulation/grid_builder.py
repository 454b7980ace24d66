"""Frames to grids: the consumer that turns captures (live or replayed) into the fitting stage's grid.

:class:`GridBuilder` takes plain arrays, one capture at a time (``add(step, angle_deg, laser,
frame)``; laser 0 is the step's laser-off background), so the same code serves a live scan and a
replayed session. Per laser it keeps, for every step, one triangulated object-frame point per image
row (NaN where no line was found or the point fell outside the crop cylinder) and the point's
colour from the background frame (white-balanced and exposed by that frame,
:mod:`~lasersurf.triangulation.colours`).

Grids (:class:`lasersurf.fitting.Grid`):

- per laser: rows are image rows, bottom of the image first (so the row index grows with the
  height), trimmed to the rows that saw something; columns are the steps in scan order, with their
  table angles; ``periodic`` when the steps are evenly spaced over a full turn;
- merged: every laser resampled to common heights along its columns, then its columns placed by
  the object azimuth they see (laser ``k`` at table angle ``a`` sees what the reference laser -
  the lowest index - sees at ``a + alpha_ref - alpha_k``, where ``alpha`` is the azimuth of a
  laser's half-plane in the turntable frame); columns that land within a quarter step of each
  other are averaged where they agree (see :meth:`GridBuilder.merged_grid`);
- per laser, optionally resampled to uniform heights too (``heights``).

Processing is deterministic: the same captures give bit-identical grids, whatever order the
steps arrive in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.fitting.grid import Grid
from lasersurf.fitting.grid_io import write_grid
from lasersurf.triangulation.colours import ColourBalance, balance_summary, frame_balance
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.laser_line import DetectionConfig, LineDetection, detect_line
from lasersurf.triangulation.normals import grid_normals
from lasersurf.triangulation.rig import RigModel
from lasersurf.triangulation.triangulate import Cylinder, laser_mask, triangulate

FULL_TURN = 360.0
MIN_ROW_COVERAGE = 0.25


class GridBuildError(TriangulationError, ValueError):
    """Captures that cannot be turned into a grid (unknown laser, wrong frame size, too few steps)."""


@dataclass(frozen=True)
class ReconstructionConfig:
    """Options of :class:`GridBuilder`.

    Parameters
    ----------
    detection : DetectionConfig
    crop : Cylinder
        Points outside it are dropped.
    mask_to_crop : bool
        Look for each laser's line only where it can fall on the crop cylinder
        (:func:`~lasersurf.triangulation.triangulate.laser_mask`).
    undistort : bool
        Undistort pixels before triangulating (always, except to measure what it gains).
    max_gap : float
        Resampling to heights does not interpolate across a step between consecutive samples of
        a column longer than this, mm (a depth jump).
    """

    detection: DetectionConfig = field(default_factory=DetectionConfig)
    crop: Cylinder = field(default_factory=Cylinder)
    mask_to_crop: bool = True
    undistort: bool = True
    max_gap: float = 2.0


@dataclass(frozen=True, eq=False)
class _Profile:
    angle: float
    points: np.ndarray  # (H, 3) object frame, NaN rows
    colours: np.ndarray  # (H, 3) uint8 RGB


def _write_ply(path: Path, points: np.ndarray, colours: np.ndarray, normals: np.ndarray | None = None) -> None:
    n = len(points)
    props = "property float x\nproperty float y\nproperty float z\n"
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        props += "property float nx\nproperty float ny\nproperty float nz\n"
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment lasersurf point cloud, mm\n"
        f"element vertex {n}\n{props}"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    body = np.zeros(n, dtype=fields + [("r", "u1"), ("g", "u1"), ("b", "u1")])
    body["x"], body["y"], body["z"] = points[:, 0], points[:, 1], points[:, 2]
    if normals is not None:
        body["nx"], body["ny"], body["nz"] = normals[:, 0], normals[:, 1], normals[:, 2]
    body["r"], body["g"], body["b"] = colours[:, 0], colours[:, 1], colours[:, 2]
    with atomic_write(path) as fh:
        fh.write(header.encode("ascii"))
        fh.write(body.tobytes())


def _patch_mean(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, half: int = 1) -> np.ndarray:
    """Mean of the ``(2 half + 1)^2`` pixels around each (row, column), borders replicated: a
    point's colour with a ninth of the sensor noise's variance. (N, C) or (N,) float."""
    h, w = image.shape[:2]
    total = np.zeros((len(rows),) + image.shape[2:])
    for dr in range(-half, half + 1):
        for dc in range(-half, half + 1):
            total += image[np.clip(rows + dr, 0, h - 1), np.clip(cols + dc, 0, w - 1)]
    return total / (2 * half + 1) ** 2


def is_full_turn(angles: np.ndarray, *, steps_per_rev: int | None = None) -> bool:
    """Whether ``angles`` (C,) (degrees, scan order) are evenly spaced over exactly one turn.

    Even to within one motor step when the angles are whole motor steps of a board with
    ``steps_per_rev`` steps per turn (a plan step that is not a whole number of motor steps,
    10 deg = 88.9 steps of 3200, comes back as 88 or 89 steps); to within 1e-3 of the mean step
    when ``steps_per_rev`` is None (exact angles).
    """
    a = np.asarray(angles, dtype=np.float64)
    if len(a) < 4:
        return False
    step = np.diff(a)
    mean = FULL_TURN / len(a)
    tol = 1e-3 * mean + (FULL_TURN / steps_per_rev if steps_per_rev else 0.0)
    return bool(np.all(np.abs(np.abs(step) - mean) <= tol) and np.all(np.sign(step) == np.sign(step[0])))


def laser_azimuth(rig: RigModel, laser: int) -> float:
    """Azimuth (degrees, turntable frame) of the half of laser ``laser``'s plane facing the camera.

    The plane's horizontal direction, signed toward the camera; for a sheet through the axis, the
    table azimuth at which it lights the object.
    """
    plat = rig.platform
    n_t = plat.R.T @ np.array(rig.laser(laser).normal)
    along = np.array([-n_t[1], n_t[0]])
    camera_t = -plat.t @ plat.R  # camera centre in the turntable frame
    if along @ camera_t[:2] < 0:
        along = -along
    return math.degrees(math.atan2(along[1], along[0]))


def resample_heights(points: np.ndarray, heights: np.ndarray, *, max_gap: float) -> np.ndarray:
    """Resample each column of a grid to the given heights, along the column's own polyline.

    Between two consecutive samples of a column (in row order) that are at most ``max_gap``
    apart in space - one surface - the points at the target heights between theirs are
    interpolated linearly; nothing is interpolated across a larger step (a depth jump, where the
    laser line leaves one part of the object for another). Where a column passes a height twice
    (an overhang, a fold), the point farthest from the axis is kept: the surface a single-valued
    height-and-azimuth grid can hold, consistently from column to column.

    Parameters
    ----------
    points : (R, C, 3) float
        NaN holes; rows in the order the camera saw them (bottom first).
    heights : (K,) float
        Target z values, increasing, mm.
    max_gap : float
        Longest step between consecutive samples that is interpolated, mm.

    Returns
    -------
    (K, C, 3) float
        ``z`` equals the target height where a value exists; NaN elsewhere.
    """
    heights = np.asarray(heights, dtype=np.float64)
    rows, cols = points.shape[:2]
    k_count = len(heights)
    out = np.full((k_count, cols, 3), np.nan)
    a, b = points[:-1], points[1:]  # (R-1, C, 3) every segment of every column
    length = np.linalg.norm(b - a, axis=2)
    ok = np.isfinite(length) & (length <= max_gap)
    ok |= np.isfinite(length) & (length == 0)
    seg_r, seg_c = np.nonzero(ok)
    pa, pb = a[seg_r, seg_c], b[seg_r, seg_c]
    lo = np.minimum(pa[:, 2], pb[:, 2])
    hi = np.maximum(pa[:, 2], pb[:, 2])
    k0 = np.searchsorted(heights, lo, side="left")
    k1 = np.searchsorted(heights, hi, side="right")  # heights[k0:k1] lie in [lo, hi]
    count = np.maximum(k1 - k0, 0)
    if count.sum() == 0:
        return out
    seg = np.repeat(np.arange(len(seg_r)), count)
    k = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count) + np.repeat(k0, count)
    za, zb = pa[seg, 2], pb[seg, 2]
    span = zb - za
    t = np.where(span != 0, (heights[k] - za) / np.where(span != 0, span, 1.0), 0.0)
    p = pa[seg] + t[:, None] * (pb[seg] - pa[seg])
    p[:, 2] = heights[k]
    col = seg_c[seg]
    radius = np.hypot(p[:, 0], p[:, 1])
    # per (height, column) the outermost candidate: sort by cell, then radius descending
    cell = k * cols + col
    order = np.lexsort((-radius, cell))
    first = np.r_[True, cell[order][1:] != cell[order][:-1]]
    pick = order[first]
    out[k[pick], col[pick]] = p[pick]
    return out


def laser_planes(rig: RigModel, laser: int, angles_deg: np.ndarray) -> tuple[np.ndarray, float]:
    """The plane laser ``laser`` lights, in the object frame, with the table at each angle.

    ``x_cam = R Rz(a) p + t`` and the sheet is ``n . x_cam = d``, so in the object frame it is
    ``m(a) . p = d - n . t`` with ``m(a) = Rz(a)^T R^T n``.

    Returns
    -------
    normals : (S, 3) float
    offset : float, mm
    """
    plane = rig.laser(laser)
    n = np.array(plane.normal)
    base = rig.platform.R.T @ n
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    # Rz(a)^T base = (c bx + s by, -s bx + c by, bz)
    normals = np.stack([c * base[0] + s * base[1], -s * base[0] + c * base[1], np.full_like(a, base[2])], axis=1)
    return normals, float(plane.d - n @ rig.platform.t)


def slice_columns(
    points: np.ndarray, normals: np.ndarray, offset: float, near: np.ndarray, *, periodic: bool, max_gap: float,
    reach: int = 2,
) -> np.ndarray:
    """Where another laser's surface crosses each of a family of planes: one column per plane.

    For plane ``j`` (``normals[j] . p = offset``) and each row, the edge between two neighbouring
    columns of ``points`` (at most ``max_gap`` long: one surface) whose ends lie on either side
    of the plane gives the crossing, linearly interpolated; only the columns within ``reach`` of
    ``near[j]`` are searched (the plane's half facing the camera), the nearest crossing kept.

    Parameters
    ----------
    points : (H, S, 3) float
        A laser's columns (NaN holes), object frame, mm.
    normals : (J, 3) float
    offset : float
    near : (J,) float
        Fractional column of ``points`` expected to be closest to each plane.
    periodic : bool
        The columns go all the way round.

    Returns
    -------
    (H, J, 3) float
    """
    rows, cols = points.shape[:2]
    base = np.floor(near).astype(np.int64)
    shifts = np.arange(-reach, reach + 1)
    left = base[:, None] + shifts[None, :]  # (J, K) the left end of each candidate edge
    right = left + 1
    if periodic:
        left, right = np.mod(left, cols), np.mod(right, cols)
        inside = np.ones(left.shape, dtype=bool)
    else:
        inside = (left >= 0) & (right < cols)
        left, right = np.clip(left, 0, cols - 1), np.clip(right, 0, cols - 1)
    pa, pb = points[:, left], points[:, right]  # (H, J, K, 3)
    da = np.einsum("hjkc,jc->hjk", pa, normals) - offset
    db = np.einsum("hjkc,jc->hjk", pb, normals) - offset
    length = np.linalg.norm(pb - pa, axis=3)
    with np.errstate(invalid="ignore"):
        crosses = inside[None] & (np.sign(da) != np.sign(db)) & (length <= max_gap) | (da == 0)
    t = np.where(crosses, da / np.where(da != db, da - db, 1.0), np.nan)
    q = pa + t[..., None] * (pb - pa)
    # the crossing nearest to the expected column
    centre = near[:, None] - (base[:, None] + shifts[None, :] + 0.5)
    score = np.where(crosses, np.abs(centre)[None], np.inf)
    pick = np.argmin(score, axis=2)  # (H, J)
    out = np.take_along_axis(q, pick[..., None, None], axis=2)[:, :, 0]
    found = np.take_along_axis(crosses, pick[..., None], axis=2)[..., 0]
    return np.where(found[..., None], out, np.nan)


def native_heights(stacks: list[np.ndarray]) -> np.ndarray:
    """Uniform heights spanning the stacks' points, as finely spaced as their rows are (the
    median height step between consecutive samples of a column), mm."""
    steps, z_all = [], []
    for s in stacks:
        z = s[..., 2]
        dz = np.abs(np.diff(z, axis=0))
        steps.append(dz[np.isfinite(dz) & (dz > 0)])
        z_all.append(z[np.isfinite(z)])
    z = np.concatenate(z_all)
    dz = np.concatenate(steps)
    if len(z) == 0 or len(dz) == 0:
        raise GridBuildError("no two points one above the other: no heights to resample the grid to")
    step = float(np.median(dz))
    count = int(np.floor((z.max() - z.min()) / step)) + 1
    return z.min() + step * np.arange(max(count, 2))


class GridBuilder:
    """Consumes captures and builds per-laser and merged grids and a coloured point cloud.

    Parameters
    ----------
    rig : RigModel
    config : ReconstructionConfig, optional
    steps_per_rev : int, optional
        Motor steps per turn of the board whose reported (whole-step) angles are given to
        :meth:`add` (the start document's ``board["steps_per_rev"]``); None when the angles are exact.
    """

    def __init__(self, rig: RigModel, config: ReconstructionConfig | None = None, *,
                 steps_per_rev: int | None = None) -> None:
        if steps_per_rev is not None and not (isinstance(steps_per_rev, int) and steps_per_rev > 0):
            raise GridBuildError(f"steps_per_rev: expected a positive integer, got {steps_per_rev!r}")
        self.rig = rig
        self.config = config or ReconstructionConfig()
        self.steps_per_rev = steps_per_rev
        self._shape = (rig.camera.height, rig.camera.width)
        self._masks: dict[int, np.ndarray | None] = {}
        self._backgrounds: dict[int, np.ndarray] = {}
        self._balances: dict[int, ColourBalance] = {}  # per step, from its background frame
        self._profiles: dict[int, dict[int, _Profile]] = {k: {} for k in rig.laser_indices}

    def _mask(self, laser: int) -> np.ndarray | None:
        if laser not in self._masks:
            self._masks[laser] = laser_mask(self.rig, laser, self.config.crop) if self.config.mask_to_crop else None
        return self._masks[laser]

    def add(self, step: int, angle_deg: float, laser: int, frame: np.ndarray,
            background: np.ndarray | None = None) -> LineDetection | None:
        """Take one capture.

        Parameters
        ----------
        step : int
            Step index of the scan.
        angle_deg : float
            Table angle of the step (the reported one where the board gives it).
        laser : int
            0 for the laser-off background frame, else the laser that was on.
        frame : (H, W, 3) uint8
            BGR.
        background : (H, W, 3) uint8, optional
            The step's background, if not given before as a laser-0 capture.

        Returns
        -------
        LineDetection or None
            The line found (None for a background capture).
        """
        if not isinstance(frame, np.ndarray) or frame.shape[:2] != self._shape:
            got = getattr(frame, "shape", type(frame).__name__)
            raise GridBuildError(f"frame: expected {self._shape[0]} x {self._shape[1]} pixels (the rig's camera), got {got}")
        if laser == 0:
            self._backgrounds[step] = frame
            self._balances[int(step)] = frame_balance(frame[..., ::-1] if frame.ndim == 3 else frame)
            return None
        if laser not in self._profiles:
            raise GridBuildError(f"laser: expected 0 (background) or one of {list(self.rig.laser_indices)}, got {laser}")
        bg = background if background is not None else self._backgrounds.get(step)
        det = detect_line(frame, bg, config=self.config.detection, mask=self._mask(laser))
        h = self._shape[0]
        points = np.full((h, 3), np.nan)
        colours = np.zeros((h, 3), np.uint8)
        if len(det):
            pts = triangulate(self.rig, laser, det.pixels, angle_deg, undistort=self.config.undistort)
            inside = self.config.crop.contains(pts)
            rows = det.rows[inside]
            points[rows] = pts[inside]
            if bg is not None:
                px = _patch_mean(bg, rows, np.round(det.columns[inside]).astype(np.int64))
                raw = px[:, ::-1] if px.ndim == 2 else np.repeat(px[:, None], 3, axis=1)
                balance = self._balances.get(int(step)) if background is None else None
                if balance is None:
                    balance = frame_balance(bg[..., ::-1] if bg.ndim == 3 else bg)
                colours[rows] = balance.apply(raw)
        self._profiles[laser][int(step)] = _Profile(float(angle_deg), points, colours)
        return det

    # ------------------------------------------------------------------ results
    def capture_points(self, laser: int, step: int) -> tuple[np.ndarray, np.ndarray]:
        """The points one capture added (as :meth:`cloud` will hold them), for a live view.

        Returns
        -------
        points : (N, 3) float
            Object frame, mm, by increasing image row.
        colours : (N, 3) uint8
            RGB from the step's background frame.
        """
        prof = self._profiles.get(laser, {}).get(int(step))
        if prof is None:
            raise GridBuildError(f"laser {laser}, step {step}: no such capture")
        ok = np.isfinite(prof.points[:, 2])
        return prof.points[ok], prof.colours[ok]

    @property
    def lasers(self) -> tuple[int, ...]:
        """Lasers that have at least one capture, increasing."""
        return tuple(k for k in sorted(self._profiles) if self._profiles[k])

    def _stack(self, laser: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angles (S,), points (H, S, 3) bottom row first, colours (H, S, 3)) of one laser."""
        prof = self._profiles.get(laser)
        if not prof:
            raise GridBuildError(f"laser {laser}: no captures (have lasers {list(self.lasers)})")
        steps = sorted(prof)
        angles = np.array([prof[s].angle for s in steps])
        pts = np.stack([prof[s].points for s in steps], axis=1)[::-1]
        col = np.stack([prof[s].colours for s in steps], axis=1)[::-1]
        return angles, pts, col

    @staticmethod
    def _trim(points: np.ndarray) -> slice:
        """Rows from the first to the last seen in at least a quarter of the steps.

        Fringe rows seen in a few steps only (the top of a lid seen from above, a grazing ray)
        cannot carry a surface across the turn; they stay in the cloud.
        """
        seen = np.isfinite(points[..., 2])
        if not seen.any():
            raise GridBuildError("no point of the scan fell inside the crop cylinder")
        rows = np.flatnonzero(seen.mean(axis=1) >= MIN_ROW_COVERAGE)
        if len(rows) == 0:
            rows = np.flatnonzero(seen.any(axis=1))
        return slice(int(rows[0]), int(rows[-1]) + 1)

    def laser_grid(self, laser: int, *, heights: int | np.ndarray | None = None) -> Grid:
        """The grid of one laser: image rows (or ``heights``) x steps.

        Parameters
        ----------
        laser : int
        heights : int or (K,) float, optional
            Resample to uniform heights: this many between the lowest and highest point, or these z.
        """
        angles, pts, _ = self._stack(laser)
        periodic = is_full_turn(angles, steps_per_rev=self.steps_per_rev)
        view = self.viewpoints(angles)
        if heights is None:
            return Grid(pts[self._trim(pts)], periodic=periodic, angles=angles, viewpoints=view)
        z = self._heights(heights, [pts])
        return Grid(resample_heights(pts, z, max_gap=self.config.max_gap), periodic=periodic, angles=angles, heights=z,
                    viewpoints=view)

    def _heights(self, heights: int | np.ndarray, stacks: list[np.ndarray]) -> np.ndarray:
        if isinstance(heights, (int, np.integer)):
            z = np.concatenate([s[..., 2][np.isfinite(s[..., 2])] for s in stacks])
            if len(z) == 0 or heights < 2:
                raise GridBuildError(f"heights: expected >= 2 heights and some points, got {heights} and {len(z)} points")
            return np.linspace(float(z.min()), float(z.max()), int(heights))
        z = np.asarray(heights, dtype=np.float64)
        if z.ndim != 1 or len(z) < 2 or not np.all(np.diff(z) > 0):
            raise GridBuildError(f"heights: expected an increasing sequence of >= 2 values, got shape {z.shape}")
        return z

    def merged_columns(self) -> tuple[np.ndarray, list[list[tuple[int, int]]]]:
        """Merged column layout: (reference-laser angles (M,), per column the (laser, step position) pairs)."""
        lasers = self.lasers
        if not lasers:
            raise GridBuildError("no laser captures yet")
        ref = lasers[0]
        ref_az = laser_azimuth(self.rig, ref)
        entries = []
        ref_angles = self._stack(ref)[0]
        a0 = float(ref_angles[0])
        full = is_full_turn(ref_angles, steps_per_rev=self.steps_per_rev)
        step_size = [np.min(np.abs(np.diff(self._stack(k)[0]))) if len(self._profiles[k]) > 1 else FULL_TURN for k in lasers]
        tol = 0.25 * float(min(step_size))
        for k in lasers:
            angles = self._stack(k)[0]
            shift = ref_az - laser_azimuth(self.rig, k)
            equiv = angles + shift
            if full:
                sign = 1.0 if ref_angles[-1] >= ref_angles[0] else -1.0
                equiv = a0 + sign * np.mod(sign * (equiv - a0), FULL_TURN)
            entries += [(float(e), k, j) for j, e in enumerate(equiv)]
        entries.sort(key=lambda e: (e[0], e[1], e[2]))
        if len(ref_angles) > 1 and ref_angles[-1] < ref_angles[0]:
            entries.reverse()
        groups: list[list[tuple[float, int, int]]] = []
        for e in entries:
            if groups and abs(e[0] - groups[-1][0][0]) < tol:
                groups[-1].append(e)
            else:
                groups.append([e])
        if full and len(groups) > 1 and abs(abs(groups[-1][0][0] - groups[0][0][0]) - FULL_TURN) < tol:
            groups[0] += groups.pop()
        angles = np.array([np.mean([e[0] for e in g]) for g in groups])
        return angles, [[(e[1], e[2]) for e in g] for g in groups]

    def merged_grid(self, *, heights: int | np.ndarray | None = None) -> Grid:
        """All lasers in one grid: the reference laser's columns, rows by height.

        Column ``j`` is the slice of the object by the reference laser's (lowest index) plane at
        step ``j``. Another laser sees the object in other planes (its own sheet, tilted and
        offset differently), so its surface is sliced by the same plane
        (:func:`slice_columns`: interpolated between its two columns on either side). Every
        column is then resampled to common heights along itself (:func:`resample_heights`;
        ``heights`` as in :meth:`laser_grid`, default :func:`native_heights`), and the lasers'
        points at one height are averaged where they agree (within ``max_gap / 4``: one surface,
        their noise averages out) or else the one farthest from the axis is kept (another laser
        saw a part the reference did not, or another part of a fold).
        """
        lasers = self.lasers
        if not lasers:
            raise GridBuildError("no laser captures yet")
        ref = lasers[0]
        ref_angles, ref_points, _ = self._stack(ref)
        normals, offset = laser_planes(self.rig, ref, ref_angles)
        angles, groups = self.merged_columns()
        columns = {ref: ref_points}
        for k in lasers[1:]:
            k_angles, k_points, _ = self._stack(k)
            near = self._expected_columns(k, ref_angles, k_angles)
            columns[k] = slice_columns(
                k_points, normals, offset, near, periodic=self._full(k_angles), max_gap=self.config.max_gap
            )
        stacks = list(columns.values())
        z = self._heights(heights, stacks) if heights is not None else native_heights(stacks)
        resampled = np.stack([resample_heights(c, z, max_gap=self.config.max_gap) for c in stacks], axis=2)
        ok = np.isfinite(resampled[..., 2])  # (K, S, lasers)
        radius = np.where(ok, np.hypot(resampled[..., 0], resampled[..., 1]), -np.inf)
        outer = np.take_along_axis(resampled, np.argmax(radius, axis=2)[..., None, None], axis=2)
        near_outer = ok & (np.linalg.norm(np.nan_to_num(resampled - outer), axis=3) <= self.config.max_gap / 4)
        n = near_outer.sum(axis=2)
        total = np.where(near_outer[..., None], resampled, 0.0).sum(axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(n[..., None] > 0, total / n[..., None], np.nan)
        periodic = self._full(ref_angles)
        keep = self._trim(out)
        return Grid(out[keep], periodic=periodic, angles=ref_angles, heights=z[keep], viewpoints=self.viewpoints(ref_angles))

    def _full(self, angles: np.ndarray) -> bool:
        return is_full_turn(angles, steps_per_rev=self.steps_per_rev)

    def viewpoints(self, angles: np.ndarray) -> np.ndarray:
        """``(S, 3)``: the camera centre in the object frame with the table at each angle, mm."""
        return np.stack([self.rig.platform.to_table(np.zeros((1, 3)), float(a))[0] for a in angles])

    def _expected_columns(self, laser: int, ref_angles: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Fractional column of ``laser`` nearest to each reference column (by the azimuths)."""
        shift = laser_azimuth(self.rig, laser) - laser_azimuth(self.rig, self.lasers[0])
        want = ref_angles + shift  # the table angle at which this laser sees the same azimuth
        order = np.argsort(angles)
        a = angles[order]
        if self._full(angles):
            want = a[0] + np.mod(want - a[0], FULL_TURN)
            a_ext = np.append(a, a[0] + FULL_TURN)
            idx = np.append(order, order[0] + len(a))
            pos = np.interp(want, a_ext, idx.astype(np.float64))
            return np.mod(pos, len(a))
        return np.interp(want, a, order.astype(np.float64))

    def cloud(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every triangulated point: (points (N, 3) mm object frame, colours (N, 3) uint8 RGB, laser (N,) int)."""
        pts, cols, ids = [], [], []
        for k in self.lasers:
            _, p, c = self._stack(k)
            ok = np.isfinite(p[..., 2])
            pts.append(p[ok])
            cols.append(c[ok])
            ids.append(np.full(int(ok.sum()), k))
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.int64)
        return np.concatenate(pts), np.concatenate(cols), np.concatenate(ids)

    def normals(self) -> tuple[np.ndarray, np.ndarray]:
        """Normals of :meth:`cloud`'s points, from each laser's grid neighbourhood (its image rows
        by its steps, :func:`~lasersurf.triangulation.normals.grid_normals`), facing the camera
        that saw the point.

        Returns
        -------
        normals : (N, 3) float
            Unit vectors, in the order of :meth:`cloud`.
        estimated : (N,) bool
            False where a point had too few close neighbours: its normal is the direction to the camera.
        """
        out, est = [], []
        for k in self.lasers:
            angles, p, _ = self._stack(k)
            n, e = grid_normals(p, self.viewpoints(angles), periodic=self._full(angles))
            ok = np.isfinite(p[..., 2])
            out.append(n[ok])
            est.append(e[ok])
        if not out:
            return np.zeros((0, 3)), np.zeros(0, dtype=bool)
        return np.concatenate(out), np.concatenate(est)

    def colour_report(self) -> dict[str, object]:
        """The colour corrections of the background frames (mean white balance, exposure range)."""
        return balance_summary([self._balances[s] for s in sorted(self._balances)])

    def write(self, directory: str | Path, *, heights: int | np.ndarray | None = None) -> dict[str, Path]:
        """Write ``grid.npz`` (merged), ``grid_laser<k>.npz`` per laser and ``cloud.ply`` (points,
        :meth:`normals`, colours).

        Returns
        -------
        dict of str to Path
            What was written, by name.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = {"grid": d / "grid.npz", "cloud": d / "cloud.ply"}
        write_grid(self.merged_grid(heights=heights), out["grid"])
        for k in self.lasers:
            out[f"grid_laser{k}"] = d / f"grid_laser{k}.npz"
            write_grid(self.laser_grid(k, heights=heights), out[f"grid_laser{k}"])
        pts, cols, _ = self.cloud()
        normals, _ = self.normals()
        _write_ply(out["cloud"], pts, cols, normals)
        return out


def write_cloud_ply(path: str | Path, points: np.ndarray, colours: np.ndarray | None = None,
                    normals: np.ndarray | None = None) -> Path:
    """Write a binary little-endian PLY point cloud (x y z float, optionally nx ny nz float, red
    green blue uchar), atomically.

    Parameters
    ----------
    points : (N, 3) float
    colours : (N, 3) uint8 RGB, optional
        Grey 200 where not given.
    normals : (N, 3) float, optional
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.full((len(p), 3), 200, np.uint8) if colours is None else np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    if len(c) != len(p):
        raise GridBuildError(f"colours: expected {len(p)} rows (one per point), got {len(c)}")
    n = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if n is not None and len(n) != len(p):
        raise GridBuildError(f"normals: expected {len(p)} rows (one per point), got {len(n)}")
    path = Path(path)
    _write_ply(path, p, c, n)
    return path
