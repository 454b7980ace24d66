"""The rig model: camera intrinsics, laser planes and the turntable pose, with a TOML round trip.

This is the contract shared by calibration (which estimates it), triangulation (which uses it) and
the simulators (which render from it). Conventions:

- Camera frame: OpenCV's (x right, y down, z forward), millimetres. Pixel centres sit at integer
  coordinates (column ``u``, row ``v``), as in OpenCV.
- Turntable frame: origin at the platform centre on the rotation axis, z up along the axis, mm.
  ``x_cam = R @ x_table + t``.
- Table angle: an object-frame point ``p`` (the object as it sat at angle 0) is at
  ``rotation_about_z(angle_deg) @ p`` in the turntable frame; positive angles turn
  counter-clockwise seen from above (right-handed about +z).
- Laser ``index`` is the firmware's ``T<n>``; its plane is ``n . x = d`` in the camera frame.

The TOML document::

    [camera]
    width = 960
    height = 1280
    matrix = [[1430.0, 0.0, 480.0], [0.0, 1430.0, 640.0], [0.0, 0.0, 1.0]]
    distortion = [0.0, 0.0, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3 (4, 5, 8, 12 or 14 values)

    [[laser]]
    index = 1
    plane = [nx, ny, nz, d]

    [platform]
    rotation = [[...], [...], [...]]
    translation = [tx, ty, tz]
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.toml_files import parse_toml, read_toml
from lasersurf.triangulation.errors import TriangulationError

UNIT_TOLERANCE = 1e-6
"""Largest accepted deviation of a normal's length, or of R^T R, from the identity."""

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)
"""Distortion vector lengths that OpenCV accepts."""

UNDISTORT_ROUNDS = (10, 40, 100)
"""Fixed-point iterations of ``cv2.undistortPoints`` in each round of :meth:`CameraModel.rays`: every
pixel gets the first count, the pixels whose ray does not yet project back onto them the next."""

UNDISTORT_TOLERANCE_PX = 1e-9
"""Reprojection error (pixels) within which an inverted pixel position has converged."""


class RigModelError(TriangulationError, ValueError):
    """A rig model (or its TOML file) is malformed or physically invalid."""


def _floats(value: Any, key: str, length: int) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise RigModelError(f"{key}: expected a list of {length} numbers, got {value!r}") from None
    if len(out) != length:
        raise RigModelError(f"{key}: expected {length} numbers, got {len(out)}")
    if not all(math.isfinite(x) for x in out):
        raise RigModelError(f"{key}: expected finite numbers, got {list(out)}")
    return out


def _matrix(value: Any, key: str) -> tuple[tuple[float, float, float], ...]:
    try:
        rows = list(value)
    except TypeError:
        raise RigModelError(f"{key}: expected a 3 x 3 list of numbers, got {value!r}") from None
    if len(rows) != 3:
        raise RigModelError(f"{key}: expected 3 rows, got {len(rows)}")
    return tuple(_floats(r, f"{key}[{i}]", 3) for i, r in enumerate(rows))  # type: ignore[misc]


def _int(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise RigModelError(f"{key}: expected an integer, got {value!r}")
    return int(value)


def _table(doc: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    if key not in doc:
        raise RigModelError(f"[{key}]: missing table")
    value = doc[key]
    if not isinstance(value, Mapping):
        raise RigModelError(f"[{key}]: expected a table, got {type(value).__name__}")
    return value


def _need(table: Mapping[str, Any], section: str, key: str) -> Any:
    if key not in table:
        raise RigModelError(f"{section}.{key}: missing")
    return table[key]


def rotation_about_z(angle_deg: float) -> np.ndarray:
    """Rotation matrix of the table turned by ``angle_deg`` (right-handed about +z).

    Returns
    -------
    (3, 3) float
    """
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV lens distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels (the Ciclop camera is portrait: width < height).
    matrix : 3 x 3 tuple of float
        Intrinsic matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (a skew term is allowed).
    distortion : tuple of float
        OpenCV coefficients ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]``.
    """

    width: int
    height: int
    matrix: tuple[tuple[float, float, float], ...]
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise RigModelError(f"camera.{key}: expected a positive integer, got {value!r}")
        m = _matrix(self.matrix, "camera.matrix")
        object.__setattr__(self, "matrix", m)
        if m[0][0] <= 0 or m[1][1] <= 0:
            raise RigModelError(f"camera.matrix: expected positive focal lengths, got fx={m[0][0]}, fy={m[1][1]}")
        if m[1][0] != 0 or m[2] != (0.0, 0.0, 1.0):
            raise RigModelError(f"camera.matrix: expected rows 2-3 to be [0, fy, cy], [0, 0, 1], got {m[1]}, {m[2]}")
        dist = tuple(self.distortion)
        if len(dist) not in DISTORTION_LENGTHS:
            raise RigModelError(f"camera.distortion: expected 4, 5, 8, 12 or 14 numbers, got {len(dist)}")
        object.__setattr__(self, "distortion", _floats(dist, "camera.distortion", len(dist)))

    @property
    def fx(self) -> float:
        return self.matrix[0][0]

    @property
    def fy(self) -> float:
        return self.matrix[1][1]

    @property
    def cx(self) -> float:
        return self.matrix[0][2]

    @property
    def cy(self) -> float:
        return self.matrix[1][2]

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the customary name
        """(3, 3) float intrinsic matrix."""
        return np.array(self.matrix, dtype=np.float64)

    @property
    def dist(self) -> np.ndarray:
        """(k,) float distortion coefficients."""
        return np.array(self.distortion, dtype=np.float64)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project camera-frame points to distorted pixel positions (``cv2.projectPoints``).

        Parameters
        ----------
        points : (N, 3) float
            Camera frame, mm, in front of the camera (z > 0).

        Returns
        -------
        (N, 2) float
            Pixel positions (column, row).
        """
        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if len(pts) == 0:
            return np.zeros((0, 2))
        px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return px.reshape(-1, 2)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit ray directions (camera frame) through distorted pixel positions.

        Inverts the distortion with OpenCV's fixed-point iteration (``cv2.undistortPoints``), run
        until the ray projects back onto its pixel (:meth:`distort`, within
        :data:`UNDISTORT_TOLERANCE_PX`): :data:`UNDISTORT_ROUNDS` iterations, the longer rounds for
        the pixels not yet there (OpenCV's default of 5 is too coarse for strong distortion; its
        own convergence test reprojects every pixel at every iteration, several times slower).

        Parameters
        ----------
        pixels : (N, 2) float
            Pixel positions (column, row).

        Returns
        -------
        (N, 3) float
            Unit directions with positive z.
        """
        px = np.ascontiguousarray(np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2))
        if len(px) == 0:
            return np.zeros((0, 3))
        x = np.empty(len(px))
        y = np.empty(len(px))
        todo = np.arange(len(px))
        for count in UNDISTORT_ROUNDS:
            part = px if len(todo) == len(px) else px[todo]
            found = cv2.undistortPoints(part, self.K, self.dist, criteria=(cv2.TERM_CRITERIA_COUNT, count, 0.0))
            found = found.reshape(-1, 2).T
            x[todo], y[todo] = found
            u, v = self.distort(found[0], found[1])
            wanted = part.reshape(-1, 2).T
            error2 = (u - wanted[0]) ** 2 + (v - wanted[1]) ** 2
            todo = todo[~(error2 <= UNDISTORT_TOLERANCE_PX**2)]
            if len(todo) == 0:
                break
        inverse = 1.0 / np.sqrt(x * x + y * y + 1.0)
        return np.column_stack([x * inverse, y * inverse, inverse])

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions of normalised image coordinates (``x / z, y / z``): OpenCV's model as
        ``cv2.projectPoints`` applies it (radial, rational, tangential and thin-prism terms; the
        tilted-sensor terms, when not zero, by ``cv2.projectPoints`` itself), in numpy.

        Parameters
        ----------
        x, y : (N,) float

        Returns
        -------
        u, v : (N,) float
            Pixel positions (column, row).
        """
        k = np.zeros(14)
        k[: len(self.distortion)] = self.distortion
        if k[12] != 0.0 or k[13] != 0.0:
            px, _ = cv2.projectPoints(np.column_stack([x, y, np.ones(len(x))]), np.zeros(3), np.zeros(3), self.K, self.dist)
            return px[:, 0, 0], px[:, 0, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]))
        if k[5:8].any():
            radial /= 1.0 + r2 * (k[5] + r2 * (k[6] + r2 * k[7]))
        xd, yd = x * radial, y * radial
        if k[2:4].any():
            xy2 = 2.0 * x * y
            xd += k[2] * xy2 + k[3] * (r2 + 2.0 * x * x)
            yd += k[2] * (r2 + 2.0 * y * y) + k[3] * xy2
        if k[8:12].any():
            r4 = r2 * r2
            xd += k[8] * r2 + k[9] * r4
            yd += k[10] * r2 + k[11] * r4
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "matrix": [list(r) for r in self.matrix],
            "distortion": list(self.distortion),
        }

    @classmethod
    def from_dict(cls, table: Mapping[str, Any]) -> CameraModel:
        return cls(
            width=_int(_need(table, "camera", "width"), "camera.width"),
            height=_int(_need(table, "camera", "height"), "camera.height"),
            matrix=_matrix(_need(table, "camera", "matrix"), "camera.matrix"),
            distortion=tuple(_need(table, "camera", "distortion")),
        )


    def to_toml_string(self) -> str:
        """The ``[camera]`` table of the rig model's TOML format, alone (``camera.toml``)."""
        lines = ["# lasersurf camera intrinsics (the [camera] table of a rig model)", "", "[camera]", *self._toml_lines()]
        return "\n".join(lines) + "\n"

    def _toml_lines(self) -> list[str]:
        cam = self.to_dict()
        return [f"{k} = {_toml_value(cam[k])}" for k in ("width", "height", "matrix", "distortion")]

    def to_toml(self, path: str | Path) -> Path:
        """Write ``camera.toml`` (atomically); returns its path."""
        path = Path(path)
        with atomic_write(path, text=True) as fh:
            fh.write(self.to_toml_string())
        return path

    @classmethod
    def from_toml(cls, path: str | Path) -> CameraModel:
        """The ``[camera]`` table of a camera or rig model TOML file (``camera.toml``, ``rig.toml``)."""
        doc = _read_toml(path)
        if not isinstance(doc.get("camera"), dict):
            raise RigModelError(f"{path}: expected a [camera] table (a rig.toml or camera.toml of lasersurf calibrate)")
        try:
            return cls.from_dict(doc["camera"])
        except RigModelError as exc:
            raise RigModelError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class LaserPlane:
    """One laser's light sheet as a plane ``normal . x = d`` in the camera frame (mm).

    Parameters
    ----------
    index : int
        The firmware's laser number (``T<index>``), >= 0.
    normal : (3,) tuple of float
        Unit normal.
    d : float
        Signed distance of the plane from the camera centre along ``normal``, mm.
    """

    index: int
    normal: tuple[float, float, float]
    d: float

    def __post_init__(self) -> None:
        key = f"laser[{self.index}]"
        if isinstance(self.index, bool) or not isinstance(self.index, (int, np.integer)) or self.index < 0:
            raise RigModelError(f"laser.index: expected a non-negative integer, got {self.index!r}")
        n = _floats(self.normal, f"{key}.plane[0:3]", 3)
        object.__setattr__(self, "normal", n)
        d = float(self.d)
        if not math.isfinite(d):
            raise RigModelError(f"{key}.plane[3]: expected a finite offset d, got {d}")
        object.__setattr__(self, "d", d)
        norm = math.sqrt(sum(x * x for x in n))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            raise RigModelError(f"{key}.plane: expected a unit normal, got |n| = {norm:.9g}")

    @classmethod
    def through(cls, index: int, normal: Sequence[float] | np.ndarray, point: Sequence[float] | np.ndarray) -> LaserPlane:
        """The plane with the (not necessarily unit) ``normal`` through ``point`` (camera frame)."""
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        return cls(index=index, normal=tuple(n.tolist()), d=float(n @ np.asarray(point, dtype=np.float64)))

    @property
    def plane(self) -> np.ndarray:
        """(4,) float ``[nx, ny, nz, d]``."""
        return np.array([*self.normal, self.d])

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance ``n . x - d`` of camera-frame points (N, 3) to the plane, (N,) mm."""
        return np.asarray(points, dtype=np.float64) @ np.array(self.normal) - self.d

    def intersect(self, directions: np.ndarray) -> np.ndarray:
        """Points where rays from the camera centre meet the plane.

        Parameters
        ----------
        directions : (N, 3) float
            Ray directions in the camera frame.

        Returns
        -------
        (N, 3) float
            Camera-frame points, NaN where a ray is parallel to the plane or meets it behind the camera.
        """
        dirs = np.asarray(directions, dtype=np.float64)
        denom = dirs @ np.array(self.normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = self.d / denom
        s = np.where((np.abs(denom) > 1e-12) & (s > 0), s, np.nan)
        return dirs * s[:, None]

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "plane": [*self.normal, self.d]}

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], position: int = 0) -> LaserPlane:
        section = f"laser[{position}]"
        index = _int(_need(table, section, "index"), f"{section}.index")
        plane = _floats(_need(table, section, "plane"), f"laser[{index}].plane", 4)
        return cls(index=index, normal=plane[:3], d=plane[3])  # type: ignore[arg-type]


@dataclass(frozen=True)
class PlatformPose:
    """The turntable frame in the camera frame: ``x_cam = rotation @ x_table + translation``.

    Parameters
    ----------
    rotation : 3 x 3 tuple of float
        A proper rotation (orthonormal, determinant +1).
    translation : (3,) tuple of float
        The platform centre in the camera frame, mm.
    """

    rotation: tuple[tuple[float, float, float], ...]
    translation: tuple[float, float, float]

    def __post_init__(self) -> None:
        r = _matrix(self.rotation, "platform.rotation")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", _floats(self.translation, "platform.translation", 3))
        m = np.array(r)
        err = float(np.abs(m.T @ m - np.eye(3)).max())
        if err > UNIT_TOLERANCE:
            raise RigModelError(f"platform.rotation: expected an orthonormal matrix, got |R^T R - I| = {err:.3g}")
        det = float(np.linalg.det(m))
        if det < 0:
            raise RigModelError(f"platform.rotation: expected a proper rotation (det +1), got det = {det:.6g}")

    @property
    def R(self) -> np.ndarray:  # noqa: N802
        """(3, 3) float rotation."""
        return np.array(self.rotation, dtype=np.float64)

    @property
    def t(self) -> np.ndarray:
        """(3,) float translation, mm."""
        return np.array(self.translation, dtype=np.float64)

    @property
    def axis(self) -> np.ndarray:
        """(3,) float the turntable's up axis in the camera frame."""
        return self.R[:, 2].copy()

    def to_camera(self, points: np.ndarray, angle_deg: float = 0.0) -> np.ndarray:
        """Camera-frame positions of object-frame points with the table at ``angle_deg``.

        Parameters
        ----------
        points : (N, 3) float
            Object frame (the turntable frame at angle 0), mm.

        Returns
        -------
        (N, 3) float
        """
        m = self.R @ rotation_about_z(angle_deg)
        return np.asarray(points, dtype=np.float64) @ m.T + self.t

    def to_table(self, points: np.ndarray, angle_deg: float = 0.0) -> np.ndarray:
        """Object-frame positions of camera-frame points seen with the table at ``angle_deg``.

        With ``angle_deg = 0`` this is the turntable frame. Inverse of :meth:`to_camera`.
        """
        m = self.R @ rotation_about_z(angle_deg)
        return (np.asarray(points, dtype=np.float64) - self.t) @ m

    def to_dict(self) -> dict[str, Any]:
        return {"rotation": [list(r) for r in self.rotation], "translation": list(self.translation)}

    @classmethod
    def from_dict(cls, table: Mapping[str, Any]) -> PlatformPose:
        return cls(
            rotation=_matrix(_need(table, "platform", "rotation"), "platform.rotation"),
            translation=_floats(_need(table, "platform", "translation"), "platform.translation", 3),  # type: ignore[arg-type]
        )


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # shortest round-trip form, always valid TOML (1.0, 1e-05, ...)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


@dataclass(frozen=True)
class RigModel:
    """Camera, laser planes and turntable pose of one scanner.

    Parameters
    ----------
    camera : CameraModel
    lasers : tuple of LaserPlane
        At least one; distinct indices.
    platform : PlatformPose
    """

    camera: CameraModel
    lasers: tuple[LaserPlane, ...]
    platform: PlatformPose

    def __post_init__(self) -> None:
        lasers = tuple(self.lasers)
        object.__setattr__(self, "lasers", lasers)
        if not lasers:
            raise RigModelError("laser: expected at least one [[laser]] table, got none")
        indices = [laser.index for laser in lasers]
        if len(set(indices)) != len(indices):
            raise RigModelError(f"laser.index: expected distinct indices, got {indices}")

    def laser(self, index: int) -> LaserPlane:
        """The laser with firmware index ``index``."""
        for laser in self.lasers:
            if laser.index == index:
                return laser
        raise RigModelError(f"laser.index: no laser {index} in this rig (have {[l.index for l in self.lasers]})")

    @property
    def laser_indices(self) -> tuple[int, ...]:
        return tuple(laser.index for laser in self.lasers)

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit camera-frame ray directions (N, 3) through distorted pixels (N, 2)."""
        return self.camera.rays(pixels)

    def project_table_points(self, points: np.ndarray, angle_deg: float = 0.0) -> np.ndarray:
        """Distorted pixel positions (N, 2) of object-frame points (N, 3) at table angle ``angle_deg``."""
        return self.camera.project(self.platform.to_camera(points, angle_deg))

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera": self.camera.to_dict(),
            "laser": [laser.to_dict() for laser in self.lasers],
            "platform": self.platform.to_dict(),
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> RigModel:
        """Build and validate from a document shaped like the TOML file."""
        if not isinstance(doc, Mapping):
            raise RigModelError(f"rig model: expected a table, got {type(doc).__name__}")
        camera = CameraModel.from_dict(_table(doc, "camera"))
        lasers_doc = doc.get("laser")
        if lasers_doc is None:
            raise RigModelError("[[laser]]: missing (expected one table per laser)")
        if not isinstance(lasers_doc, list) or not all(isinstance(x, Mapping) for x in lasers_doc):
            raise RigModelError(f"[[laser]]: expected an array of tables, got {type(lasers_doc).__name__}")
        lasers = tuple(LaserPlane.from_dict(t, i) for i, t in enumerate(lasers_doc))
        platform = PlatformPose.from_dict(_table(doc, "platform"))
        return cls(camera=camera, lasers=lasers, platform=platform)

    def to_toml_string(self) -> str:
        """The TOML document (written by hand; floats in shortest round-trip form)."""
        lines = ["# lasersurf rig model: camera frame x right, y down, z forward; mm", "", "[camera]"]
        lines += self.camera._toml_lines()
        for laser in self.lasers:
            lines += ["", "[[laser]]", f"index = {laser.index}", f"plane = {_toml_value(laser.to_dict()['plane'])}"]
        plat = self.platform.to_dict()
        lines += ["", "[platform]", f"rotation = {_toml_value(plat['rotation'])}"]
        lines += [f"translation = {_toml_value(plat['translation'])}", ""]
        return "\n".join(lines)

    @classmethod
    def from_toml_string(cls, text: str, source: str = "<string>") -> RigModel:
        """Parse and validate a TOML document; errors name ``source``."""
        doc = parse_toml(text, source=source, error=RigModelError)
        try:
            return cls.from_dict(doc)
        except RigModelError as exc:
            raise RigModelError(f"{source}: {exc}") from None

    def to_toml(self, path: str | Path) -> Path:
        """Write the TOML file; returns its path."""
        path = Path(path)
        with atomic_write(path, text=True) as fh:
            fh.write(self.to_toml_string())
        return path

    @classmethod
    def from_toml(cls, path: str | Path) -> RigModel:
        """Read and validate a TOML file; any problem raises :class:`RigModelError` naming the file."""
        path = Path(path)
        doc = _read_toml(path)
        try:
            return cls.from_dict(doc)
        except RigModelError as exc:
            raise RigModelError(f"{path}: {exc}") from None


def _read_toml(path: str | Path) -> dict[str, Any]:
    return read_toml(path, error=RigModelError, what="rig model or camera calibration")


def read_calibration(path: str | Path) -> tuple[CameraModel, RigModel | None]:
    """The camera of a ``camera.toml`` or ``rig.toml``, and the whole rig model when the file holds
    lasers or a platform (None for a camera alone)."""
    camera = CameraModel.from_toml(path)
    doc = _read_toml(path)
    if "laser" not in doc and "platform" not in doc:
        return camera, None
    try:
        return camera, RigModel.from_dict(doc)
    except RigModelError as exc:
        raise RigModelError(f"{path}: {exc}") from None
