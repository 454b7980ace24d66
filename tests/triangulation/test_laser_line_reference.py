"""detect_line against a straightforward reference written from its description, row by row.

The detector is vectorised for speed (histograms for the noise statistics, runs from the
above-threshold pixels, one array operation per step over all rows); the reference below does the
same steps one row, one run and one peak at a time with plain numpy (``np.median`` for the noise
statistics, ``cv2.threshold``'s Otsu, the normal equations of the weighted fit solved by
``np.linalg.solve``). Rows, widths, qualities, thresholds and dtypes must be equal, columns equal
to 1e-9 px (the fits sum in another order), over simulator frames (both rig sizes, angles, both
lasers, the webcam preset) and random frames with several lines, for every method, Otsu, the noise
threshold, ROI and mask, with and without a background.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, vase, webcam_object
from lasersurf.simulators.simrig import ciclop, ciclop_small
from lasersurf.simulators.webcam import WEBCAM
from lasersurf.triangulation.laser_line import SUPPORT_PX, SUPPORT_ROWS, DetectionConfig, detect_line, noise_thresholds
from lasersurf.triangulation.triangulate import Cylinder, laser_mask

EDGES = (0, 8, 16, 24, 32, 48, 64, 80, 96, 128, 160, 192, 224, 250, 256)


def reference_noise_thresholds(laser: np.ndarray, background: np.ndarray, factor: float, step: int = 3) -> np.ndarray:
    """Per bin of background levels: median and scaled MAD of laser - background by np.median, then the two fits."""
    lv = laser[::step, ::step].ravel().astype(np.int64)
    bv = background[::step, ::step].ravel().astype(np.int64)
    centre, offset, spread, weight = [], [], [], []
    for lo, hi in zip(EDGES[:-1], EDGES[1:]):
        inside = (bv >= lo) & (bv < hi)
        if inside.sum() >= 64:
            d = lv[inside] - bv[inside]
            med = float(np.median(d))
            centre.append(float(np.median(bv[inside])))
            offset.append(med)
            spread.append(1.4826 * float(np.median(np.abs(d - med))))
            weight.append(float(inside.sum()))
    level = np.arange(256.0)
    if not weight:
        return np.zeros(256)
    x, w = np.array(centre), np.sqrt(np.array(weight))
    off, var = np.array(offset), np.array(spread) ** 2
    if len(x) >= 2 and np.ptp(x) > 0:
        design = np.column_stack([np.ones_like(x), x]) * w[:, None]
        c0, c1 = np.linalg.lstsq(design, off * w, rcond=None)[0]
        a, b = np.linalg.lstsq(design, var * w, rcond=None)[0]
        if a < 0:
            a, b = 0.0, max(float(np.sum(w * w * var * x) / np.sum(w * w * x * x)), 0.0)
        elif b < 0:
            a, b = float(np.average(var, weights=w * w)), 0.0
    else:
        c0, c1 = float(np.average(off, weights=w * w)), 0.0
        a, b = float(np.average(var, weights=w * w)), 0.0
    return c0 + c1 * level + factor * np.sqrt(np.maximum(a + b * level, 0.0))


def channel(img: np.ndarray, name: str) -> np.ndarray:
    if img.ndim == 2:
        return img
    if name == "red":
        return img[..., 2]
    if name == "max":
        return img.max(axis=2)
    return cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb)[..., 1]


class Undecidable(Exception):
    """The reference cannot tell whether the detector keeps a peak: a test of the fit within rounding of its limit."""


def subpixel(values: np.ndarray, inside: np.ndarray, level: float, config: DetectionConfig) -> float | None:
    """Offset of the peak from the window's centre, or None; ``values`` (2h + 1,) with 0 outside the crop."""
    h = len(values) // 2
    x = np.arange(-h, h + 1.0)
    if config.method == "com":
        wgt = np.clip(values - level, 0.0, None)
        return float(np.sum(wgt * x) / np.sum(wgt)) if np.sum(wgt) > 0 else None
    if config.method == "parabolic":
        a, b, c = values
        if not inside.all() or a - 2 * b + c >= 0:
            return None
        off = 0.5 * (a - c) / (a - 2 * b + c)
        return off if abs(off) <= 1.0 else None
    used = inside & ((values > level) | ((np.abs(x) <= 1) & (values > 0.5)))
    if used.sum() < 3:
        return None
    wgt, y = values[used] ** 2, np.log(values[used])
    vander = x[used, None] ** np.arange(3)[None, :]
    normal = vander.T @ (wgt[:, None] * vander)
    det, limit = abs(np.linalg.det(normal)), 1e-9 * max(wgt.sum(), 1.0) ** 3
    if abs(det - limit) <= 1e-6 * limit:
        raise Undecidable("the fit's conditioning is at the limit")
    if det <= limit:  # ill-conditioned: refused
        return None
    c0, c1, c2 = np.linalg.solve(normal, vander.T @ (wgt * y))
    if abs(c2) <= 1e-9 * max(abs(c0), abs(c1), 1.0):
        raise Undecidable("flat top: the curvature is 0 up to rounding")  # e.g. three equal values
    if c2 > 0:
        return None
    off = -c1 / (2 * c2)
    if abs(abs(off) - h) <= 1e-9:
        raise Undecidable("the peak is at the window's edge")
    return off if abs(off) <= h else None


def reference_detect(frame: np.ndarray, background: np.ndarray | None, config: DetectionConfig, mask: np.ndarray | None) -> tuple:
    height, width = frame.shape[:2]
    r0, r1, c0, c1 = 0, height, 0, width
    if config.roi is not None:
        r0, r1 = max(config.roi[0], 0), min(config.roi[1], height)
        c0, c1 = max(config.roi[2], 0), min(config.roi[3], width)
    if mask is not None:
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            return [], [], [], [], float(config.threshold)
        r0, r1, c0, c1 = max(r0, ys.min()), min(r1, ys.max() + 1), max(c0, xs.min()), min(c1, xs.max() + 1)
    if r0 >= r1 or c0 >= c1:
        return [], [], [], [], float(config.threshold)
    pad = max(config.half_window, 1) + 2
    r0, r1, c0, c1 = max(r0 - pad, 0), min(r1 + pad, height), max(c0 - pad, 0), min(c1 + pad, width)
    laser = channel(frame, config.channel)[r0:r1, c0:c1]
    back = None if background is None else channel(background, config.channel)[r0:r1, c0:c1]
    diff = laser.astype(np.int64) - (0 if back is None else back.astype(np.int64))
    diff = np.clip(diff, 0, 255)
    keep = np.ones(diff.shape, bool) if mask is None else mask[r0:r1, c0:c1] != 0
    if config.roi is not None:
        rows, cols = np.arange(r0, r1)[:, None], np.arange(c0, c1)[None, :]
        keep &= (rows >= config.roi[0]) & (rows < config.roi[1]) & (cols >= config.roi[2]) & (cols < config.roi[3])
    diff[~keep] = 0
    thr = float(config.threshold)
    if config.otsu:
        whole = np.zeros((height, width), np.uint8)  # the rest of the frame counts as zeros
        whole[r0:r1, c0:c1] = diff
        thr = max(thr, cv2.threshold(whole, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[0])
    if back is not None and config.noise_factor > 0:
        lut = np.floor(np.clip(np.maximum(reference_noise_thresholds(laser, back, config.noise_factor), config.threshold), 0, 255))
        if config.otsu:
            lut = np.maximum(lut, min(np.floor(thr), 255))
        limit = lut[back]
        thr = max(thr, float(np.median(limit[::4, ::4])))
    else:
        limit = np.full(diff.shape, thr)
    on = diff > limit
    cw = diff.shape[1]
    runs: dict[int, list[tuple[int, int, int, int, int]]] = {}  # row -> (start, end, strength, peak, value)
    for r in range(diff.shape[0]):
        cols = np.flatnonzero(on[r])
        if len(cols) == 0:
            continue
        breaks = np.flatnonzero(np.diff(cols) > 3)  # gaps of up to 2 px are bridged
        for first, last in zip(np.r_[0, breaks + 1], np.r_[breaks, len(cols) - 1]):
            start, end = int(cols[first]), int(cols[last]) + 1
            start = 0 if start == 1 else start
            end = cw if end == cw - 1 else end
            if config.min_width <= end - start <= config.max_width:
                seg = diff[r, start:end]
                runs.setdefault(r, []).append((start, end, int(seg.sum()), start + int(np.argmax(seg)), int(seg.max())))
    single = np.full(diff.shape[0], np.nan)  # the peak of each row with one run: the continuity guide
    for r, found in runs.items():
        if len(found) == 1:
            single[r] = found[0][3]
    peaks = []
    for r in sorted(runs):
        found = runs[r]
        best = max(range(len(found)), key=lambda i: (found[i][2], -i))
        if len(found) > 1 and config.continuity_rows > 0:
            near = single[max(r - config.continuity_rows, 0) : r + config.continuity_rows + 1]
            near = near[np.isfinite(near)]
            if len(near):
                guide = float(np.median(near))
                rivals = [i for i in range(len(found)) if found[i][2] >= config.ratio * found[best][2]]
                best = min(rivals, key=lambda i: (abs(found[i][3] - guide), i))
        start, end, _, peak, value = found[best]
        h = config.half_window if config.method != "parabolic" else 1
        cols = np.arange(peak - h, peak + h + 1)
        inside = (cols + c0 >= 0) & (cols + c0 < width)
        values = np.array([float(diff[r, c]) if 0 <= c < cw else 0.0 for c in cols])
        level = float(limit[r, peak])
        off = subpixel(values, inside, level, config)
        if off is not None and -0.5 <= peak + off + c0 <= width - 0.5:
            peaks.append((r + r0, peak + off + c0, float(value), end - start))
    if config.support > 0:
        where = {row: col for row, col, _, _ in peaks}
        peaks = [p for p in peaks if sum(abs(where.get(p[0] + s * k, np.inf) - p[1]) <= SUPPORT_PX * k
                                         for k in range(1, SUPPORT_ROWS + 1) for s in (-1, 1)) >= config.support]
    return [p[0] for p in peaks], [p[1] for p in peaks], [p[2] for p in peaks], [p[3] for p in peaks], thr


def random_frame(rng: np.random.Generator, height: int, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A background with a gradient and noise, the laser shot of it (exposure change, noise) with 1-4
    lines of random width, slope, waviness and dropouts, and a rectangular mask with holes."""
    back = np.clip(rng.uniform(0, 200) + np.linspace(0, rng.uniform(0, 50), height)[:, None]
                   + rng.normal(0, rng.uniform(0, 6), (height, width)), 0, 255)
    shot = back * rng.uniform(0.95, 1.1) + rng.normal(0, rng.uniform(0, 6), (height, width))
    x, y = np.arange(width)[None, :], np.arange(height)[:, None]
    for _ in range(rng.integers(1, 5)):
        centre = rng.uniform(-5, width + 5) + rng.uniform(-0.5, 0.5) * y + rng.uniform(-3, 3) * np.sin(y / rng.uniform(5, 50))
        lit = rng.random((height, 1)) > rng.uniform(0, 0.3)
        shot = shot + rng.uniform(10, 250) * np.exp(-0.5 * ((x - centre) / rng.uniform(0.5, 6)) ** 2) * lit
    shot = np.clip(shot, 0, 255)
    frame = np.stack([np.clip(shot * rng.uniform(0, 1) + rng.normal(0, 2, shot.shape), 0, 255), shot * rng.uniform(0, 1), shot], axis=2)
    background = np.stack([back * 0.9, back * 0.8, back], axis=2)
    mask = np.zeros((height, width), bool)
    top, left = rng.integers(0, height // 2), rng.integers(0, width // 2)
    mask[top : top + rng.integers(5, height), left : left + rng.integers(5, width)] = True
    mask &= rng.random((height, width)) > rng.uniform(0, 0.2)
    return np.round(frame).astype(np.uint8), np.round(background).astype(np.uint8), mask


def random_config(rng: np.random.Generator, shape: tuple[int, ...]) -> DetectionConfig:
    choice = lambda *options: options[int(rng.integers(len(options)))]  # noqa: E731
    roi = None
    if rng.random() < 0.2:
        row, col = int(rng.integers(-5, shape[0] // 2)), int(rng.integers(-5, shape[1] // 2))
        roi = (row, row + int(rng.integers(1, shape[0])), col, col + int(rng.integers(1, shape[1])))
    return DetectionConfig(method=choice("gaussian", "com", "parabolic"), otsu=bool(rng.random() < 0.3),
                           noise_factor=choice(4.0, 0.0, 2.5), support=choice(2, 0, 1), threshold=choice(12.0, 3.0, 0.0, 25.5),
                           channel=choice("red", "red", "max", "cr"), continuity_rows=choice(5, 0, 2), half_window=choice(3, 1, 5),
                           min_width=choice(2, 1), max_width=choice(40, 8), ratio=choice(0.25, 0.9), roi=roi)


def check(frame: np.ndarray, background: np.ndarray | None, config: DetectionConfig, mask: np.ndarray | None) -> bool:
    """Whether the detection equals the reference's (assert), or False: the reference cannot decide."""
    det = detect_line(frame, background, config=config, mask=mask)
    try:
        rows, cols, quality, width, thr = reference_detect(frame, background, config, mask)
    except Undecidable:
        return False
    assert (det.rows.dtype, det.columns.dtype, det.quality.dtype, det.width.dtype) == (np.int64, np.float64, np.float64, np.int64)
    assert type(det.threshold) is float and det.threshold == thr, (det.threshold, thr, config)
    assert det.rows.tolist() == rows, config
    assert det.width.tolist() == width and det.quality.tolist() == quality, config
    np.testing.assert_allclose(det.columns, cols, rtol=0, atol=1e-9, err_msg=str(config))
    return True


def simulator_frames():
    """(frame, background, mask) over both rig sizes, the plain and the webcam camera, angles and both lasers."""
    for make, preset, angles in ((ciclop_small, "plain", (0.0, 160.0)), (ciclop_small, "webcam", (75.0,)), (ciclop, "plain", (290.0,))):
        sim = make().with_params(effects=WEBCAM) if preset == "webcam" else make()
        scene = Scene(object=webcam_object("vase", 80.0, WEBCAM) if preset == "webcam" else vase())
        renderer = Renderer(scene, sim)
        rng = np.random.default_rng(int(angles[0]))
        for angle in angles:
            background = renderer.render(angle, (), rng)
            for laser in (1, 2):
                yield renderer.render(angle, {laser}, rng), background, laser_mask(sim.rig, laser, Cylinder())


def test_detection_matches_the_reference_on_simulator_frames() -> None:
    rng = np.random.default_rng(5)
    decided = []
    for frame, background, mask in simulator_frames():
        decided.append(check(frame, background, DetectionConfig(), None))  # the defaults: whole frame, and as the grid builder calls it
        decided.append(check(frame, background, DetectionConfig(), mask))
        for _ in range(4):
            config = random_config(rng, frame.shape)
            decided.append(check(frame, background if rng.random() < 0.8 else None, config, mask if rng.random() < 0.5 else None))
    assert all(decided[:2]) and np.mean(decided) >= 0.9, decided


def test_detection_matches_the_reference_on_random_frames() -> None:
    rng = np.random.default_rng(6)
    decided = []
    for k in range(60):
        frame, background, mask = random_frame(rng, *((60, 80), (200, 120), (33, 517))[k % 3])
        if k % 10 == 9:  # grey frames
            frame, background = frame[..., 2].copy(), background[..., 2].copy()
        for _ in range(3):
            config = random_config(rng, frame.shape)
            decided.append(check(frame, background if rng.random() < 0.8 else None, config, mask if rng.random() < 0.5 else None))
    assert np.mean(decided) >= 0.8, np.mean(decided)


@pytest.mark.parametrize("step", [1, 2, 3, 4])
def test_noise_thresholds_match_the_median_reference(step: int) -> None:
    rng = np.random.default_rng(step)
    for _ in range(20):
        h, w = rng.integers(10, 300, 2)
        back = np.clip(rng.normal(rng.uniform(0, 255), rng.uniform(1, 100), (h, w)), 0, 255).astype(np.uint8)
        laser = np.clip(back * rng.uniform(0.8, 1.2) + rng.normal(0, rng.uniform(0, 30), (h, w)), 0, 255).astype(np.uint8)
        np.testing.assert_array_equal(noise_thresholds(laser, back, 3.0, step=step), reference_noise_thresholds(laser, back, 3.0, step))
