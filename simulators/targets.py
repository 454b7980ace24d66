"""Calibration targets: chessboard and ChArUco boards as textured planes at any pose.

A target's local frame: x along the pattern's columns, y along its rows (down the printed image),
z = x cross y (into the board, away from a viewer who reads it), mm, z = 0 on the printed face.
``object_points`` are the corners in that frame in OpenCV's conventions: for a chessboard the inner
corners row by row from the first one, which is the origin (as ``cv2.findChessboardCorners``
orders them up to its usual ambiguity); for ChArUco ``board.getChessboardCorners()``, origin at the
board's outer top-left corner, indexed by ChArUco id.

Place a target held freely with :func:`held` (pose in the camera frame) or standing on the
turntable with :func:`standing` (it turns with the table and the lasers cross it).
:func:`held_view_poses` plans the held poses of an intrinsics calibration (its tilt schedule a
parameter) and :func:`held_views` renders them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import ImageAlbedo, PlacedSurface, Scene, Surface
from lasersurf.simulators.simrig import SimulatedRig
from lasersurf.triangulation.rig import CameraModel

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
    board: np.ndarray = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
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
    return Target("charuco", surface, obj, (squares[0], squares[1]), size, origin, board)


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


# ---------------------------------------------------------------------------------------------- held views


@dataclass(frozen=True)
class RandomTilts:
    """Tilt schedule: every view tilted by a uniform random angle in ``[lo_deg, hi_deg]`` about a
    uniformly random in-plane axis (the plan ``lasersurf calibrate --simulate`` renders)."""

    lo_deg: float = 15.0
    hi_deg: float = 45.0

    def __call__(self, view: int, rng: np.random.Generator) -> tuple[float, float]:
        """(axis direction, tilt), radians, of view ``view``."""
        phi = rng.uniform(0.0, 2 * np.pi)
        return phi, math.radians(rng.uniform(self.lo_deg, self.hi_deg))


@dataclass(frozen=True)
class CycledTilts:
    """Tilt schedule: view ``i`` tilted by ``tilts_deg[i % len(tilts_deg)]`` about an in-plane axis
    turned by the golden angle from view to view (+- 0.2 rad), so every plan tilts the board both
    ways about both image axes."""

    tilts_deg: tuple[float, ...] = (45.0, 30.0, 40.0, 20.0)

    def __call__(self, view: int, rng: np.random.Generator) -> tuple[float, float]:
        """(axis direction, tilt), radians, of view ``view``."""
        phi = view * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(-0.2, 0.2)
        return phi, math.radians(self.tilts_deg[view % len(self.tilts_deg)])


TiltSchedule = Callable[[int, np.random.Generator], tuple[float, float]]


def held_view_poses(camera: CameraModel, target: Target, views: int, *, rng: int | np.random.Generator | None = None,
                    tilts: TiltSchedule = RandomTilts(), depth: tuple[float, float] = (230.0, 330.0),
                    margin: float = 8.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses of a board held in front of the camera that together cover the image, out to the corners.

    View ``i`` aims at a cell of a ceil(sqrt(views))^2 grid over the image, at a random depth,
    tilted as ``tilts`` says and spun by up to 20 deg; the board is then slid (same depth) until
    its whole plate is inside the image with ``margin`` px to spare. A view that cannot be placed
    in 100 draws is left out.

    Parameters
    ----------
    camera : CameraModel
        Image size and ``K`` (distortion is ignored when placing).
    target : Target
    views : int
        Number of views asked for.
    rng : int, Generator or None
        Seed or generator of the random depths, tilts and spins.
    tilts : callable
        ``tilts(i, rng) -> (axis direction, tilt)`` in radians: :class:`RandomTilts` (default) or
        :class:`CycledTilts`.
    depth : (float, float)
        Range of the board centre's depth, mm.
    margin : float
        Pixels between the plate and the image border.

    Returns
    -------
    list of (rvec (3,), tvec (3,))
        ``x_cam = R(rvec) x_target + tvec`` (mm), as :func:`held` takes them.
    """
    rng = np.random.default_rng(rng)
    k = camera.K
    w, h = camera.width, camera.height
    x0, y0 = target.origin
    sw, sh = target.size
    plate = np.array([[x0, y0, 0.0], [x0 + sw, y0, 0.0], [x0 + sw, y0 + sh, 0.0], [x0, y0 + sh, 0.0]])
    g = int(np.ceil(np.sqrt(views)))

    def place(r: np.ndarray, u: float, v: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        ray = np.linalg.solve(k, [u, v, 1.0])
        t = ray * z / ray[2] - r @ target.centre
        p = plate @ r.T + t
        return t, p[:, :2] / p[:, 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]

    poses = []
    for i in range(views):
        fu, fv = ((i % g) + 0.5) / g, ((i // g) % g + 0.5) / g
        for _ in range(100):
            u, v = (0.05 + 0.9 * fu) * w, (0.05 + 0.9 * fv) * h
            z = rng.uniform(*depth)
            phi, tilt = tilts(i, rng)
            spin = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(rng.uniform(-20.0, 20.0))]))[0]
            r = cv2.Rodrigues(np.array([np.cos(phi), np.sin(phi), 0.0]) * tilt)[0] @ spin
            for _ in range(4):
                _, pix = place(r, u, v, z)
                u += max(0.0, margin - pix[:, 0].min()) - max(0.0, pix[:, 0].max() - (w - 1 - margin))
                v += max(0.0, margin - pix[:, 1].min()) - max(0.0, pix[:, 1].max() - (h - 1 - margin))
            t, pix = place(r, u, v, z)
            lo, hi = margin / 2, np.array([w - 1, h - 1]) - margin / 2
            if (pix >= lo).all() and (pix <= hi).all():
                poses.append((cv2.Rodrigues(r)[0].ravel(), t))
                break
    return poses


HELD_EXPOSURE = 4.0
"""Held calibration views are exposed this many times longer than scan frames."""


def held_views(sim: SimulatedRig, target: Target, views: int, *, rng: int | np.random.Generator | None = None,
               tilts: TiltSchedule = RandomTilts(), exposure: float = HELD_EXPOSURE) -> list[np.ndarray]:
    """Frames of ``target`` held in front of the simulated camera (nothing else in view).

    The poses are :func:`held_view_poses`'s; the same generator then draws the sensor noise.

    Parameters
    ----------
    sim : SimulatedRig
    target : Target
    views : int
    rng : int, Generator or None
        Seed or generator of the poses and the noise.
    tilts : callable
        The tilt schedule (see :func:`held_view_poses`).
    exposure : float
        Exposure as a multiple of the rig's scan exposure.

    Returns
    -------
    list of (H, W, 3) uint8
        BGR frames, one per placed view.
    """
    rng = np.random.default_rng(rng)
    frames = []
    for rvec, tvec in held_view_poses(sim.rig.camera, target, views, rng=rng, tilts=tilts):
        renderer = Renderer(Scene(object=None, platform=None, background=None, extras=(held(target, rvec, tvec),)), sim)
        frames.append(renderer.expose(renderer.render_linear(0.0), rng, exposure=exposure * sim.params.exposure))
    return frames
