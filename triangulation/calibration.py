"""Rig calibration: camera intrinsics, laser planes and the turntable axis from pattern views.

Intrinsics
    Chessboard (``cv2.findChessboardCorners`` + ``cornerSubPix`` with a window scaled to the
    corner spacing) or ChArUco (``cv2.aruco.CharucoDetector``) views, ``cv2.calibrateCamera``.
    By default the distortion model is radial k1, k2 only (tangential and k3 held at zero): with
    20-30 views the extra terms are poorly determined and trade against the principal point
    (measured on the simulator: 0.6 px principal point error with 5 terms, 0.1 px with 2). Too few
    views with a found pattern, or views whose board orientations hardly differ (focal length
    unobservable), are refused. The RMS reprojection error and per-view errors are reported.
    Accuracy needs views that cover the image out to its corners with boards tilted by up to
    ~45 deg (see the triangulation note); the board must not be partly hidden (a corner found on
    an occluding edge is off by pixels and spoils the whole fit).

Laser planes and turntable (one procedure, the pattern standing on the platform)
    For each table angle: the laser-off frame gives the pattern pose (``cv2.solvePnP``) and so the
    pattern plane in the camera frame; each laser frame's line pixels on the pattern's white squares
    (where the pattern's own texture cannot bias the peak) are cast as rays onto that plane, giving
    3-D points of the laser sheet. Per laser, RANSAC then an SVD fit on the inliers gives the plane;
    its spread is the inliers' RMS distance (mm). Every pattern corner traces a circle about the
    turntable axis: the axis direction is the normal of those circles' planes (SVD of the corners'
    excursions from their means), the axis point the common centre (linear least squares over all
    corners), and the platform centre lies ``origin_height`` mm below the pattern origin along the
    axis (the pattern origin's height above the platform is a measured property of the stand).

Chessboard orientation: a standing board is upright at every angle, so its corner order is turned
so that the board's y axis points down the image; then every view's origin is the same corner.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.laser_line import DetectionConfig, detect_line
from lasersurf.triangulation.rig import CameraModel, LaserPlane, PlatformPose, RigModel


class CalibrationError(TriangulationError):
    """Calibration could not produce a trustworthy result."""


class TooFewViewsError(CalibrationError, ValueError):
    """Fewer usable views (pattern found) than the calibration needs."""


class DegenerateViewsError(CalibrationError, ValueError):
    """The views do not constrain the unknowns (e.g. all boards parallel, all angles alike)."""


def _grey(frame: np.ndarray) -> np.ndarray:
    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


@dataclass(frozen=True)
class ChessboardPattern:
    """A chessboard of ``inner`` = (corners per row, per column) inner corners, ``square`` mm apart.

    ``origin_height``: height of the first inner corner above the platform when the board stands on
    it (needed for the turntable calibration only). ``subpix_window``: half size of the
    ``cornerSubPix`` window, px; None: 0.4 x the smallest corner spacing found, clipped to 3..15.
    """

    inner: tuple[int, int] = (9, 6)
    square: float = 12.0
    origin_height: float | None = None
    subpix_window: int | None = None

    @property
    def object_points(self) -> np.ndarray:
        """(M, 3) float corners in the board frame, row by row, mm."""
        cols, rows = self.inner
        jj, ii = np.mgrid[0:rows, 0:cols]
        return np.column_stack([ii.ravel() * self.square, jj.ravel() * self.square, np.zeros(rows * cols)])

    def detect(self, frame: np.ndarray, *, upright: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """Corners found in a frame: (object points (M, 3), image points (M, 2)), or None."""
        grey = _grey(frame)
        ok, corners = cv2.findChessboardCorners(grey, self.inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        win = self.subpix_window
        if win is None:
            grid = corners.reshape(self.inner[1], self.inner[0], 2)
            spacing = min(float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()), float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()))
            win = int(np.clip(0.4 * spacing, 3, 15))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        corners = cv2.cornerSubPix(grey, corners, (win, win), (-1, -1), crit).reshape(-1, 2).astype(np.float64)
        if upright and corners[self.inner[0], 1] < corners[0, 1]:
            corners = corners[::-1].copy()
        return self.object_points, corners


@dataclass(frozen=True)
class CharucoPattern:
    """A ChArUco board (``cv2.aruco.CharucoBoard``): ``squares`` = (x, y), sizes in mm.

    ``origin_height``: height of the board's origin (its outer top-left corner) above the platform
    when it stands on it (turntable calibration only). The detector's own sub-pixel corners are
    used (a wider ``cornerSubPix`` window reaches the markers and biases them).
    """

    squares: tuple[int, int] = (7, 5)
    square: float = 15.0
    marker: float = 11.0
    dictionary: int = cv2.aruco.DICT_5X5_100
    origin_height: float | None = None
    min_corners: int = 6

    @property
    def board(self) -> cv2.aruco.CharucoBoard:
        return cv2.aruco.CharucoBoard(self.squares, self.square, self.marker, cv2.aruco.getPredefinedDictionary(self.dictionary))

    @property
    def object_points(self) -> np.ndarray:
        """(M, 3) float chessboard corners by ChArUco id, mm."""
        return np.asarray(self.board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def detect(self, frame: np.ndarray, *, upright: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """Corners found (object points (M, 3), image points (M, 2)), or None if fewer than ``min_corners``."""
        corners, ids, _, _ = cv2.aruco.CharucoDetector(self.board).detectBoard(_grey(frame))
        if ids is None or len(ids) < self.min_corners:
            return None
        return self.object_points[ids.ravel().astype(np.intp)], corners.reshape(-1, 2).astype(np.float64)


Pattern = ChessboardPattern | CharucoPattern


@dataclass(frozen=True, eq=False)
class IntrinsicsResult:
    """Camera intrinsics from pattern views.

    Attributes
    ----------
    camera : CameraModel
    rms : float
        RMS reprojection error over all corners, px.
    per_view : (V,) float
        RMS reprojection error of each used view, px.
    used : (V,) int
        Indices (into the input) of the views where the pattern was found.
    tilt_spread_deg : float
        Largest angle between two views' board normals.
    """

    camera: CameraModel
    rms: float
    per_view: np.ndarray
    used: np.ndarray
    tilt_spread_deg: float

    def report(self) -> dict[str, Any]:
        return {
            "kind": "intrinsics",
            "views": int(len(self.used)),
            "used_views": self.used.tolist(),
            "rms_px": self.rms,
            "per_view_rms_px": self.per_view.tolist(),
            "tilt_spread_deg": self.tilt_spread_deg,
            "camera": self.camera.to_dict(),
        }


def calibrate_intrinsics(frames: Sequence[np.ndarray], pattern: Pattern, *, min_views: int = 6,
                         min_tilt_deg: float = 15.0, distortion_terms: int = 2) -> IntrinsicsResult:
    """Intrinsics from views of a pattern held at varied poses.

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8
        One view per frame (BGR or grey), all the same size.
    pattern : ChessboardPattern or CharucoPattern
    min_views : int
        Refuse fewer views with a found pattern.
    min_tilt_deg : float
        Refuse views whose board normals all lie within this angle of each other.
    distortion_terms : {2, 4, 5}
        Distortion coefficients estimated: k1 k2 (2, tangential and k3 fixed at 0), k1 k2 p1 p2
        (4) or with k3 (5). The camera model always holds five (k1 k2 p1 p2 k3).

    Returns
    -------
    IntrinsicsResult
    """
    if not frames:
        raise TooFewViewsError(f"intrinsics: expected at least {min_views} views, got none")
    size = frames[0].shape[:2]
    obj, img, used = [], [], []
    for i, frame in enumerate(frames):
        if frame.shape[:2] != size:
            raise CalibrationError(f"view {i}: expected {size[1]} x {size[0]} pixels like view 0, got {frame.shape[1]} x {frame.shape[0]}")
        found = pattern.detect(frame)
        if found is not None:
            obj.append(found[0].astype(np.float32))
            img.append(found[1].astype(np.float32).reshape(-1, 1, 2))
            used.append(i)
    if len(used) < min_views:
        raise TooFewViewsError(f"intrinsics: expected the pattern in at least {min_views} views, found it in {len(used)} of {len(frames)}")
    if distortion_terms not in (2, 4, 5):
        raise CalibrationError(f"distortion_terms: expected 2, 4 or 5, got {distortion_terms}")
    flags = {5: 0, 4: cv2.CALIB_FIX_K3, 2: cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST}[distortion_terms]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    h, w = size
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags, criteria=crit)
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    cosines = np.clip(normals @ normals.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cosines.min())))
    if spread < min_tilt_deg:
        raise DegenerateViewsError(f"intrinsics: expected board orientations at least {min_tilt_deg} deg apart, got {spread:.2f} deg")
    per_view = []
    for o, p, r, t in zip(obj, img, rvecs, tvecs):
        proj = cv2.projectPoints(o, r, t, k, dist)[0].reshape(-1, 2)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - p.reshape(-1, 2)) ** 2, axis=1)))))
    k = np.asarray(k, dtype=np.float64)
    k[0, 1] = 0.0
    matrix = tuple((float(row[0]), float(row[1]), float(row[2])) for row in k)
    camera = CameraModel(w, h, matrix, tuple(float(x) for x in np.ravel(dist)[:5]))
    return IntrinsicsResult(camera, float(rms), np.array(per_view), np.array(used), spread)


@dataclass(frozen=True, eq=False)
class TurntableView:
    """Captures at one table angle with the pattern standing on the platform.

    Parameters
    ----------
    angle_deg : float
    background : (H, W, 3) uint8
        Lasers off (the pattern pose comes from it).
    lasers : mapping of int to (H, W, 3) uint8
        One frame per laser, that laser alone on (same exposure as ``background``).
    pattern : (H, W, 3) uint8, optional
        Lasers off, for the pattern pose only (e.g. a longer exposure); default ``background``.
    """

    angle_deg: float
    background: np.ndarray
    lasers: Mapping[int, np.ndarray] = field(default_factory=dict)
    pattern: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class PlaneFit:
    """A plane ``normal . x = d`` fitted to points (camera frame, mm), with its inliers' spread."""

    normal: np.ndarray
    d: float
    spread: float
    inliers: int
    points: int


def fit_plane(points: np.ndarray, *, threshold: float = 0.5, iterations: int = 400,
              rng: int | np.random.Generator | None = 0) -> PlaneFit:
    """RANSAC (3-point planes, ``threshold`` mm) then an SVD fit on the inliers, repeated once.

    Parameters
    ----------
    points : (N, 3) float
        mm.
    threshold : float
        Inlier distance, mm.
    iterations : int
        RANSAC samples.
    rng : int, Generator or None
        Seed or generator of the samples (default 0: the same points give the same plane).

    Returns
    -------
    PlaneFit
        Normal oriented with a non-negative x component.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise TooFewViewsError(f"plane fit: expected at least 3 points, got {len(p)}")
    gen = np.random.default_rng(rng)
    idx = gen.integers(0, len(p), size=(iterations, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n, a = n[good] / norm[good, None], a[good]
    if len(n) == 0:
        raise DegenerateViewsError("plane fit: the points are collinear")
    dist = np.abs(p @ n.T - np.einsum("ij,ij->i", n, a)[None, :])  # (N, K)
    counts = (dist < threshold).sum(axis=0)
    inl = dist[:, int(np.argmax(counts))] < threshold
    for _ in range(2):
        q = p[inl]
        centre = q.mean(axis=0)
        _, s, vt = np.linalg.svd(q - centre, full_matrices=False)
        normal = vt[2]
        if s[1] < 1e-6 * max(s[0], 1e-12):
            raise DegenerateViewsError("plane fit: the points are (nearly) collinear; turn the pattern through more angles")
        d = float(normal @ centre)
        inl = np.abs(p @ normal - d) < threshold
    if normal[0] < 0:
        normal, d = -normal, -d
    r = p[inl] @ normal - d
    return PlaneFit(normal, d, float(np.sqrt(np.mean(r**2))), int(inl.sum()), len(p))


@dataclass(frozen=True, eq=False)
class RigCalibration:
    """The calibrated rig and what the calibration saw."""

    rig: RigModel
    report: dict[str, Any]

    def write(self, directory: str | Path, *, name: str = "rig") -> tuple[Path, Path]:
        """Write ``<name>.toml`` (the rig model) and ``<name>_report.json``; returns both paths."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        toml = self.rig.to_toml(d / f"{name}.toml")
        rep = d / f"{name}_report.json"
        with atomic_write(rep, text=True) as fh:
            fh.write(json.dumps(self.report, indent=2, sort_keys=True) + "\n")
        return toml, rep


def _white_mask(grey: np.ndarray, hull: np.ndarray, half_window: int) -> np.ndarray:
    """Pixels inside the corner hull on white squares, with a whole peak window of white around them."""
    inside = np.zeros(grey.shape, np.uint8)
    cv2.fillConvexPoly(inside, np.round(hull).astype(np.int32), 1)
    vals = grey[inside > 0]
    if len(vals) == 0:
        return inside.astype(bool)
    level = 0.5 * float(np.percentile(vals, 95))
    white = ((grey > level) & (inside > 0)).astype(np.uint8)
    k = np.ones((3, 2 * half_window + 5), np.uint8)
    return cv2.erode(white, k).astype(bool)


def _circle_axis(corners: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Axis direction, a point on it and the RMS circle residual (mm) from corners (V, M, 3)."""
    excursion = corners - corners.mean(axis=0, keepdims=True)
    _, s, vt = np.linalg.svd(excursion.reshape(-1, 3), full_matrices=False)
    if s[1] < 1e-3 * s[0]:
        raise DegenerateViewsError("turntable: the pattern corners move along a line; turn the table through a wider range")
    axis = vt[2]
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    origin = corners.reshape(-1, 3).mean(axis=0)
    q = corners - origin
    u, v = q @ e1, q @ e2  # (V, M)
    nv, nm = u.shape
    # |p|^2 = 2 c . p + k_j  (Kasa), unknowns c (2) and k_j (M)
    a = np.zeros((nv * nm, 2 + nm))
    a[:, 0], a[:, 1] = 2 * u.ravel(), 2 * v.ravel()
    a[np.arange(nv * nm), 2 + np.tile(np.arange(nm), nv)] = 1.0
    sol = np.linalg.lstsq(a, (u**2 + v**2).ravel(), rcond=None)[0]
    c = sol[:2]
    point = origin + c[0] * e1 + c[1] * e2
    radius = np.hypot(u - c[0], v - c[1])
    resid = radius - radius.mean(axis=0, keepdims=True)
    # orient: increasing table angle turns counter-clockwise about +axis (seen from the circle centre)
    order = np.argsort(angles)
    m = corners.mean(axis=1)
    if np.cross(m[order[0]] - point, m[order[-1]] - point) @ axis < 0:
        axis = -axis
    return axis, point, float(np.sqrt(np.mean(resid**2)))


def calibrate_rig(camera: CameraModel, views: Sequence[TurntableView], pattern: Pattern, *,
                  detection: DetectionConfig | None = None, plane_threshold: float = 0.5, min_views: int = 3,
                  rng: int | np.random.Generator | None = 0) -> RigCalibration:
    """Laser planes and turntable pose from a pattern standing on the platform, turned through angles.

    Parameters
    ----------
    camera : CameraModel
        Calibrated intrinsics.
    views : sequence of TurntableView
        One per table angle; the pattern must be found in the background frame.
    pattern : ChessboardPattern or CharucoPattern
        With ``origin_height`` set.
    detection : DetectionConfig, optional
        Laser line detection options.
    plane_threshold : float
        RANSAC inlier distance, mm.
    min_views : int
        Refuse fewer views with a found pattern.
    rng : int, Generator or None
        Seed or generator of the RANSAC plane fits (default 0: a recording gives the same rig).

    Returns
    -------
    RigCalibration
    """
    if pattern.origin_height is None:
        raise CalibrationError("pattern.origin_height: expected the height of the pattern origin above the platform (mm), got None")
    detection = detection or DetectionConfig()
    k, dist = camera.K, camera.dist
    poses, angles, corner_sets, pose_rms = [], [], [], []
    laser_points: dict[int, list[np.ndarray]] = {}
    n_views_laser: dict[int, int] = {}
    common = None
    for view in views:
        pattern_frame = view.background if view.pattern is None else view.pattern
        found = pattern.detect(pattern_frame, upright=True)
        if found is None:
            continue
        obj, img = found
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
        r = cv2.Rodrigues(rvec)[0]
        t = tvec.ravel()
        proj = cv2.projectPoints(obj, rvec, tvec, k, dist)[0].reshape(-1, 2)
        pose_rms.append(float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1)))))
        poses.append((r, t))
        angles.append(float(view.angle_deg))
        ids = [tuple(p) for p in np.round(obj, 6)]
        corner_sets.append(dict(zip(ids, obj @ r.T + t)))
        common = set(ids) if common is None else common & set(ids)
        n, d = r[:, 2], float(r[:, 2] @ t)
        hull = cv2.convexHull(img.astype(np.float32)).reshape(-1, 2)
        mask = _white_mask(_grey(view.background), hull, detection.half_window)
        for laser, frame in view.lasers.items():
            det = detect_line(frame, view.background, config=detection, mask=mask)
            if len(det) == 0:
                continue
            rays = camera.rays(det.pixels)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = d / (rays @ n)
            pts = rays * s[:, None]
            pts = pts[np.isfinite(pts).all(axis=1) & (s > 0)]
            laser_points.setdefault(laser, []).append(pts)
            n_views_laser[laser] = n_views_laser.get(laser, 0) + 1
    if len(poses) < min_views:
        raise TooFewViewsError(f"turntable: expected the pattern in at least {min_views} views, found it in {len(poses)} of {len(views)}")
    if not laser_points:
        raise TooFewViewsError("lasers: no laser line was found on the pattern in any view")
    ang = np.array(angles)
    if np.ptp(ang) < 10.0:
        raise DegenerateViewsError(f"turntable: expected table angles spanning at least 10 deg, got {np.ptp(ang):.2f} deg")
    keys = sorted(common or [])
    if len(keys) < 4:
        raise DegenerateViewsError(f"turntable: expected >= 4 corners seen in every view, got {len(keys)}")
    corners = np.array([[cs[key] for key in keys] for cs in corner_sets])  # (V, M, 3)
    axis, point, circle_rms = _circle_axis(corners, ang)
    origin_along = np.array([(t - point) @ axis for _, t in poses])
    centre = point + (float(origin_along.mean()) - pattern.origin_height) * axis
    x = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(axis, x), axis])
    platform = PlatformPose(tuple(map(tuple, rot.tolist())), tuple(centre.tolist()))
    lasers, laser_report = [], {}
    for index in sorted(laser_points):
        pts = np.concatenate(laser_points[index])
        fitres = fit_plane(pts, threshold=plane_threshold, rng=rng)
        lasers.append(LaserPlane(index, tuple(fitres.normal.tolist()), fitres.d))
        laser_report[str(index)] = {"views": n_views_laser[index], "points": fitres.points, "inliers": fitres.inliers,
                                    "spread_mm": fitres.spread, "plane": [*fitres.normal.tolist(), fitres.d]}
    rig = RigModel(camera=camera, lasers=tuple(lasers), platform=platform)
    report = {
        "kind": "lasers_and_turntable",
        "views": len(poses),
        "angles_deg": angles,
        "pose_reprojection_rms_px": pose_rms,
        "turntable": {"axis": axis.tolist(), "centre_mm": centre.tolist(), "circle_rms_mm": circle_rms,
                      "corners_per_view": len(keys), "origin_height_spread_mm": float(np.std(origin_along))},
        "lasers": laser_report,
    }
    return RigCalibration(rig, report)


# ---------------------------------------------------------------------------------------------- against a known rig


def intrinsics_errors(camera: CameraModel, true: CameraModel) -> dict[str, Any]:
    """How far calibrated intrinsics are from known ones (a simulated rig's truth).

    Returns
    -------
    dict
        ``focal_pct`` [fx, fy] relative errors, %; ``principal_point_px`` distance, px;
        ``distortion_max_abs`` largest difference of the five OpenCV coefficients.
    """
    return {
        "focal_pct": [100.0 * abs(camera.fx / true.fx - 1.0), 100.0 * abs(camera.fy / true.fy - 1.0)],
        "principal_point_px": float(math.hypot(camera.cx - true.cx, camera.cy - true.cy)),
        "distortion_max_abs": float(np.abs(camera.dist[:5] - true.dist[:5]).max()),
    }


def rig_errors(rig: RigModel, true: RigModel) -> dict[str, Any]:
    """How far a calibrated rig's laser planes and turntable are from known ones.

    Returns
    -------
    dict
        ``lasers``: per laser index (str) ``normal_deg`` (angle between the normals, deg) and
        ``offset_mm`` (distance of the true plane's point nearest the true platform centre from
        the calibrated plane, mm); ``platform``: ``axis_deg`` (angle between the axes, deg) and
        ``centre_mm`` (distance between the platform centres, mm).
    """
    centre = true.platform.t
    lasers = {}
    for laser in rig.lasers:
        t = true.laser(laser.index)
        n, nt = np.array(laser.normal), np.array(t.normal)
        foot = centre - (nt @ centre - t.d) * nt  # the true plane's point nearest the platform centre
        lasers[str(laser.index)] = {
            "normal_deg": float(np.degrees(np.arccos(min(1.0, abs(float(n @ nt)))))),
            "offset_mm": abs(float(n @ foot - laser.d)),
        }
    axis = float(np.degrees(np.arccos(min(1.0, float(rig.platform.axis @ true.platform.axis)))))
    return {"lasers": lasers, "platform": {"axis_deg": axis, "centre_mm": float(np.linalg.norm(rig.platform.t - centre))}}
