"""From detected laser pixels to 3-D points in the object frame.

Each pixel is undistorted (``cv2.undistortPoints`` run until its ray projects back onto it, via
:meth:`lasersurf.triangulation.rig.CameraModel.rays`), its ray from the camera centre meets the laser's
plane, the camera-frame point goes to the turntable frame and is turned back by the step's table
angle into the object frame (the turntable frame at angle 0). A :class:`Cylinder` crop then drops
the platform and the background.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from lasersurf.loader import check_fields, limits, load
from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.rig import RigModel


class CropError(TriangulationError, ValueError):
    """A crop cylinder was given impossible dimensions."""


@dataclass(frozen=True)
class Cylinder:
    """The scan volume in the turntable frame: ``x^2 + y^2 <= (diameter / 2)^2``, ``z_min <= z <= height``.

    Parameters
    ----------
    diameter : float
        mm.
    height : float
        Top of the volume above the platform, mm.
    z_min : float
        Bottom of the volume, mm; slightly above 0 drops the platform's own surface.
    """

    diameter: float = field(default=200.0, metadata=limits(0, lo_open=True))
    height: float = 200.0
    z_min: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self, error=CropError)
        if not self.height > self.z_min:
            raise CropError(f"height: expected more than z_min ({self.z_min:g} mm), got {self.height:g}")

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: turntable- or object-frame points (N, 3) inside the volume (NaN: False)."""
        p = np.asarray(points, dtype=np.float64)
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        with np.errstate(invalid="ignore"):
            return (r2 <= (self.diameter / 2) ** 2) & (p[:, 2] >= self.z_min) & (p[:, 2] <= self.height)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], *, source: str | None = None) -> Cylinder:
        """Build from a mapping (a ``[crop]`` table); unknown keys, types and ranges are errors."""
        return load(cls, table, source=source, section="[crop]", error=CropError)


def pixel_directions(rig: RigModel, pixels: np.ndarray, *, undistort: bool = True) -> np.ndarray:
    """Camera-frame ray directions (N, 3) of pixels (N, 2) ``(column, row)``.

    With ``undistort=False`` the lens distortion is ignored (rays through ``K^-1`` only), as some
    scanners do; kept to measure what undistortion gains.
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if undistort:
        return rig.camera.rays(px)
    xy = cv2.undistortPoints(np.ascontiguousarray(px.reshape(-1, 1, 2)), rig.camera.K, None).reshape(-1, 2)
    d = np.column_stack([xy, np.ones(len(xy))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def pixels_to_camera(rig: RigModel, laser: int, pixels: np.ndarray, *, undistort: bool = True) -> np.ndarray:
    """Camera-frame points (N, 3) where the rays of pixels (N, 2) meet laser ``laser``'s plane (NaN: none)."""
    return rig.laser(laser).intersect(pixel_directions(rig, pixels, undistort=undistort))


def triangulate(rig: RigModel, laser: int, pixels: np.ndarray, angle_deg: float, *, undistort: bool = True) -> np.ndarray:
    """Object-frame points (N, 3) of laser pixels (N, 2) seen with the table at ``angle_deg``.

    The object frame is the turntable frame at angle 0, so points from every step of a scan land
    in the same frame.
    """
    cam = pixels_to_camera(rig, laser, pixels, undistort=undistort)
    return rig.platform.to_table(cam, angle_deg)


def laser_mask(rig: RigModel, laser: int, crop: Cylinder, *, margin: float = 4.0, samples: int = 720) -> np.ndarray:
    """Where laser ``laser``'s line can appear on anything inside ``crop``: an (H, W) bool image mask.

    The plane cuts the (convex) crop cylinder in a convex region; its boundary, sampled on the
    cylinder's wall and caps, is projected through the camera and filled, then grown by
    ``margin`` pixels. Detection limited to this mask ignores the background and most of the
    platform.
    """
    cam = rig.camera
    plane = rig.laser(laser)
    plat = rig.platform
    # plane in the turntable frame: n_t . x = d_t
    n_t = plat.R.T @ np.array(plane.normal)
    d_t = plane.d - float(np.array(plane.normal) @ plat.t)
    r = crop.diameter / 2
    phi = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    pts = []
    for z in (crop.z_min, crop.height):  # the plane's chords across the two caps
        a, b = n_t[0], n_t[1]
        c = d_t - n_t[2] * z
        norm = np.hypot(a, b)
        if norm < 1e-12:
            continue
        foot = np.array([a, b]) * c / norm**2
        along = np.array([-b, a]) / norm
        h2 = r * r - foot @ foot
        if h2 <= 0:
            continue
        s = np.linspace(-np.sqrt(h2), np.sqrt(h2), samples)
        xy = foot[None, :] + s[:, None] * along[None, :]
        pts.append(np.column_stack([xy, np.full(samples, z)]))
    if abs(n_t[2]) > 1e-12:  # where the plane crosses the wall (a vertical plane: the chords' ends)
        x, y = r * np.cos(phi), r * np.sin(phi)
        z = (d_t - n_t[0] * x - n_t[1] * y) / n_t[2]
        keep = (z >= crop.z_min) & (z <= crop.height)
        pts.append(np.column_stack([x, y, z])[keep])
    mask: np.ndarray = np.zeros((cam.height, cam.width), np.uint8)
    if not pts:
        return mask.astype(bool)
    region = np.concatenate(pts)
    cam_pts = plat.to_camera(region)
    cam_pts = cam_pts[cam_pts[:, 2] > 1e-6]
    if len(cam_pts) < 3:
        return mask.astype(bool)
    px = cam.project(cam_pts)
    px = px[np.all(np.isfinite(px), axis=1)]
    lim = 4.0 * max(cam.width, cam.height)
    px = np.clip(px, -lim, lim)
    hull = cv2.convexHull(np.round(px).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1)
    if margin > 0:
        k = 2 * int(np.ceil(margin)) + 1
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return mask.astype(bool)
