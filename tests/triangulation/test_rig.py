"""Rig model: validation, TOML round trip, clear errors, projection and ray helpers."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.triangulation.errors import TriangulationError
from lasersurf.triangulation.rig import (
    CameraModel,
    LaserPlane,
    PlatformPose,
    RigModel,
    RigModelError,
    read_calibration,
    rotation_about_z,
)


def make_rig() -> RigModel:
    a = math.radians(1.7)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    r0 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    r = rx @ r0
    return RigModel(
        camera=CameraModel(
            960, 1280, ((1431.3, 0.0, 481.2), (0.0, 1429.8, 637.9), (0.0, 0.0, 1.0)), (0.05, -0.08, 1e-4, -2e-4, 0.0)
        ),
        lasers=(
            LaserPlane.through(1, (0.866, 0.01, 0.5), (0.0, 90.0, 320.0)),
            LaserPlane.through(2, (-0.866, 0.0, 0.5), (0.0, 90.0, 320.0)),
        ),
        platform=PlatformPose(tuple(map(tuple, r.tolist())), (1.5, 90.0, 320.0)),
    )


def test_toml_round_trip_is_exact(tmp_path: Path) -> None:
    rig = make_rig()
    path = rig.to_toml(tmp_path / "rig.toml")
    back = RigModel.from_toml(path)
    assert back == rig
    assert RigModel.from_dict(rig.to_dict()) == rig
    text = path.read_text()
    assert "[camera]" in text and text.count("[[laser]]") == 2 and "[platform]" in text


def test_malformed_toml_gives_one_line_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[camera]\nwidth = 960\nheight 1280\n")
    with pytest.raises(RigModelError) as info:
        RigModel.from_toml(path)
    msg = str(info.value)
    assert str(path) in msg and "not valid TOML" in msg and "\n" not in msg
    assert isinstance(info.value, TriangulationError) and isinstance(info.value, ValueError)


def test_missing_file_is_a_rig_model_error(tmp_path: Path) -> None:
    with pytest.raises(RigModelError, match="cannot read"):
        RigModel.from_toml(tmp_path / "absent.toml")


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda d: d["laser"][0].__setitem__("plane", [0.9, 0.0, 0.5, 100.0]), r"laser\[1\]\.plane: expected a unit normal"),
        (lambda d: d["platform"].__setitem__("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "det"),
        (lambda d: d["platform"].__setitem__("rotation", [[1, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "orthonormal"),
        (lambda d: d["camera"]["matrix"][0].__setitem__(0, -5.0), "positive focal"),
        (lambda d: d["camera"].__setitem__("width", 0), "camera.width: expected a positive integer"),
        (lambda d: d["camera"].__setitem__("distortion", [0.0, 0.0, 0.0]), "camera.distortion"),
        (lambda d: d["platform"].__setitem__("translation", [1.0, 2.0]), "platform.translation: expected 3"),
        (lambda d: d.__setitem__("laser", []), "at least one"),
        (lambda d: d["laser"][1].__setitem__("index", 1), "distinct"),
        (lambda d: d.pop("platform"), r"\[platform\]: missing"),
        (lambda d: d["camera"].pop("matrix"), "camera.matrix: missing"),
        (lambda d: d["camera"].__setitem__("height", "tall"), "camera.height: expected an integer"),
    ],
)
def test_validation_names_key_and_expectation(tmp_path: Path, edit, expected: str) -> None:
    doc = make_rig().to_dict()
    edit(doc)
    with pytest.raises(RigModelError, match=expected):
        RigModel.from_dict(doc)


def test_invalid_values_in_a_file_name_the_file(tmp_path: Path) -> None:
    text = make_rig().to_toml_string().replace("index = 2", "index = 1")
    path = tmp_path / "dup.toml"
    path.write_text(text)
    with pytest.raises(RigModelError, match=rf"^{path}: laser.index: expected distinct"):
        RigModel.from_toml(path)


def test_project_and_rays_are_inverse_with_distortion() -> None:
    cam = make_rig().camera
    rng = np.random.default_rng(1)
    px = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], size=(500, 2))
    rays = cam.rays(px)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    back = cam.project(rays * 300.0)
    np.testing.assert_allclose(back, px, atol=1e-6)


DISTORTIONS = [
    (0.05, -0.08, 0.0, 0.0, 0.0),  # the simulated Ciclop camera's
    (-0.45, 0.25, 0.001, -0.001, -0.08),  # a strong barrel
    (0.1, -0.05, 0.002, 0.001),
    (0.1, -0.2, 0.001, 0.002, 0.05, 0.02, -0.03, 0.01),
    (0.1, -0.2, 0.001, 0.002, 0.05, 0.02, -0.03, 0.01, 0.001, -0.002, 0.0015, 0.0005),
    (0.1, -0.2, 0.001, 0.002, 0.05, 0.02, -0.03, 0.01, 0.001, -0.002, 0.0015, 0.0005, 0.01, -0.02),
]


@pytest.mark.parametrize("distortion", DISTORTIONS[:-1], ids=lambda d: f"{len(d)} coefficients, k1 {d[0]}")
def test_distort_is_opencvs_projection(distortion) -> None:  # a tilted sensor's is cv2.projectPoints itself
    cam = CameraModel(960, 1280, ((1430.0, 0.0, 480.0), (0.0, 1410.0, 640.0), (0.0, 0.0, 1.0)), distortion)
    xy = np.random.default_rng(2).uniform(-0.5, 0.5, size=(2000, 2))
    u, v = cam.distort(xy[:, 0], xy[:, 1])
    px, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]), np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(np.column_stack([u, v]), px.reshape(-1, 2), rtol=0, atol=1e-9)


@pytest.mark.parametrize("distortion", DISTORTIONS, ids=lambda d: f"{len(d)} coefficients, k1 {d[0]}")
def test_rays_are_opencvs_inversion_run_to_convergence(distortion) -> None:
    cam = CameraModel(960, 1280, ((1430.0, 0.0, 480.0), (0.0, 1410.0, 640.0), (0.0, 0.0, 1.0)), distortion)
    px = np.random.default_rng(3).uniform([0, 0], [cam.width - 1, cam.height - 1], size=(3000, 2))
    xy = cv2.undistortPoints(px.reshape(-1, 1, 2), cam.K, cam.dist,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-14)).reshape(-1, 2)
    truth = np.column_stack([xy, np.ones(len(xy))])
    truth /= np.linalg.norm(truth, axis=1, keepdims=True)
    np.testing.assert_allclose(cam.rays(px), truth, rtol=0, atol=1e-12)
    back, _ = cv2.projectPoints(cam.rays(px), np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(back.reshape(-1, 2), px, rtol=0, atol=1e-8)


def test_table_frame_transforms_and_angle_convention() -> None:
    rig = make_rig()
    plat = rig.platform
    np.testing.assert_allclose(plat.to_camera(np.zeros((1, 3))), [plat.translation])
    # counter-clockwise seen from above: +x goes to +y after 90 degrees
    np.testing.assert_allclose(rotation_about_z(90.0) @ [1.0, 0, 0], [0, 1, 0], atol=1e-15)
    p = np.array([[10.0, -5.0, 30.0], [0.0, 40.0, 2.0]])
    cam = plat.to_camera(p, 37.0)
    np.testing.assert_allclose(plat.to_table(cam, 37.0), p, atol=1e-12)
    np.testing.assert_allclose(plat.to_camera(rotation_about_z(37.0).dot(p.T).T), cam, atol=1e-12)
    # the axis points up in the image (camera y down)
    assert plat.axis[1] < -0.99


def test_laser_plane_ray_intersection() -> None:
    laser = make_rig().laser(1)
    rays = make_rig().camera.rays(np.array([[480.0, 640.0], [100.0, 900.0]]))
    pts = laser.intersect(rays)
    np.testing.assert_allclose(laser.signed_distance(pts), 0.0, atol=1e-9)
    with pytest.raises(RigModelError, match="no laser 7"):
        make_rig().laser(7)


def test_camera_toml_round_trip_and_rig_or_camera_files(tmp_path: Path) -> None:
    rig = make_rig()
    camera_file = rig.camera.to_toml(tmp_path / "camera.toml")
    assert camera_file.read_text().startswith("# lasersurf camera intrinsics")
    assert CameraModel.from_toml(camera_file) == rig.camera
    assert read_calibration(camera_file) == (rig.camera, None)
    rig_file = rig.to_toml(tmp_path / "rig.toml")
    assert CameraModel.from_toml(rig_file) == rig.camera and read_calibration(rig_file) == (rig.camera, rig)
    (tmp_path / "bad.toml").write_text("[platform]\n")
    with pytest.raises(RigModelError, match=r"bad.toml: expected a \[camera\] table"):
        CameraModel.from_toml(tmp_path / "bad.toml")
    with pytest.raises(RigModelError, match="none.toml: cannot read: no such"):  # the one TOML reader's words
        read_calibration(tmp_path / "none.toml")
