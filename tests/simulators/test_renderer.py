"""Renderer: the laser is where geometry says, shadows are dark, distortion follows OpenCV's model."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import open3d as o3d
import pytest

from lasersurf.simulators.renderer import Renderer, RenderError, pixel_rays
from lasersurf.simulators.scene import Scene, SceneError, cylinder, make_object, sphere, vase, webcam_object
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.simulators.webcam import simulation_effects
from lasersurf.triangulation.rig import RigModel


def gaussian_peaks(channel: np.ndarray, rows: np.ndarray, cols: np.ndarray, half: int = 3) -> np.ndarray:
    """Sub-pixel column of the brightest pixel near ``cols`` in each row (3-point Gaussian fit)."""
    c = np.clip(np.round(cols).astype(int), half, channel.shape[1] - half - 1)
    win = np.stack([channel[rows, c + k] for k in range(-half, half + 1)], axis=1)
    a = np.clip(np.argmax(win, axis=1), 1, 2 * half - 1)
    ix = np.arange(len(rows))
    lo, mid, hi = (np.log(np.maximum(win[ix, a + k], 1e-6)) for k in (-1, 0, 1))
    return c - half + a + 0.5 * (lo - hi) / (lo - 2 * mid + hi)


@pytest.fixture(scope="module")
def vase_renderer() -> Renderer:
    return Renderer(Scene(object=vase()), ciclop_small(noise_sigma=0.0))


@pytest.mark.parametrize("laser", [1, 2])
@pytest.mark.parametrize("angle", [0.0, 123.0])
def test_lit_points_project_to_brightest_pixels(vase_renderer: Renderer, laser: int, angle: float) -> None:
    r = vase_renderer
    light = r.render_linear(angle, {laser}) - r.render_linear(angle, ())
    gt = r.lit_points(angle, laser)
    np.testing.assert_allclose(gt.pixels, np.column_stack([gt.columns, gt.rows]), atol=1e-6)
    assert {"object", "platform", "background"} <= set(gt.surface)
    for name in ("object", "platform", "background"):
        g = gt.on(name)
        assert len(g.rows) > 50, name
        err = gaussian_peaks(light[..., 2], g.rows, g.columns) - g.columns
        assert np.abs(err).max() <= 0.5, name
        assert np.sqrt(np.mean(err**2)) <= 0.05, name
    # the flat background facing the camera: the peak is the centre line to a thousandth of a pixel
    g = gt.on("background")
    assert np.abs(gaussian_peaks(light[..., 2], g.rows, g.columns) - g.columns).max() < 1e-3


def test_ground_truth_points_lie_on_plane_surface_and_frames_agree(vase_renderer: Renderer) -> None:
    r = vase_renderer
    gt = r.lit_points(40.0, 2).on("object")
    plane = r.sim.rig.laser(2)
    np.testing.assert_allclose(plane.signed_distance(gt.points_camera), 0.0, atol=1e-6)
    plat = r.sim.rig.platform
    np.testing.assert_allclose(plat.to_camera(gt.points_table), gt.points_camera, atol=1e-9)
    np.testing.assert_allclose(plat.to_camera(gt.points_object, 40.0), gt.points_camera, atol=1e-9)
    mesh = r.scene.object.to_legacy_mesh()  # object frame
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    dist = scene.compute_distance(o3d.core.Tensor(gt.points_object.astype(np.float32))).numpy()
    assert dist.max() < 1e-3
    # the ground-truth mesh at an angle is the object frame turned by that angle
    turned = np.asarray(r.object_mesh(40.0).vertices)
    np.testing.assert_allclose(plat.to_camera(turned), plat.to_camera(np.asarray(mesh.vertices), 40.0), atol=1e-9)


def _segment_min_radius(p: np.ndarray, q: np.ndarray, z_top: float, samples: int = 4000) -> np.ndarray:
    """Smallest distance to the z axis along segments p->q (N, 3), counting only 0 < z < z_top."""
    s = np.linspace(0.0, 1.0, samples)[None, :, None]
    pts = p[:, None, :] + s * (q - p)[:, None, :]
    rad = np.hypot(pts[..., 0], pts[..., 1])
    rad = np.where((pts[..., 2] > 0) & (pts[..., 2] < z_top), rad, np.inf)
    return rad.min(axis=1)


def test_shadowed_platform_stays_dark() -> None:
    radius, height = 25.0, 80.0
    rig = ciclop_small(noise_sigma=0.0)
    r = Renderer(Scene(object=cylinder(2 * radius, height)), rig)
    light = (r.render_linear(0.0, {1}) - r.render_linear(0.0, ()))[..., 2]
    plat, laser = rig.rig.platform, rig.rig.laser(1)
    # the laser's centre line on the platform top (z = 0), in the turntable frame
    n_t = plat.R.T @ np.array(laser.normal)
    d_t = laser.d - np.array(laser.normal) @ plat.t
    x = np.linspace(-90, 90, 721)
    y = (d_t - n_t[0] * x) / n_t[1]
    pts = np.column_stack([x, y, np.zeros_like(x)])
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < 95]
    src = plat.to_table(np.array([rig.params.source(1).position]))[0]
    eye = plat.to_table(np.zeros((1, 3)))[0]
    to_src = _segment_min_radius(pts + [0, 0, 1e-6], np.broadcast_to(src, pts.shape), height)
    to_eye = _segment_min_radius(pts + [0, 0, 1e-6], np.broadcast_to(eye, pts.shape), height)
    visible = (to_eye > radius + 1.0) & (np.hypot(pts[:, 0], pts[:, 1]) > radius + 1.0)
    shadowed = visible & (to_src < radius - 1.0)
    lit = visible & (to_src > radius + 1.0)
    assert shadowed.sum() > 20 and lit.sum() > 20
    px = np.round(rig.rig.project_table_points(pts)).astype(int)
    values = light[px[:, 1], px[:, 0]]
    assert values[shadowed].max() < 0.5
    assert values[lit].min() > 8.0  # the platform takes the sheet at a grazing ~15 deg: dim but clearly lit


def test_distortion_moves_the_line_as_opencv_predicts() -> None:
    rig = ciclop_small(noise_sigma=0.0)
    cam = rig.rig.camera
    pinhole = rig.with_camera(replace(cam, distortion=(0.0, 0.0, 0.0, 0.0, 0.0)))
    strong = rig.with_camera(replace(cam, distortion=(-0.3, 0.12, 0.002, -0.001, 0.0)))
    scene = Scene(object=sphere(70.0))
    flat = Renderer(scene, pinhole).lit_points(0.0, 1).on("object")
    bent_r = Renderer(scene, strong)
    light = (bent_r.render_linear(0.0, {1}) - bent_r.render_linear(0.0, ()))[..., 2]
    # OpenCV's model applied to the pinhole ground truth's 3-D points
    proj, _ = cv2.projectPoints(flat.points_camera, np.zeros(3), np.zeros(3), strong.rig.camera.K, strong.rig.camera.dist)
    proj = proj.reshape(-1, 2)
    order = np.argsort(proj[:, 1])
    pr = proj[order]
    assert np.all(np.diff(pr[:, 1]) > 0)
    rows = np.arange(int(np.ceil(pr[0, 1])) + 2, int(np.floor(pr[-1, 1])) - 2)
    predicted = np.interp(rows, pr[:, 1], pr[:, 0])
    measured = gaussian_peaks(light, rows, predicted)
    shift = predicted - np.interp(rows, flat.rows, flat.columns)
    assert np.abs(shift).max() > 3.0  # the distortion really moves the line (by ~4.7 px here)
    assert np.sqrt(np.mean((measured - predicted) ** 2)) < 0.05
    assert np.abs(measured - predicted).max() < 0.3
    # the distorted renderer's own ground truth: its pixel rays invert OpenCV's projection exactly
    bent = bent_r.lit_points(0.0, 1).on("object")
    assert len(bent.rows) > 100
    np.testing.assert_allclose(bent.pixels, np.column_stack([bent.columns, bent.rows]), atol=1e-6)


def test_noise_is_seeded_and_has_the_configured_sigma() -> None:
    rig = ciclop_small(noise_sigma=3.0)
    r = Renderer(Scene(object=sphere(50.0)), rig)
    a = r.render(10.0, {1}, np.random.default_rng(5))
    b = r.render(10.0, {1}, np.random.default_rng(5))
    c = r.render(10.0, {1}, np.random.default_rng(6))
    assert a.dtype == np.uint8 and a.shape == (640, 480, 3)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    clean = r.render_linear(10.0, {1})
    diff = a.astype(np.float64) - clean
    mid = (clean > 15) & (clean < 240)
    assert abs(diff[mid].std() - 3.0) < 0.1
    assert abs(diff[mid].mean()) < 0.05
    with pytest.raises(RenderError, match="rng"):
        r.render(0.0, {1})


def test_saturation_blur_and_lasers_off() -> None:
    rig = ciclop_small(noise_sigma=0.0)
    scene = Scene(object=sphere(50.0))
    r = Renderer(scene, rig)
    off = r.render(0.0)
    assert off[..., 2].max() < 60  # ambient only
    hot = Renderer(scene, rig.with_params(sources=tuple(replace(s, power=2000.0) for s in rig.params.sources)))
    img = hot.render(0.0, {1, 2})
    assert img[..., 2].max() == 255
    blurred = Renderer(scene, rig.with_params(blur_sigma=1.5)).render(0.0, {1})
    assert blurred[..., 2].max() < r.render(0.0, {1})[..., 2].max()


@pytest.mark.parametrize("noise", ["default", "webcam"])
def test_frames_sharing_an_angle_equal_frames_rendered_alone(noise: str) -> None:
    """The frames of one table angle share its cast, ambient layer and laser layers: each must be
    bit-identical to the frame a new renderer makes of it first (speckle, scatter, texture and
    gloss included with the webcam effects), and the shared layers cannot be written to."""
    effects = simulation_effects(noise)
    rig = ciclop(0.25).with_params(effects=effects)
    scene = Scene(object=webcam_object("vase", 60.0, effects))
    # a scan step's order (background, laser 1 and its discarded frame, laser 2 and its), both
    # lasers at once, the next step, a step seen again after another
    frames = [(0.0, ()), (0.0, (1,)), (0.0, (1,)), (0.0, (2,)), (0.0, (2,)), (0.0, (1, 2)),
              (3.0, (2,)), (3.0, ()), (0.0, (1,)), (183.6, (2, 1))]
    shared = Renderer(scene, rig)
    for k, (angle, lasers) in enumerate(frames):
        got = shared.render_radiance(angle, lasers)
        fresh = Renderer(scene, rig)
        alone = fresh.render_radiance(angle, lasers)
        np.testing.assert_array_equal(got.ambient, alone.ambient)
        np.testing.assert_array_equal(got.laser, alone.laser)
        assert not got.ambient.flags.writeable and not got.laser.flags.writeable
        np.testing.assert_array_equal(shared.expose(got, k), fresh.expose(alone, k))
    assert np.any(shared.render_radiance(0.0, (1,)).laser != shared.render_radiance(0.0, (2,)).laser)
    assert np.any(shared.render_radiance(0.0).ambient != shared.render_radiance(3.0).ambient)


def test_rig_toml_and_unknown_laser(vase_renderer: Renderer) -> None:
    assert RigModel.from_toml_string(vase_renderer.rig_toml()) == vase_renderer.sim.rig
    with pytest.raises(Exception, match="no laser 9"):
        vase_renderer.render_linear(0.0, {9})


def test_pixel_rays_are_cached_and_read_only() -> None:
    cam = ciclop_small().rig.camera
    a, b = pixel_rays(cam), pixel_rays(cam)
    assert a is b and not a.flags.writeable
    np.testing.assert_allclose(cam.project(a[::997] * 300.0), np.column_stack([np.arange(cam.width * cam.height)[::997] % cam.width, np.arange(cam.width * cam.height)[::997] // cam.width]), atol=1e-6)


def test_make_object_shapes_and_mesh_files(tmp_path) -> None:
    for shape in ("sphere", "cylinder", "torus", "box", "vase"):
        v = make_object(shape, 70.0).vertices
        assert abs(v[:, 2].min()) < 1e-9
        assert abs((v.max(axis=0) - v.min(axis=0)).max() - 70.0) < 1e-9
        assert np.abs((v.max(axis=0) + v.min(axis=0))[:2]).max() < 1e-9
    path = tmp_path / "knot.ply"
    o3d.io.write_triangle_mesh(str(path), o3d.geometry.TriangleMesh.create_cone(10.0, 30.0))
    cone = make_object(path, 45.0)
    assert abs(np.ptp(cone.vertices[:, 2]) - 45.0) < 1e-9 and abs(cone.vertices[:, 2].min()) < 1e-9
    with pytest.raises(SceneError, match="expected one of"):
        make_object("teapot")
