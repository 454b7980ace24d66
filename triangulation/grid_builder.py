"""Frames to grids: the consumer that turns captures (live or replayed) into the fitting stage's grid.

:class:`GridBuilder` takes plain arrays, one capture at a time (``add(step, angle_deg, laser,
frame)``; laser 0 is the step's laser-off background), so the same code serves a live scan and a
replayed session. Per laser it keeps, for every step, one triangulated object-frame point per image
row (NaN where no line was found or the point fell outside the crop cylinder) and the point's
colour from the background frame.

Grids (:class:`lasersurf.fitting.Grid`):

- per laser: rows are image rows, bottom of the image first (so the row index grows with the
  height), trimmed to the rows that saw something; columns are the steps in scan order, with their
  table angles; ``periodic`` when the steps are evenly spaced over a full turn;
- merged: every laser's columns placed by the object azimuth they see (laser ``k`` at table angle
  ``a`` sees what the reference laser - the lowest index - sees at ``a + alpha_ref - alpha_k``,
  where ``alpha`` is the azimuth of a laser's half-plane in the turntable frame); columns that land
  within a quarter step of each other are averaged row by row;
- optionally resampled to uniform heights (``heights``): each column interpolated along z.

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
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.laser_line import DetectionConfig, LineDetection, detect_line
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
        Uniform-height resampling does not interpolate across a gap in z wider than this, mm.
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


def _write_ply(path: Path, points: np.ndarray, colours: np.ndarray) -> None:
    n = len(points)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment lasersurf point cloud, mm\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    body = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    body["x"], body["y"], body["z"] = points[:, 0], points[:, 1], points[:, 2]
    body["r"], body["g"], body["b"] = colours[:, 0], colours[:, 1], colours[:, 2]
    with atomic_write(path) as fh:
        fh.write(header.encode("ascii"))
        fh.write(body.tobytes())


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
    """Resample each column of a grid to the given heights by linear interpolation along z.

    Parameters
    ----------
    points : (R, C, 3) float
        NaN holes; in each column z should vary monotonically with the row.
    heights : (K,) float
        Target z values, increasing, mm.
    max_gap : float
        No value where the bracketing samples are farther apart in z than this (mm).

    Returns
    -------
    (K, C, 3) float
        ``z`` equals the target height where a value exists; NaN elsewhere.
    """
    heights = np.asarray(heights, dtype=np.float64)
    out = np.full((len(heights), points.shape[1], 3), np.nan)
    for c in range(points.shape[1]):  # one np.interp per column, vectorised over the rows
        col = points[:, c]
        ok = np.isfinite(col[:, 2])
        if ok.sum() < 2:
            continue
        p = col[ok]
        p = p[np.argsort(p[:, 2], kind="stable")]
        z = p[:, 2]
        i = np.searchsorted(z, heights)
        inside = (i > 0) & (i < len(z))
        gap = np.full(len(heights), np.inf)
        gap[inside] = z[i[inside]] - z[i[inside] - 1]
        exact = np.isin(heights, z)
        good = (inside & (gap <= max_gap)) | exact
        out[good, c, 0] = np.interp(heights[good], z, p[:, 0])
        out[good, c, 1] = np.interp(heights[good], z, p[:, 1])
        out[good, c, 2] = heights[good]
    return out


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
                cols = np.clip(np.round(det.columns[inside]).astype(np.int64), 0, self._shape[1] - 1)
                px = bg[rows, cols]
                colours[rows] = px[:, ::-1] if px.ndim == 2 else np.repeat(px[:, None], 3, axis=1)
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
        if heights is None:
            return Grid(pts[self._trim(pts)], periodic=periodic, angles=angles)
        z = self._heights(heights, [pts])
        return Grid(resample_heights(pts, z, max_gap=self.config.max_gap), periodic=periodic, angles=angles, heights=z)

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
        """All lasers in one grid, columns by the object azimuth they see (see the module docstring).

        Without ``heights`` the rows are image rows (each laser's row ``r`` at about the same height);
        with it, every laser is resampled to the same heights before merging.
        """
        stacks = {k: self._stack(k)[1] for k in self.lasers}
        z = None
        if heights is not None:
            z = self._heights(heights, list(stacks.values()))
            stacks = {k: resample_heights(s, z, max_gap=self.config.max_gap) for k, s in stacks.items()}
        angles, groups = self.merged_columns()
        rows = next(iter(stacks.values())).shape[0]
        out = np.full((rows, len(groups), 3), np.nan)
        for c, g in enumerate(groups):  # one vectorised average per merged column
            block = np.stack([stacks[k][:, j] for k, j in g], axis=1)  # (rows, members, 3)
            ok = np.isfinite(block[..., 2])
            n = ok.sum(axis=1)
            total = np.where(ok[..., None], block, 0.0).sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                out[:, c] = np.where(n[:, None] > 0, total / n[:, None], np.nan)
        periodic = is_full_turn(self._stack(self.lasers[0])[0], steps_per_rev=self.steps_per_rev)
        if z is not None:
            return Grid(out, periodic=periodic, angles=angles, heights=z)
        return Grid(out[self._trim(out)], periodic=periodic, angles=angles)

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

    def write(self, directory: str | Path, *, heights: int | np.ndarray | None = None) -> dict[str, Path]:
        """Write ``grid.npz`` (merged), ``grid_laser<k>.npz`` per laser and ``cloud.ply``.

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
        _write_ply(out["cloud"], pts, cols)
        return out


def write_cloud_ply(path: str | Path, points: np.ndarray, colours: np.ndarray | None = None) -> Path:
    """Write a binary little-endian PLY point cloud (x y z float, red green blue uchar).

    Parameters
    ----------
    points : (N, 3) float
    colours : (N, 3) uint8 RGB, optional
        Grey 200 where not given.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.full((len(p), 3), 200, np.uint8) if colours is None else np.asarray(colours, dtype=np.uint8).reshape(-1, 3)
    if len(c) != len(p):
        raise GridBuildError(f"colours: expected {len(p)} rows (one per point), got {len(c)}")
    path = Path(path)
    _write_ply(path, p, c)
    return path
