"""A rig's accuracy from a scan of a known object: a sphere or cylinder of given diameter.

The simulator is checked against its exact true object; a real rig can be checked the same way
with a gauge object (a bearing ball, a calibration sphere, a turned or ground cylinder): scan it,
fit the shape to the cloud by least squares and compare.

- size error: fitted diameter minus the nominal one (a scale error of the calibration: the laser
  planes' or the camera's);
- form error: the cloud's radial residuals from the fitted shape, as RMS and peak to valley (max
  minus min residual, the form deviation of ISO 12181/12180 on the least-squares reference), after
  removing outliers (residuals beyond 5 robust sigmas of the median: reflections, the laser
  line's stray pixels).

The cylinder is fitted to the points whose normals are within 60 deg of horizontal (its side: the
top face and chamfers are not part of it); its axis is free, its tilt from the turntable axis is
reported (the object not standing straight, or the turntable axis misplaced).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lasersurf.triangulation.errors import TriangulationError

SHAPES = ("sphere", "cylinder")
OUTLIER_SIGMAS = 5.0
SIDE_COS = 0.5  # cylinder side: normals within 60 deg of horizontal
MIN_POINTS = 20


class KnownObjectError(TriangulationError, ValueError):
    """A known-object spec that cannot be read, or a cloud that does not fit it."""


@dataclass(frozen=True)
class KnownObject:
    """A gauge object: ``shape`` (sphere or cylinder) of ``diameter`` mm."""

    shape: str
    diameter: float

    @classmethod
    def parse(cls, text: str) -> KnownObject:
        """``sphere:DIAMETER`` or ``cylinder:DIAMETER`` (mm), e.g. ``sphere:25.4``."""
        shape, sep, value = str(text).partition(":")
        try:
            diameter = float(value)
        except ValueError:
            diameter = math.nan
        if not sep or shape not in SHAPES or not (math.isfinite(diameter) and diameter > 0):
            raise KnownObjectError(f"expected sphere:DIAMETER or cylinder:DIAMETER in mm (e.g. sphere:25.4), got {text!r}")
        return cls(shape, diameter)

    def __str__(self) -> str:
        return f"{self.shape}:{self.diameter:g}"


def _robust_keep(residuals: np.ndarray) -> np.ndarray:
    med = np.median(residuals)
    sigma = 1.4826 * np.median(np.abs(residuals - med))
    return np.abs(residuals - med) <= max(OUTLIER_SIGMAS * sigma, 1e-9)


def _sphere_residuals(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p - x[:3], axis=1) - x[3]


def _axis(x: np.ndarray) -> np.ndarray:
    a = np.array([x[0], x[1], 1.0])
    return a / np.linalg.norm(a)


def _cylinder_residuals(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    a = _axis(x)
    d = p - np.array([x[2], x[3], 0.0])
    return np.linalg.norm(d - np.outer(d @ a, a), axis=1) - x[4]


def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere (geometric distance; algebraic start): centre (3,), radius, mm."""
    from scipy.optimize import least_squares  # here: the configuration parses --check without scipy

    p = np.asarray(points, dtype=np.float64)
    a = np.c_[2 * p, np.ones(len(p))]
    sol = np.linalg.lstsq(a, (p**2).sum(axis=1), rcond=None)[0]
    r0 = math.sqrt(max(sol[3] + sol[:3] @ sol[:3], 1e-12))
    x = least_squares(_sphere_residuals, np.r_[sol[:3], r0], args=(p,), method="lm").x
    return x[:3], float(abs(x[3]))


def fit_cylinder(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares cylinder with its axis near z: a point of the axis at z = 0, the unit axis, the radius."""
    from scipy.optimize import least_squares

    p = np.asarray(points, dtype=np.float64)
    # start: the vertical axis through the least-squares circle of the points' (x, y)
    a = np.c_[2 * p[:, :2], np.ones(len(p))]
    sol = np.linalg.lstsq(a, (p[:, :2] ** 2).sum(axis=1), rcond=None)[0]
    r0 = math.sqrt(max(sol[2] + sol[:2] @ sol[:2], 1e-12))
    x = least_squares(_cylinder_residuals, np.r_[0.0, 0.0, sol[:2], r0], args=(p,), method="lm").x
    return np.array([x[2], x[3], 0.0]), _axis(x), float(abs(x[4]))


def check_known_object(points: np.ndarray, normals: np.ndarray | None, known: KnownObject) -> dict[str, Any]:
    """Fit ``known``'s shape to a scan's cloud; its fitted size and form error.

    Parameters
    ----------
    points : (N, 3) float
        The cloud, mm (turntable frame).
    normals : (N, 3) float, optional
        Its normals (a cylinder's side is picked by them; all points are used without).
    known : KnownObject

    Returns
    -------
    dict
        ``shape``, ``nominal_diameter_mm``, ``diameter_mm``, ``size_error_mm``,
        ``form_error_rms_mm``, ``form_error_pv_mm``, ``points`` (fitted), ``outliers``; a sphere's
        ``centre_mm``, a cylinder's ``axis`` and ``axis_tilt_deg``.
    """
    every = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(every).all(axis=1)
    pick = finite.copy()
    if known.shape == "cylinder" and normals is not None:
        pick &= np.abs(np.asarray(normals, dtype=np.float64).reshape(-1, 3)[:, 2]) < SIDE_COS
    p = every[pick]
    candidates = int(finite.sum())
    if len(p) < MIN_POINTS:
        raise KnownObjectError(f"check {known}: expected at least {MIN_POINTS} points of the object, got {len(p)}")
    keep = np.ones(len(p), dtype=bool)
    for _ in range(3):  # fit, drop the outliers, fit again
        if known.shape == "sphere":
            centre, radius = fit_sphere(p[keep])
            res = np.linalg.norm(p - centre, axis=1) - radius
        else:
            base, axis, radius = fit_cylinder(p[keep])
            d = p - base
            res = np.linalg.norm(d - np.outer(d @ axis, axis), axis=1) - radius
        new = _robust_keep(res)
        if np.array_equal(new, keep):
            break
        keep = new
    used = res[keep]
    out: dict[str, Any] = {
        "shape": known.shape, "nominal_diameter_mm": known.diameter, "diameter_mm": 2 * radius,
        "size_error_mm": 2 * radius - known.diameter, "form_error_rms_mm": float(np.sqrt(np.mean(used**2))),
        "form_error_pv_mm": float(used.max() - used.min()), "points": int(keep.sum()),
        "outliers": int((~keep).sum()), "not_on_the_shape": int(candidates - len(p)),
    }
    if known.shape == "sphere":
        out["centre_mm"] = np.round(centre, 4).tolist()
    else:
        out["axis"] = np.round(axis, 6).tolist()
        out["axis_tilt_deg"] = math.degrees(math.acos(min(1.0, abs(float(axis[2])))))
    return out
