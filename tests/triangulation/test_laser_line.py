"""Laser line detection against the renderer's true lit points."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf.simulators.renderer import LitPoints, Renderer
from lasersurf.simulators.scene import Scene, vase
from lasersurf.simulators.simrig import ciclop_small
from lasersurf.triangulation.laser_line import DetectionConfig, DetectionError, detect_line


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

