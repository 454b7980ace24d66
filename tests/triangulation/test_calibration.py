"""Calibration against the simulator's true rig: turntable axis, laser planes, refusals, files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, sphere
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.simulators.targets import CycledTilts, Target, charuco, chessboard, held, standing
from lasersurf.simulators.targets import held_views as simulated_held_views
from lasersurf.triangulation.calibration import (
    CalibrationError,
    CharucoPattern,
    ChessboardPattern,
    DegenerateViewsError,
    TooFewViewsError,
    TurntableView,
    calibrate_intrinsics,
    calibrate_rig,
    fit_plane,
)
from lasersurf.triangulation.grid_builder import GridBuilder
from lasersurf.triangulation.rig import CameraModel, RigModel

LIFT = 2.0
BRIGHT = 4.0  # pattern frames at 4x the scan exposure (calibration captures use a longer exposure)
VIEWS = 24
BOARD = dict(inner=(11, 8), square=10.0)  # the held chessboard for intrinsics


def held_views(sim, target: Target, views: int, seed: int) -> list[np.ndarray]:
    """Frames of a board held in front of the camera (nothing else in view), default noise, long exposure;
    tilts cycled through 45, 30, 40, 20 deg about axes turned by the golden angle."""
    return simulated_held_views(sim, target, views, rng=seed, tilts=CycledTilts(), exposure=BRIGHT)


def intrinsics_errors(camera: CameraModel, true: CameraModel) -> tuple[float, float, float]:
    """Largest focal length error (%), principal point error (px), largest ray error over the image (px).

    The ray error: every 8th pixel's ray through the calibrated model, projected by the true one,
    minus the pixel (the whole model's error, focal, principal point and distortion together).
    """
    k, kt = camera.K, true.K
    focal = 100.0 * max(abs(k[0, 0] / kt[0, 0] - 1.0), abs(k[1, 1] / kt[1, 1] - 1.0))
    pp = float(np.hypot(k[0, 2] - kt[0, 2], k[1, 2] - kt[1, 2]))
    cols, rows = np.meshgrid(np.arange(0, true.width, 8.0), np.arange(0, true.height, 8.0))
    px = np.column_stack([cols.ravel(), rows.ravel()])
    ray = float(np.linalg.norm(true.project(camera.rays(px)) - px, axis=1).max())
    return focal, pp, ray


@pytest.fixture(scope="module")
def chessboard_intrinsics():
    sim = ciclop_small()
    frames = held_views(sim, chessboard(**BOARD), VIEWS, seed=3)
    return sim, calibrate_intrinsics(frames, ChessboardPattern(**BOARD))


@pytest.fixture(scope="module")
def turntable_calibration():
    sim = ciclop_small()
    target = chessboard()
    renderer = Renderer(Scene(object=None, extras=(standing(target, offset=25.0, lift=LIFT),)), sim)
    rng = np.random.default_rng(7)
    views = []
    for angle in np.linspace(-60.0, 60.0, 13):
        pattern = renderer.expose(renderer.render_linear(angle), rng, exposure=BRIGHT * sim.params.exposure)
        lasers = {k: renderer.render(angle, {k}, rng) for k in (1, 2)}
        views.append(TurntableView(float(angle), renderer.render(angle, (), rng), lasers, pattern))
    pattern = ChessboardPattern(target.pattern_size, 12.0, origin_height=LIFT + target.bottom)
    return sim, calibrate_rig(sim.rig.camera, views, pattern), views, pattern


def test_turntable_axis_and_centre_with_default_noise(turntable_calibration) -> None:
    sim, cal, _, _ = turntable_calibration
    axis_err = np.degrees(np.arccos(min(1.0, float(cal.rig.platform.axis @ sim.rig.platform.axis))))
    centre_err = float(np.linalg.norm(cal.rig.platform.t - sim.rig.platform.t))
    assert axis_err <= 0.05, axis_err
    assert centre_err <= 0.1, centre_err
    assert cal.report["views"] == 13 and cal.report["turntable"]["circle_rms_mm"] < 0.1


def plane_errors(cal, sim) -> list[tuple[float, float]]:
    """Per laser: normal angle (deg) and offset (mm) between the planes at the platform centre."""
    out = []
    centre = sim.rig.platform.t
    for laser in cal.rig.lasers:
        true = sim.rig.laser(laser.index)
        n, nt = np.array(laser.normal), np.array(true.normal)
        angle = float(np.degrees(np.arccos(min(1.0, abs(float(n @ nt))))))
        foot = centre - (nt @ centre - true.d) * nt  # the true plane's point nearest the platform centre
        out.append((angle, abs(float(n @ foot - laser.d))))
    return out


def test_laser_planes_quick_check(turntable_calibration) -> None:
    """Small preset (quick regression check; the issue's targets are checked at full size, slow)."""
    sim, cal, _, _ = turntable_calibration
    for laser, (angle, offset) in zip(cal.rig.lasers, plane_errors(cal, sim)):
        rep = cal.report["lasers"][str(laser.index)]
        assert rep["views"] >= 5 and rep["inliers"] > 300 and rep["spread_mm"] < 0.1, rep
        assert angle <= 0.1 and offset <= 0.1, (angle, offset)


@pytest.mark.slow
def test_laser_planes_and_axis_full_size() -> None:
    sim = ciclop()
    target = chessboard()
    renderer = Renderer(Scene(object=None, extras=(standing(target, offset=25.0, lift=LIFT),)), sim)
    rng = np.random.default_rng(7)
    views = []
    for angle in np.linspace(-60.0, 60.0, 13):
        pattern = renderer.expose(renderer.render_linear(angle), rng, exposure=BRIGHT * sim.params.exposure)
        lasers = {k: renderer.render(angle, {k}, rng) for k in (1, 2)}
        views.append(TurntableView(float(angle), renderer.render(angle, (), rng), lasers, pattern))
    pattern = ChessboardPattern(target.pattern_size, 12.0, origin_height=LIFT + target.bottom)
    cal = calibrate_rig(sim.rig.camera, views, pattern)
    for angle, offset in plane_errors(cal, sim):
        assert angle <= 0.05 and offset <= 0.1, (angle, offset)
    assert np.degrees(np.arccos(min(1.0, float(cal.rig.platform.axis @ sim.rig.platform.axis)))) <= 0.05
    assert np.linalg.norm(cal.rig.platform.t - sim.rig.platform.t) <= 0.1


def sphere_scan_rms(sim, rig: RigModel, steps: int = 12) -> tuple[float, int]:
    """A default-noise scan of a 30 mm radius sphere processed with ``rig``: cloud RMS to the true surface, points."""
    renderer = Renderer(Scene(object=sphere(60.0)), sim)
    rng = np.random.default_rng(9)
    builder = GridBuilder(rig)
    for step in range(steps):
        angle = step * 360.0 / steps
        builder.add(step, angle, 0, renderer.render(angle, (), rng))
        for k in (1, 2):
            builder.add(step, angle, k, renderer.render(angle, {k}, rng))
    pts, _, _ = builder.cloud()
    d = np.linalg.norm(pts - [0.0, 0.0, 30.0], axis=1) - 30.0
    return float(np.sqrt(np.mean(d**2))), len(pts)


def rig_errors(cal, sim) -> dict[str, float]:
    """Axis angle (deg), platform centre distance (mm), worst laser normal angle (deg) and offset (mm)."""
    planes = plane_errors(cal, sim)
    return {
        "axis_deg": float(np.degrees(np.arccos(min(1.0, float(cal.rig.platform.axis @ sim.rig.platform.axis))))),
        "centre_mm": float(np.linalg.norm(cal.rig.platform.t - sim.rig.platform.t)),
        "normal_deg": max(a for a, _ in planes),
        "offset_mm": max(o for _, o in planes),
    }


def test_sphere_scan_with_calibrated_lasers_and_turntable(turntable_calibration) -> None:
    sim, cal, _, _ = turntable_calibration
    rms, n = sphere_scan_rms(sim, cal.rig)
    assert n > 3000 and rms <= 0.1, rms


def test_full_chain_with_calibrated_intrinsics(chessboard_intrinsics, turntable_calibration) -> None:
    """Intrinsics from held views, then lasers and turntable with that camera, then a sphere scan.

    480 x 640 preset (quick): the axis and the sphere at the issue's targets. The small preset's
    laser planes and centre are checked at twice the issue's figures (normals 0.1 deg, offsets and
    centre 0.2 mm): with the TRUE camera it reaches only ~0.075 deg, and its calibrated intrinsics
    (focal 0.02-0.05 %, principal point 0.02-0.2 px off) move the centre and the offsets by
    0.03-0.14 mm (measured 0.135 mm and 0.100 mm here). The issue's targets are asserted at full
    size in ``test_full_chain_with_calibrated_intrinsics_full_size`` (slow).
    """
    sim, intr = chessboard_intrinsics
    _, _, views, pattern = turntable_calibration
    cal = calibrate_rig(intr.camera, views, pattern)
    err = rig_errors(cal, sim)
    assert err["axis_deg"] <= 0.05, err
    assert err["normal_deg"] <= 0.1 and err["offset_mm"] <= 0.2 and err["centre_mm"] <= 0.2, err
    rms, n = sphere_scan_rms(sim, cal.rig)
    assert n > 3000 and rms <= 0.1, rms


@pytest.mark.slow
def test_full_chain_with_calibrated_intrinsics_full_size() -> None:
    sim = ciclop()
    intr = calibrate_intrinsics(held_views(sim, chessboard(**BOARD), VIEWS, seed=3), ChessboardPattern(**BOARD))
    target = chessboard()
    renderer = Renderer(Scene(object=None, extras=(standing(target, offset=25.0, lift=LIFT),)), sim)
    rng = np.random.default_rng(7)
    views = []
    for angle in np.linspace(-60.0, 60.0, 13):
        pattern = renderer.expose(renderer.render_linear(angle), rng, exposure=BRIGHT * sim.params.exposure)
        lasers = {k: renderer.render(angle, {k}, rng) for k in (1, 2)}
        views.append(TurntableView(float(angle), renderer.render(angle, (), rng), lasers, pattern))
    cal = calibrate_rig(intr.camera, views, ChessboardPattern(target.pattern_size, 12.0, origin_height=LIFT + target.bottom))
    err = rig_errors(cal, sim)
    assert err["axis_deg"] <= 0.05 and err["centre_mm"] <= 0.1, err
    assert err["normal_deg"] <= 0.05 and err["offset_mm"] <= 0.1, err
    rms, n = sphere_scan_rms(sim, cal.rig, steps=8)
    assert n > 3000 and rms <= 0.1, rms


def test_rig_and_report_files(turntable_calibration, tmp_path) -> None:
    _, cal, _, _ = turntable_calibration
    toml, report = cal.write(tmp_path)
    back = RigModel.from_toml(toml)
    assert back == cal.rig
    doc = json.loads(report.read_text())
    assert doc["kind"] == "lasers_and_turntable" and set(doc["lasers"]) == {"1", "2"}


def test_turntable_refusals(turntable_calibration) -> None:
    sim, _, views, pattern = turntable_calibration
    with pytest.raises(CalibrationError, match="origin_height"):
        calibrate_rig(sim.rig.camera, views, ChessboardPattern(pattern.inner, pattern.square))
    with pytest.raises(TooFewViewsError, match="at least 3"):
        calibrate_rig(sim.rig.camera, views[:2], pattern)
    same = [TurntableView(v.angle_deg * 0.0 + 5.0, views[6].background, views[6].lasers, views[6].pattern) for v in views[:4]]
    with pytest.raises(DegenerateViewsError):
        calibrate_rig(sim.rig.camera, same, pattern)


def test_plane_fit_ignores_outliers() -> None:
    rng = np.random.default_rng(0)
    n = np.array([0.8, 0.1, -0.59])
    n /= np.linalg.norm(n)
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    st = rng.uniform(-50, 50, (400, 2))
    pts = 120.0 * n + st[:, :1] * u + st[:, 1:] * v + rng.normal(0, 0.02, (400, 1)) * n
    pts[:40] += rng.uniform(-20, 20, (40, 3))
    fit = fit_plane(pts)
    assert np.degrees(np.arccos(abs(fit.normal @ n))) < 0.01 and abs(abs(fit.d) - 120.0) < 0.01
    assert fit.inliers >= 360 and fit.spread < 0.03
    # one rng convention: a seed or a Generator (the default seed 0 makes the fit reproducible)
    again = fit_plane(pts, rng=np.random.default_rng(0))
    assert np.array_equal(again.normal, fit.normal) and again.d == fit.d and fit_plane(pts, rng=5).inliers >= 360
    with pytest.raises(DegenerateViewsError):
        fit_plane(np.outer(np.arange(10.0), [1.0, 2.0, 3.0]))


def test_intrinsics_from_chessboard_views(chessboard_intrinsics) -> None:
    sim, res = chessboard_intrinsics
    focal, pp, ray = intrinsics_errors(res.camera, sim.rig.camera)
    assert len(res.used) == VIEWS and res.rms < 0.1, (len(res.used), res.rms)
    assert focal <= 0.1 and pp <= 1.0 and ray <= 1.0, (focal, pp, ray, res.camera.distortion)


def test_intrinsics_from_charuco_views() -> None:
    sim = ciclop_small()
    target = charuco((9, 7), 14.0, 10.5)
    frames = held_views(sim, target, VIEWS, seed=3)
    res = calibrate_intrinsics(frames, CharucoPattern(target.pattern_size, 14.0, 10.5))
    focal, pp, ray = intrinsics_errors(res.camera, sim.rig.camera)
    assert len(res.used) == VIEWS and res.rms < 0.1, (len(res.used), res.rms)
    assert focal <= 0.1 and pp <= 1.0 and ray <= 1.0, (focal, pp, ray, res.camera.distortion)


@pytest.mark.slow
def test_intrinsics_from_chessboard_views_full_size() -> None:
    sim = ciclop()
    res = calibrate_intrinsics(held_views(sim, chessboard(**BOARD), VIEWS, seed=3), ChessboardPattern(**BOARD))
    focal, pp, _ = intrinsics_errors(res.camera, sim.rig.camera)
    assert focal <= 0.1 and pp <= 1.0, (focal, pp)


def test_intrinsics_refuse_too_few_and_parallel_views() -> None:
    sim = ciclop_small(noise_sigma=0.0)
    target = chessboard((9, 6), square=8.0)
    pattern = ChessboardPattern((9, 6), 8.0)
    rvec = np.array([0.05, 0.02, 0.0])
    r = cv2.Rodrigues(rvec)[0]
    frames = []
    for shift in ((-20.0, -30.0), (15.0, 25.0)):
        t = np.array([shift[0], shift[1], 300.0]) - r @ target.centre
        frames.append(Renderer(Scene(object=None, extras=(held(target, rvec, t),)), sim).render(0.0))
    blank = np.zeros_like(frames[0])
    with pytest.raises(TooFewViewsError, match="found it in 2 of 8"):
        calibrate_intrinsics(frames + [blank] * 6, pattern)
    with pytest.raises(DegenerateViewsError, match="orientations"):
        calibrate_intrinsics(frames * 3, pattern, min_views=6)
    with pytest.raises(TooFewViewsError):
        calibrate_intrinsics([], pattern)
