"""Webcam effects of the simulator: each does what its model says, checked by an independent measure."""

from __future__ import annotations

from dataclasses import fields, replace

import cv2
import numpy as np
import pytest

from lasersurf.simulators.renderer import Radiance, Renderer
from lasersurf.simulators.scene import PatchAlbedo, Scene, make_object, webcam_object
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.simulators.webcam import (
    EFFECT_FIELDS,
    EFFECTS,
    WEBCAM,
    WebcamEffects,
    WebcamEffectsError,
    bayer_mosaic,
    demosaic,
    jpeg_encode,
    jpeg_roundtrip,
    simulation_effects,
    webcam_effects,
)


def renderer(effects: WebcamEffects, *, noise_sigma: float = 0.0, shape: str = "sphere") -> Renderer:
    scene = Scene(object=webcam_object(shape, 50.0, effects))
    return Renderer(scene, ciclop_small(noise_sigma=noise_sigma).with_params(effects=effects))


@pytest.fixture(scope="module")
def plain() -> Renderer:
    return renderer(WebcamEffects())


def test_effects_by_name_set_their_fields_and_nothing_else() -> None:
    assert webcam_effects(EFFECTS) == WEBCAM
    assert not WebcamEffects().active
    for name in EFFECTS:
        fx = webcam_effects([name])
        assert fx.active, name
        changed = {f.name for f in fields(fx) if f.name != "names" and getattr(fx, f.name) != getattr(WebcamEffects(), f.name)}
        assert changed and changed <= set(EFFECT_FIELDS[name]), (name, changed)
    with pytest.raises(WebcamEffectsError, match="unknown 'jpg'"):
        webcam_effects(["jpeg", "jpg"])
    with pytest.raises(WebcamEffectsError, match="already has every effect"):
        simulation_effects("webcam", ["jpeg"])
    assert simulation_effects("webcam") == WEBCAM and simulation_effects("default", ["drift"]).drift == WEBCAM.drift
    with pytest.raises(WebcamEffectsError, match="flicker_depth"):
        WebcamEffects(flicker_depth=1.5)


def sof_sampling(stream: np.ndarray) -> list[tuple[int, int]]:
    """(horizontal, vertical) sampling factors of each component, from the JPEG's SOF0 marker (ITU T.81 B.2.2)."""
    data = stream.tobytes()
    i = data.index(b"\xff\xc0")
    count = data[i + 9]
    return [(data[i + 11 + 3 * k] >> 4, data[i + 11 + 3 * k] & 15) for k in range(count)]


def test_jpeg_frames_are_422_mjpeg_with_block_artefacts() -> None:
    rng = np.random.default_rng(0)
    image = np.clip(rng.normal(100, 20, (64, 96, 3)), 0, 255).astype(np.uint8)
    assert sof_sampling(jpeg_encode(image, 80)) == [(2, 1), (1, 1), (1, 1)]  # Y twice as wide: 4:2:2
    out = jpeg_roundtrip(image, 80)
    assert out.shape == image.shape and out.dtype == np.uint8
    err = np.abs(out.astype(int) - image.astype(int))
    assert 1.0 < err.mean() < 20.0
    assert np.abs(jpeg_roundtrip(image, 30).astype(int) - image.astype(int)).mean() > err.mean()


def test_bayer_mosaic_round_trips_through_opencv_demosaicing() -> None:
    flat = np.empty((8, 10, 3), np.uint8)
    flat[...] = (50, 100, 200)  # BGR
    mosaic = bayer_mosaic(flat)
    assert mosaic[0, 0] == 200 and mosaic[0, 1] == 100 and mosaic[1, 0] == 100 and mosaic[1, 1] == 50
    np.testing.assert_array_equal(demosaic(mosaic)[2:-2, 2:-2], flat[2:-2, 2:-2])


def test_flicker_factor_is_the_mean_light_over_each_lines_exposure() -> None:
    fx = webcam_effects(["flicker"])
    lines, exposure, phase = 1280, 1 / 30 + 0.0013, 0.7
    got = fx.flicker_factor(lines, exposure, phase)
    w = 2 * np.pi * fx.flicker_hz
    t0 = phase / w + np.arange(lines) * fx.line_time
    t = t0[:, None] + np.linspace(0.0, exposure, 4001)[None, :]
    want = np.trapezoid(1.0 + fx.flicker_depth * np.sin(w * t), t, axis=1) / exposure
    np.testing.assert_allclose(got, want, atol=1e-6)
    # bands: one period every 1 / (f * line_time) lines (384 at 100 Hz and 30 fps over 1280 lines)
    period = 1.0 / (fx.flicker_hz * fx.line_time)
    long = fx.flicker_factor(3840, exposure, phase)  # 10 periods
    spectrum = np.abs(np.fft.rfft(long - long.mean()))
    assert 3840 / np.argmax(spectrum) == pytest.approx(period, rel=0.01)
    # an exposure of whole mains cycles sees no flicker
    np.testing.assert_allclose(fx.flicker_factor(lines, 4 / fx.flicker_hz, phase), 1.0, atol=1e-6)


def flat_radiance(level: float, h: int = 640, w: int = 480) -> Radiance:
    return Radiance(np.full((h, w, 3), level, np.float32), np.zeros((h, w, 3), np.float32))


def test_drift_changes_the_global_brightness_by_a_few_percent() -> None:
    r = renderer(webcam_effects(["drift"]))
    means = np.array([r.expose(flat_radiance(120.0), seed).mean() for seed in range(60)])
    ratio = means / 120.0
    assert 0.013 < ratio.std() < 0.028 and abs(ratio.mean() - 1.0) < 0.01, (ratio.std(), ratio.mean())
    with pytest.raises(Exception, match="rng"):
        r.expose(flat_radiance(120.0))


def test_flicker_bands_run_along_columns_on_the_room_light_only() -> None:
    fx = webcam_effects(["flicker"])
    r = renderer(fx)
    frame = r.expose(flat_radiance(100.0), 3)[..., 1].astype(float)
    cols, rows = frame.mean(axis=0), frame.mean(axis=1)
    assert np.ptp(rows) < 1.0  # the sideways camera: columns are the sensor lines
    room = fx.room_light / (r.sim.params.ambient + fx.room_light)
    want = 100.0 * (1 - room + room * fx.flicker_factor(480, r.sim.params.exposure, 0.0))
    assert np.ptp(cols) == pytest.approx(np.ptp(want), rel=0.15)
    # laser light does not flicker
    laser = Radiance(np.zeros((640, 480, 3), np.float32), np.full((640, 480, 3), 100.0, np.float32))
    assert np.ptp(r.expose(laser, 3)[..., 1].mean(axis=0)) < 1.0


def test_speckle_has_the_configured_contrast_and_is_fixed_per_view(plain: Renderer) -> None:
    r = renderer(webcam_effects(["speckle"]))
    base = plain.render_radiance(20.0, {1}).laser[..., 2]
    spk = r.render_radiance(20.0, {1}).laser[..., 2]
    lit = base > 20.0
    ratio = spk[lit] / base[lit]
    assert lit.sum() > 500
    assert ratio.mean() == pytest.approx(1.0, abs=0.06)
    assert ratio.std() == pytest.approx(WEBCAM.speckle, rel=0.15)
    np.testing.assert_array_equal(r.render_radiance(20.0, {1}).laser, r.render_radiance(20.0, {1}).laser)
    assert not np.array_equal(r.render_radiance(21.0, {1}).laser[lit], spk[lit])


def test_crosstalk_puts_red_into_green_and_saturation_blooms(plain: Renderer) -> None:
    r = renderer(webcam_effects(["crosstalk"]))
    line = plain.render_radiance(20.0, {1})
    red = line.laser[..., 2] + line.ambient[..., 2]
    lit = (line.laser[..., 2] > 30.0) & (red < 150.0)
    dark = plain.expose(plain.render_radiance(20.0, {1})).astype(float)
    got = r.expose(r.render_radiance(20.0, {1})).astype(float)
    gain = (got[..., 1] - dark[..., 1])[lit] / red[lit]
    assert np.median(gain) == pytest.approx(WEBCAM.crosstalk, abs=0.02)
    sat = renderer(webcam_effects(["saturation"]))
    plain_frame = plain.expose(plain.render_radiance(20.0, {1}))[..., 2]
    sat_frame = sat.expose(sat.render_radiance(20.0, {1}))[..., 2]
    assert (sat_frame == 255).sum() > 3 * max((plain_frame == 255).sum(), 1)
    # bloom: the charge above full scale spills beside the saturated pixels, nowhere else
    unbloomed = renderer(replace(webcam_effects(["saturation"]), bloom=0.0))
    flat = unbloomed.expose(unbloomed.render_radiance(20.0, {1}))[..., 2].astype(int)
    spill = sat_frame.astype(int) - flat
    near = cv2.dilate((flat == 255).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    beside = spill[near & (flat < 250)]
    assert beside.mean() > 1.0 and np.percentile(beside, 95) >= 5, (beside.mean(), np.percentile(beside, 95))
    assert np.abs(spill[~near]).max() <= 1


def test_texture_and_gloss_change_the_light_not_the_ground_truth(plain: Renderer) -> None:
    fx = webcam_effects(["texture", "specular"])
    r = renderer(fx)
    assert isinstance(r.scene.object.albedo, PatchAlbedo) and r.scene.object.gloss == WEBCAM.gloss
    ambient = r.render_radiance(50.0).ambient
    assert not np.allclose(ambient, plain.render_radiance(50.0).ambient)
    # dark patches exist: some object pixels reflect a tenth of the laser a white one does
    colours = PatchAlbedo()(np.random.default_rng(1).uniform(-50, 50, (2000, 3)))
    assert colours[:, 2].min() < 0.1 and colours[:, 2].max() > 0.8
    for angle, laser in ((50.0, 1), (200.0, 2)):
        a, b = r.lit_points(angle, laser), plain.lit_points(angle, laser)
        np.testing.assert_array_equal(a.rows, b.rows)
        np.testing.assert_allclose(a.columns, b.columns, atol=1e-9)
        np.testing.assert_array_equal(a.surface, b.surface)


def test_webcam_preset_frames_are_reproducible_and_differ_from_the_plain_camera(plain: Renderer) -> None:
    r = renderer(WEBCAM, noise_sigma=2.0)
    a, b = r.render(30.0, {1}, 5), r.render(30.0, {1}, 5)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == (640, 480, 3)
    assert not np.array_equal(a, r.render(30.0, {1}, 6))
    assert np.abs(a.astype(int) - plain.render(30.0, {1}).astype(int)).mean() > 5


def test_make_object_keeps_gloss() -> None:
    s = make_object("box", 40.0, gloss=0.4, shininess=8.0)
    assert s.gloss == 0.4 and s.shininess == 8.0
    assert replace(WEBCAM, texture=False).active
