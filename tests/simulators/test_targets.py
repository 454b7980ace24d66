"""Calibration targets: OpenCV finds them and solvePnP recovers the pose they were rendered at."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, sphere
from lasersurf.simulators.simrig import SimulatedRig, ciclop
from lasersurf.simulators.targets import (
    CycledTilts,
    RandomTilts,
    Target,
    TargetError,
    charuco,
    chessboard,
    held,
    held_view_poses,
    standing,
    standing_pose,
)
from lasersurf.triangulation.rig import rotation_about_z

POSES = [np.array([0.25, -0.35, 0.05]), np.array([-0.3, 0.4, 0.1])]


@pytest.fixture(scope="module")
def rig() -> SimulatedRig:
    return ciclop(noise_sigma=0.0)  # full 960 x 1280: calibration uses the real resolution


def pose_error(r_true: np.ndarray, t_true: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> tuple[float, float]:
    r = cv2.Rodrigues(rvec)[0]
    angle = np.degrees(np.arccos(np.clip((np.trace(r.T @ r_true) - 1) / 2, -1.0, 1.0)))
    return float(angle), float(np.linalg.norm(tvec.ravel() - t_true))


def find_corners(target: Target, image: np.ndarray, rig: SimulatedRig) -> tuple[np.ndarray, np.ndarray]:
    """(object points (M, 3), image points (M, 2)) found by OpenCV."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if target.kind == "chessboard":
        ok, corners = cv2.findChessboardCorners(grey, target.pattern_size)
        assert ok
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        corners = cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1), crit).reshape(-1, 2)
        return target.object_points, corners
    corners, ids, _, _ = cv2.aruco.CharucoDetector(target.board).detectBoard(grey)
    assert ids is not None and len(ids) == len(target.object_points)
    return target.object_points[ids.ravel()], corners.reshape(-1, 2)


def orient_like(obj: np.ndarray, img: np.ndarray, projected: np.ndarray) -> np.ndarray:
    """Resolve findChessboardCorners' start-corner ambiguity against the true projection."""
    if np.linalg.norm(img[0] - projected[0]) > np.linalg.norm(img[0] - projected[-1]):
        return img[::-1].copy()
    return img


@pytest.mark.parametrize("make", [chessboard, charuco], ids=["chessboard", "charuco"])
@pytest.mark.parametrize("pose", range(len(POSES)))
def test_held_target_pose_is_recovered(rig: SimulatedRig, make, pose: int) -> None:
    target = make()
    rvec = POSES[pose]
    r_true = cv2.Rodrigues(rvec)[0]
    t_true = np.array([5.0, 15.0, 260.0]) - r_true @ target.centre
    frame = Renderer(Scene(object=None, extras=(held(target, rvec, t_true),)), rig).render(0.0)
    cam = rig.rig.camera
    obj, img = find_corners(target, frame, rig)
    projected = cv2.projectPoints(obj, rvec, t_true, cam.K, cam.dist)[0].reshape(-1, 2)
    img = orient_like(obj, img, projected)
    assert np.sqrt(np.mean((img - projected) ** 2)) < 0.1
    ok, rv, tv = cv2.solvePnP(obj, img, cam.K, cam.dist)
    assert ok
    angle, shift = pose_error(r_true, t_true, rv, tv)
    assert angle < 0.05 and shift < 0.1, (angle, shift)


@pytest.mark.parametrize("make", [chessboard, charuco], ids=["chessboard", "charuco"])
def test_standing_target_turns_with_the_table_and_lasers_cross_it(rig: SimulatedRig, make) -> None:
    target = make()
    renderer = Renderer(Scene(object=None, extras=(standing(target, offset=5.0, lift=2.0),)), rig)
    rot, trans = standing_pose(target, offset=5.0, lift=2.0)
    plat = rig.rig.platform
    cam = rig.rig.camera
    angle = 20.0
    m = plat.R @ rotation_about_z(angle)
    r_true, t_true = m @ rot, m @ trans + plat.t
    dark = renderer.render_linear(angle)
    light = renderer.render_linear(angle, {1, 2}) - dark
    frame = renderer.expose(dark)
    obj, img = find_corners(target, frame, rig)
    rvec_true = cv2.Rodrigues(r_true)[0]
    img = orient_like(obj, img, cv2.projectPoints(obj, rvec_true, t_true, cam.K, cam.dist)[0].reshape(-1, 2))
    ok, rv, tv = cv2.solvePnP(obj, img, cam.K, cam.dist)
    angle_err, shift = pose_error(r_true, t_true, rv, tv)
    assert angle_err < 0.05 and shift < 0.1, (angle_err, shift)
    # both laser sheets cross the standing board: ground truth has points on it, in its plane
    for laser in (1, 2):
        on = renderer.lit_points(angle, laser).on(target.surface.name)
        assert len(on.rows) > 100
        local = (on.points_camera - t_true) @ r_true
        np.testing.assert_allclose(local[:, 2], 0.0, atol=1e-6)
        assert np.median(light[on.rows, np.round(on.columns).astype(int), 2]) > 10.0


def test_bottom_edge_stands_on_the_platform() -> None:
    target = chessboard()
    rot, trans = standing_pose(target, lift=0.0, turn_deg=30.0)
    corners = np.array([[x, y, 0.0] for x in (target.origin[0], target.origin[0] + target.size[0]) for y in (target.origin[1], target.bottom)])
    z = (corners @ rot.T + trans)[:, 2]
    assert abs(z.min()) < 1e-9 and abs(z.max() - target.size[1]) < 1e-9


def test_target_with_object_and_bad_sizes(rig: SimulatedRig) -> None:
    with pytest.raises(TargetError, match="inner corners"):
        chessboard((1, 5))
    with pytest.raises(TargetError, match="multiple"):
        chessboard(square=12.34)
    # a target can share the scene with an object; the object hides part of it
    target = chessboard()
    rvec = POSES[0]
    t = np.array([0.0, 10.0, 380.0]) - cv2.Rodrigues(rvec)[0] @ target.centre
    both = Renderer(Scene(object=sphere(40.0), extras=(held(target, rvec, t),)), rig).render(0.0)
    alone = Renderer(Scene(object=None, extras=(held(target, rvec, t),)), rig).render(0.0)
    assert both.shape == alone.shape and np.any(both != alone)


@pytest.mark.parametrize("tilts", [RandomTilts(), CycledTilts()], ids=["random", "cycled"])
def test_held_view_poses_cover_the_image_with_whole_plates(rig: SimulatedRig, tilts) -> None:
    camera, target = rig.rig.camera, chessboard()
    poses = held_view_poses(camera, target, 16, rng=4, tilts=tilts)
    assert len(poses) == 16
    x0, y0 = target.origin
    w, h = target.size
    plate = np.array([[x0, y0, 0.0], [x0 + w, y0, 0.0], [x0 + w, y0 + h, 0.0], [x0, y0 + h, 0.0]])
    covered = np.zeros((camera.height, camera.width), np.uint8)
    angles = []
    for rvec, tvec in poses:
        px, _ = cv2.projectPoints(plate, rvec, tvec, camera.K, None)  # plain OpenCV, no distortion
        px = px.reshape(-1, 2)
        assert (px >= 4.0).all() and (px <= [camera.width - 5.0, camera.height - 5.0]).all()
        cv2.fillConvexPoly(covered, np.round(px).astype(np.int32), 1)
        normal = cv2.Rodrigues(rvec)[0][:, 2]
        angles.append(np.degrees(np.arccos(abs(normal[2]))))  # the board's tilt from facing the camera
    # measured with 16 views (rng 4): 82-86 % of the image seen, every corner within 9 % of the diagonal
    assert covered.mean() >= 0.75
    rows, cols = np.nonzero(covered)
    diagonal = np.hypot(camera.width, camera.height)
    for corner in ((0, 0), (camera.width - 1, 0), (0, camera.height - 1), (camera.width - 1, camera.height - 1)):
        assert np.hypot(cols - corner[0], rows - corner[1]).min() <= 0.12 * diagonal, corner
    assert 10.0 <= min(angles) and max(angles) <= 50.0, angles  # tilted 15..45 deg, give or take the view ray
    again = held_view_poses(camera, target, 16, rng=4, tilts=tilts)
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(poses, again))
