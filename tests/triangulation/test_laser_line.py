"""Laser line detection against the renderer's true lit points."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.simulators.line_score import score_line
from lasersurf.simulators.renderer import LitPoints, Renderer
from lasersurf.simulators.scene import Scene, vase, webcam_object
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.simulators.webcam import WEBCAM
from lasersurf.triangulation.laser_line import DetectionConfig, DetectionError, detect_line, noise_thresholds


def column_errors(det, truth: LitPoints) -> tuple[np.ndarray, float]:
    """Detected minus true column on the object's rows; fraction of object rows found."""
    truth = truth.on("object")
    i = np.clip(np.searchsorted(det.rows, truth.rows), 0, max(len(det.rows) - 1, 0))
    hit = det.rows[i] == truth.rows
    return det.columns[i[hit]] - truth.columns[hit], float(hit.mean())


def scan_errors(renderer: Renderer, config: DetectionConfig, noisy: bool) -> tuple[np.ndarray, float]:
    rng = np.random.default_rng(3) if noisy else None
    errs, found = [], []
    for angle in (0.0, 100.0, 230.0):
        background = renderer.render(angle, (), rng)
        for laser in (1, 2):
            det = detect_line(renderer.render(angle, {laser}, rng), background, config=config)
            e, f = column_errors(det, renderer.lit_points(angle, laser))
            errs.append(e)
            found.append(f)
    return np.concatenate(errs), float(np.mean(found))


@pytest.fixture(scope="module")
def vase_scene() -> tuple[Renderer, Renderer]:
    scene = Scene(object=vase(90.0, 60.0))
    return Renderer(scene, ciclop_small(noise_sigma=0.0)), Renderer(scene, ciclop_small())


@pytest.mark.parametrize("noisy, limit", [(False, 0.05), (True, 0.2)], ids=["noise-free", "default-noise"])
def test_default_detection_meets_the_accuracy_targets(vase_scene, noisy: bool, limit: float) -> None:
    renderer = vase_scene[1] if noisy else vase_scene[0]
    err, found = scan_errors(renderer, DetectionConfig(), noisy)
    rms = float(np.sqrt(np.mean(err**2)))
    assert len(err) > 500 and found > 0.95, (len(err), found)
    assert rms <= limit, rms


def test_gaussian_default_beats_centre_of_mass_and_parabola(vase_scene) -> None:
    rms = {}
    for method in ("gaussian", "com", "parabolic"):
        err, _ = scan_errors(vase_scene[1], DetectionConfig(method=method), True)
        rms[method] = float(np.sqrt(np.mean(err**2)))
    assert rms["gaussian"] < rms["com"] and rms["gaussian"] < rms["parabolic"], rms


def synthetic_line(h: int = 60, w: int = 80, centre: float = 40.3, sigma: float = 1.2, peak: float = 150.0) -> np.ndarray:
    x = np.arange(w)[None, :]
    c = centre + 0.05 * np.arange(h)[:, None]
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 2] = np.round(peak * np.exp(-0.5 * ((x - c) / sigma) ** 2)).astype(np.uint8)
    return img


def test_continuity_prefers_the_line_over_a_brighter_reflection() -> None:
    img = synthetic_line()
    refl = synthetic_line(centre=15.0, peak=200.0)
    img[20:24] = np.maximum(img[20:24], refl[20:24])
    det = detect_line(img)
    assert len(det) == 60
    true = 40.3 + 0.05 * det.rows
    assert np.abs(det.columns - true).max() < 0.05
    # without continuity the brighter reflection wins its rows
    det2 = detect_line(img, config=DetectionConfig(continuity_rows=0))
    assert np.abs(det2.columns[20:24] - (15.0 + 0.05 * det2.rows[20:24])).max() < 0.1


def test_lines_at_the_image_border_never_index_outside() -> None:
    for centre in (0.0, 0.4, 78.7, 79.0):
        img = synthetic_line(centre=centre - 0.05 * 30, sigma=1.0)
        for method in ("gaussian", "com", "parabolic"):
            det = detect_line(img, config=DetectionConfig(method=method))
            assert np.all((det.columns >= -0.5) & (det.columns <= 79.5))


def test_width_limits_roi_mask_otsu_and_channels() -> None:
    img = synthetic_line(sigma=1.2)
    assert len(detect_line(img, config=DetectionConfig(max_width=3))) == 0  # too wide
    assert len(detect_line(synthetic_line(sigma=0.3), config=DetectionConfig(min_width=3))) == 0  # too narrow
    det = detect_line(img, config=DetectionConfig(roi=(10, 30, 0, 80)))
    assert det.rows.min() == 10 and det.rows.max() == 29
    mask = np.zeros(img.shape[:2], bool)
    mask[:, :30] = True
    assert len(detect_line(img, mask=mask)) == 0
    det = detect_line(img, config=DetectionConfig(otsu=True))
    assert det.threshold > 12 and len(det) == 60
    dark = np.zeros_like(img)  # Cr is 128 for grey: it needs the background subtracted
    for channel in ("cr", "max"):
        d = detect_line(img, dark, config=DetectionConfig(channel=channel))
        assert len(d) == 60 and np.abs(d.columns - (40.3 + 0.05 * d.rows)).max() < 0.1
    # background subtraction removes a static bright stripe
    bg = synthetic_line(centre=10.0, peak=250.0)
    det = detect_line(np.maximum(img, bg), bg)
    assert np.abs(det.columns - (40.3 + 0.05 * det.rows)).max() < 0.05


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(DetectionError, match="channel"):
        DetectionConfig(channel="green")
    with pytest.raises(DetectionError, match="uint8"):
        detect_line(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(DetectionError, match="background"):
        detect_line(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(DetectionError, match="roi"):
        DetectionConfig(roi=(5, 2, 0, 3))
    cfg = DetectionConfig(otsu=True, roi=(1, 2, 3, 4))
    assert DetectionConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(("table", "message"), [
    ({"chanel": "red"}, "f.toml: [detection] unknown key 'chanel'; expected one of channel, threshold"),
    ({"threshold": -1}, "f.toml: [detection] threshold: expected a number >= 0, got -1"),
    ({"ratio": 0}, "f.toml: [detection] ratio: expected a number in (0, 1], got 0"),
    ({"min_width": 5, "max_width": 4}, "f.toml: [detection] max_width: expected at least min_width (5), got 4"),
    ({"roi": [1, 2, 3]}, "f.toml: [detection] roi: expected four integers, got [1, 2, 3]"),
])
def test_detection_tables_are_loaded_strictly(table: dict, message: str) -> None:
    with pytest.raises(DetectionError) as info:
        DetectionConfig.from_dict(table, source="f.toml")
    assert str(info.value).startswith(message)



# ------------------------------------------------------------------ webcam-proof defaults (issue 15)

BEFORE = DetectionConfig(noise_factor=0.0, support=0)  # the detector before issue 15: a fixed 12 DN threshold
TUNED = DetectionConfig()  # noise-adaptive threshold and continuity (the defaults)


@pytest.fixture(scope="module")
def webcam_vase() -> Renderer:
    return Renderer(Scene(object=webcam_object("vase", 80.0, WEBCAM)), ciclop_small().with_params(effects=WEBCAM))


def webcam_scores(renderer: Renderer, config: DetectionConfig) -> tuple[float, float]:
    """Found fraction of truly lit rows and off-line fraction of peaks over 3 angles x 2 lasers."""
    rng = np.random.default_rng(11)
    found = lit = off = peaks = 0
    for angle in (20.0, 140.0, 260.0):
        background = renderer.render(angle, (), rng)
        for laser in (1, 2):
            det = detect_line(renderer.render(angle, {laser}, rng), background, config=config)
            s = score_line(det.rows, det.columns, renderer.lit_points(angle, laser))
            found, lit, off, peaks = found + s.found, lit + s.lit_rows, off + s.off_line, peaks + s.peaks
    return found / lit, off / peaks


def test_noise_threshold_and_support_keep_peaks_on_the_line_on_the_webcam_preset(webcam_vase: Renderer) -> None:
    # the 480 x 640 rig: its line has fewer DN per pixel than the C270-sized one's, so fewer rows are found
    found, off = webcam_scores(webcam_vase, TUNED)
    found_before, off_before = webcam_scores(webcam_vase, BEFORE)
    assert found >= 0.85 and off <= 0.01, (found, off)  # measured 0.896 and 0.003
    assert off_before > 2 * off, (off_before, off)


def test_noise_threshold_and_support_lose_nothing_on_the_plain_cameras(vase_scene) -> None:
    for renderer in vase_scene:
        new = webcam_scores(renderer, TUNED)
        old = webcam_scores(renderer, BEFORE)
        assert new[0] >= old[0] - 0.002 and new[1] <= old[1] + 1e-9, (new, old)


def brightness_pair(gain: float, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A background with levels 20..180 down the rows, and the laser shot of it: every pixel
    ``gain`` times brighter (auto exposure), photon noise, a vertical line at column 60.3."""
    rng = np.random.default_rng(seed)
    h, w = 200, 120
    level = np.linspace(20.0, 180.0, h)[:, None] * np.ones((1, w))
    noise = lambda x: x + rng.standard_normal(x.shape) * np.sqrt(4.0 + 0.1 * x)  # noqa: E731
    line = 60.0 * np.exp(-0.5 * ((np.arange(w)[None, :] - 60.3) / 1.3) ** 2)
    bg = np.clip(noise(level), 0, 255)
    fr = np.clip(noise(level * gain) + line, 0, 255)
    to_u8 = lambda x: np.repeat(np.round(x).astype(np.uint8)[..., None], 3, axis=2)  # noqa: E731
    return to_u8(fr), to_u8(bg)


def test_a_global_brightness_change_does_not_flood_the_noise_threshold() -> None:
    frame, background = brightness_pair(1.1)  # auto exposure stepped by 10 % between the shots
    det = detect_line(frame, background, config=TUNED)
    assert len(det) >= 195 and np.abs(det.columns - 60.3).max() < 1.0
    # a fixed 12 DN threshold floods where 10 % of the background exceeds it: wide runs, peaks off the line
    before = detect_line(frame, background, config=BEFORE)
    assert np.mean(np.abs(before.columns - 60.3) > 1.0) > 0.1 and np.median(before.width) > 2 * np.median(det.width)


def test_noise_thresholds_recover_the_pairs_offset_and_noise() -> None:
    rng = np.random.default_rng(4)
    b = rng.integers(10, 240, (400, 400)).astype(np.float64)
    sigma = np.sqrt(3.0 + 0.4 * b)
    laser = np.clip(np.round(b * 1.05 + rng.standard_normal(b.shape) * sigma), 0, 255).astype(np.uint8)
    back = np.clip(np.round(b), 0, 255).astype(np.uint8)
    thr = noise_thresholds(laser, back, 4.0)
    for level in (30, 100, 200):
        assert thr[level] == pytest.approx(0.05 * level + 4.0 * np.sqrt(3.0 + 0.4 * level), rel=0.1), level


def test_support_drops_isolated_peaks_and_keeps_the_line() -> None:
    img = synthetic_line()
    img[30] = 0
    img[30, 4:9, 2] = (60, 150, 200, 150, 60)  # a speckle far from the line in a row where the line drops out
    det = detect_line(img)
    assert 30 not in det.rows and len(det) == 59
    assert 30 in detect_line(img, config=DetectionConfig(support=0)).rows
    with pytest.raises(DetectionError, match="support"):
        DetectionConfig(support=7)
