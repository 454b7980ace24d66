"""Calibration targets: chessboard and ChArUco boards as textured planes at any pose.

A target's local frame: x along the pattern's columns, y along its rows (down the printed image),
z = x cross y (into the board, away from a viewer who reads it), mm, z = 0 on the printed face.
``object_points`` are the corners in that frame in OpenCV's conventions: for a chessboard the inner
corners row by row from the first one, which is the origin (as ``cv2.findChessboardCorners``
orders them up to its usual ambiguity); for ChArUco ``board.getChessboardCorners()``, origin at the
board's outer top-left corner, indexed by ChArUco id.

Place a target held freely with :func:`held` (pose in the camera frame) or standing on the
turntable with :func:`standing` (it turns with the table and the lasers cross it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.scene import ImageAlbedo, PlacedSurface, Surface

TEXELS_PER_MM = 10.0
"""Texture resolution of generated targets."""


class TargetError(SimulatorError, ValueError):
    """A target cannot be built as asked."""


@dataclass(frozen=True, eq=False)
class Target:
    """A printed calibration pattern on a rigid plate.

    Attributes
    ----------
    kind : str
        ``"chessboard"`` or ``"charuco"``.
    surface : Surface
        The plate (two triangles) with the pattern as texture, in the target frame.
    object_points : (M, 3) float
        Corner positions in the target frame, mm.
    pattern_size : (int, int)
        Chessboard: inner corners per row and per column (``cv2.findChessboardCorners``'s
        ``patternSize``); ChArUco: squares (x, y).
    size : (float, float)
        Plate width and height, mm (the plate spans local [x0, x0 + w] x [y0, y0 + h]).
    board : cv2.aruco.CharucoBoard or None
    """

    kind: str
    surface: Surface
    object_points: np.ndarray
    pattern_size: tuple[int, int]
    size: tuple[float, float]
    origin: tuple[float, float]
    board: object = None

    @property
    def centre(self) -> np.ndarray:
        """(3,) float centre of the plate in the target frame."""
        return np.array([self.origin[0] + self.size[0] / 2, self.origin[1] + self.size[1] / 2, 0.0])

    @property
    def bottom(self) -> float:
        """Local y of the plate's bottom edge (largest y)."""
        return self.origin[1] + self.size[1]


def _plate(name: str, texture: np.ndarray, origin: tuple[float, float], samples: int) -> tuple[Surface, tuple[float, float]]:
    h_px, w_px = texture.shape[:2]
    w, h = w_px / TEXELS_PER_MM, h_px / TEXELS_PER_MM
    x0, y0 = origin
    verts = np.array([[x0, y0, 0.0], [x0 + w, y0, 0.0], [x0 + w, y0 + h, 0.0], [x0, y0 + h, 0.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    albedo = ImageAlbedo(texture, TEXELS_PER_MM, samples, origin=(x0, y0))
    return Surface(name, verts, tris, albedo, smooth=False), (w, h)


def _grey(img: np.ndarray, black: float, white: float) -> np.ndarray:
    g = img.astype(np.float32) / 255.0
    g = black + (white - black) * g
    return np.repeat(g[..., None], 3, axis=2)


def chessboard(inner: tuple[int, int] = (9, 6), square: float = 12.0, *, margin: float | None = None,
               black: float = 0.05, white: float = 0.9, samples: int = 4, name: str = "chessboard") -> Target:
    """A chessboard with ``inner`` = (corners per row, corners per column) and ``square`` mm squares.

    The plate adds a white ``margin`` (default one square) around the (inner + 1) squares.
    """
    cols, rows = inner
    if cols < 2 or rows < 2 or square <= 0:
        raise TargetError(f"chessboard: expected >= 2 x 2 inner corners and a positive square, got {inner}, {square}")
    margin = square if margin is None else margin
    sq_px = square * TEXELS_PER_MM
    m_px = int(round(margin * TEXELS_PER_MM))
    if abs(sq_px - round(sq_px)) > 1e-9:
        raise TargetError(f"chessboard: square must be a multiple of {1 / TEXELS_PER_MM} mm, got {square}")
    sq_px = int(round(sq_px))
    ii, jj = np.meshgrid(np.arange((cols + 1) * sq_px) // sq_px, np.arange((rows + 1) * sq_px) // sq_px)
    board = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
    board = cv2.copyMakeBorder(board, m_px, m_px, m_px, m_px, cv2.BORDER_CONSTANT, value=255)
    origin = (-square - m_px / TEXELS_PER_MM, -square - m_px / TEXELS_PER_MM)  # first inner corner at (0, 0)
    surface, size = _plate(name, _grey(board, black, white), origin, samples)
    jj, ii = np.mgrid[0:rows, 0:cols]
    obj = np.column_stack([ii.ravel() * square, jj.ravel() * square, np.zeros(rows * cols)])
    return Target("chessboard", surface, obj, (cols, rows), size, origin)


def charuco(squares: tuple[int, int] = (7, 5), square: float = 15.0, marker: float = 11.0, *,
            dictionary: int = cv2.aruco.DICT_5X5_100, margin: float = 8.0, black: float = 0.05,
            white: float = 0.9, samples: int = 4, name: str = "charuco") -> Target:
    """A ChArUco board (``cv2.aruco.CharucoBoard``) of ``squares`` = (x, y) squares."""
    board = cv2.aruco.CharucoBoard(squares, square, marker, cv2.aruco.getPredefinedDictionary(dictionary))
    w_px = int(round(squares[0] * square * TEXELS_PER_MM))
    h_px = int(round(squares[1] * square * TEXELS_PER_MM))
    img = board.generateImage((w_px, h_px), marginSize=0, borderBits=1)
    m_px = int(round(margin * TEXELS_PER_MM))
    img = cv2.copyMakeBorder(img, m_px, m_px, m_px, m_px, cv2.BORDER_CONSTANT, value=255)
    origin = (-m_px / TEXELS_PER_MM, -m_px / TEXELS_PER_MM)
    surface, size = _plate(name, _grey(img, black, white), origin, samples)
    obj = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    return Target("charuco", surface, obj, tuple(squares), size, origin, board)


def rotation_from_rvec(rvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from an OpenCV rotation vector (3,)."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return r


def held(target: Target, rvec: np.ndarray, tvec: np.ndarray) -> PlacedSurface:
    """The target held freely: ``x_cam = R(rvec) x_target + tvec`` (as ``cv2.solvePnP`` reports)."""
    return PlacedSurface(target.surface, rotation_from_rvec(rvec), np.asarray(tvec, dtype=np.float64), on_turntable=False)


def standing_pose(target: Target, *, offset: float = 0.0, lift: float = 0.0, turn_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pose of a target standing upright on the platform (target -> object frame).

    At table angle 0 (and ``turn_deg`` 0) the printed face looks at the camera (turntable -y).
    The plate is centred on the axis in x, its bottom edge ``lift`` mm above the platform, its
    face ``offset`` mm from the axis (positive: toward the camera).

    Returns
    -------
    rotation : (3, 3) float
    translation : (3,) float
        ``x_object = rotation @ x_target + translation``.
    """
    # target x -> object +x, target y (down the print) -> object -z, target z -> object +y
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    a = math.radians(turn_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rot = rz @ base
    c = target.centre
    # centre of the bottom edge goes to (0, -offset, lift) before the turn
    anchor = np.array([c[0], target.bottom, 0.0])
    trans = rz @ (np.array([0.0, -offset, lift]) - base @ anchor)
    return rot, trans


def standing(target: Target, *, offset: float = 0.0, lift: float = 0.0, turn_deg: float = 0.0) -> PlacedSurface:
    """The target standing on the turntable (see :func:`standing_pose`); it turns with the table."""
    rot, trans = standing_pose(target, offset=offset, lift=lift, turn_deg=turn_deg)
    return PlacedSurface(target.surface, rot, trans, on_turntable=True)
