"""Laser line detection: one sub-pixel peak per image row of a laser frame.

Pipeline (vectorised; only the bounding box of the ROI and mask is read, in ``uint8``, and after
the threshold only the above-threshold pixels are handled):

1. Background subtraction: the laser frame minus the laser-off frame of the same step, in one
   colour channel (``red``, ``cr`` - YCrCb's red-difference, or ``max`` of B, G, R), negative
   values clipped to 0.
2. Region of interest: a rectangle and/or a boolean mask (e.g. the laser plane's footprint in the
   crop cylinder, :func:`lasersurf.triangulation.triangulate.laser_mask`); everything outside is zeroed.
3. Threshold: fixed (digital numbers) or automatic (Otsu on the difference image, never below the
   fixed value), and by default also ``noise_factor`` standard deviations of the pair's own noise
   above the pair's own offset, both per background level (:func:`noise_thresholds`): a webcam's
   photon noise grows with the brightness and its auto exposure changes the whole frame's
   brightness between the two shots, so a fixed threshold floods on bright surfaces. A 1 x 3
   closing (done on the runs) bridges dropouts of up to two pixels.
4. Segments: the runs of above-threshold pixels of each row. Runs narrower than ``min_width`` or
   wider than ``max_width`` pixels are rejected (speckle, reflections, flooded rows).
5. Choice: per row the segment with the largest summed intensity; where a row has several segments
   whose strength is within ``ratio`` of the strongest, the one nearest to the running median of
   the neighbouring rows' choices wins (continuity), so a reflection or a second line beside the
   true one is not taken because it is a little brighter.
6. Sub-pixel peak around the segment's brightest pixel, within a window clipped to the image (no
   read outside the frame, ever): ``gaussian`` (weighted least-squares parabola to the log
   intensity over ``2 * half_window + 1`` pixels, weights I^2 - Caruana's estimator), ``parabolic``
   (three-point parabola), ``com`` (windowed centre of mass of the intensity above threshold, as
   Horus). The default, ``gaussian``, was picked by the accuracy measured against the renderer's
   ground truth (see the triangulation note and ``tests/triangulation/test_laser_line.py``).
7. Support: a peak without ``support`` peaks near it in the neighbouring rows is dropped (noise
   and speckle that beat a weak line in their row; a line is continuous).

The defaults of steps 3 (``noise_factor`` 4) and 7 (``support`` 2) were chosen on the simulator's
``webcam`` preset against its exact lit points (``docs/detection.md``, ``benchmarks/detection_truth.py``);
``noise_factor = 0, support = 0`` is the detector as it was before.

The output per frame is a :class:`LineDetection`: rows, sub-pixel columns, a quality value (the
peak's background-subtracted intensity) and the segment width.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from lasersurf.loader import check_fields, limits, load
from lasersurf.triangulation.errors import TriangulationError

CHANNELS = ("red", "cr", "max")
SUPPORT_ROWS = 3
"""Rows above and below a peak searched for the peaks that support it (``DetectionConfig.support``)."""
SUPPORT_PX = 3.0
"""Column distance per row apart within which a peak supports another, px."""
METHODS = ("gaussian", "parabolic", "com")


class DetectionError(TriangulationError, ValueError):
    """Detection was given frames or options it cannot work with."""


@dataclass(frozen=True)
class DetectionConfig:
    """Options of :func:`detect_line`.

    Parameters
    ----------
    channel : {"red", "cr", "max"}
        Colour channel of the (BGR) frames the line is found in.
    threshold : float
        Fixed threshold on the background-subtracted channel, digital numbers; with ``otsu`` the
        lower bound of the automatic threshold.
    otsu : bool
        Use Otsu's threshold of the difference image (never below ``threshold``).
    noise_factor : float
        With a background frame, the threshold is also at least this many standard deviations of
        the noise above the offset of the difference, both measured on the frame pair per
        background level (:func:`noise_thresholds`); 0: off.
    method : {"gaussian", "parabolic", "com"}
        Sub-pixel peak estimator.
    half_window : int
        Half width of the peak window in pixels (``gaussian`` and ``com``).
    min_width, max_width : int
        Accepted widths of a line's above-threshold run, pixels.
    ratio : float
        Segments at least this fraction of a row's strongest compete on continuity.
    continuity_rows : int
        Half size of the window of neighbouring rows whose median column guides the choice.
    support : int
        A peak is kept only if at least this many peaks of the ``SUPPORT_ROWS`` rows above and
        below lie near it (within ``SUPPORT_PX`` px per row apart): a line is continuous, noise
        is not (0: keep every peak).
    roi : (int, int, int, int) or None
        ``(row0, row1, col0, col1)``: only rows ``row0 <= r < row1`` and columns ``col0 <= c < col1``.
    """

    channel: str = field(default="red", metadata=limits(choices=CHANNELS))
    threshold: float = field(default=12.0, metadata=limits(0))
    otsu: bool = False
    noise_factor: float = field(default=4.0, metadata=limits(0))
    method: str = field(default="gaussian", metadata=limits(choices=METHODS))
    half_window: int = field(default=3, metadata=limits(1))
    min_width: int = field(default=2, metadata=limits(1))
    max_width: int = field(default=40, metadata=limits(1))
    ratio: float = field(default=0.25, metadata=limits(0, 1, lo_open=True))
    continuity_rows: int = field(default=5, metadata=limits(0))
    support: int = field(default=2, metadata=limits(0, 2 * SUPPORT_ROWS))
    roi: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        check_fields(self, error=DetectionError)
        if self.min_width > self.max_width:
            raise DetectionError(f"max_width: expected at least min_width ({self.min_width}), got {self.max_width}")
        roi = self.roi
        if roi is not None and (roi[0] >= roi[1] or roi[2] >= roi[3]):
            raise DetectionError(f"roi: expected (row0, row1, col0, col1) with row0 < row1, col0 < col1, got {list(roi)}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        if self.roi is None:
            del d["roi"]
        else:
            d["roi"] = list(self.roi)
        return d

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], *, source: str | None = None) -> DetectionConfig:
        """Build from a mapping (a ``[detection]`` table); unknown keys, types and ranges are errors."""
        return load(cls, table, source=source, section="[detection]", error=DetectionError)


@dataclass(frozen=True, eq=False)
class LineDetection:
    """The laser line found in one frame: at most one peak per image row.

    Attributes
    ----------
    rows : (N,) int
        Image rows with a line, increasing.
    columns : (N,) float
        Sub-pixel column of the peak in each row.
    quality : (N,) float
        Background-subtracted peak intensity, digital numbers.
    width : (N,) int
        Width of the above-threshold run, pixels.
    threshold : float
        The threshold used (the fixed one or Otsu's).
    """

    rows: np.ndarray
    columns: np.ndarray
    quality: np.ndarray
    width: np.ndarray
    threshold: float

    @property
    def pixels(self) -> np.ndarray:
        """(N, 2) float ``(column, row)`` pixel positions."""
        return np.column_stack([self.columns, self.rows.astype(np.float64)])

    def __len__(self) -> int:
        return len(self.rows)


def _check_frames(frame: np.ndarray, background: np.ndarray | None) -> None:
    if not isinstance(frame, np.ndarray) or frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] != 3):
        shape = getattr(frame, "shape", type(frame).__name__)
        raise DetectionError(f"frame: expected an (H, W, 3) BGR or (H, W) grey array, got {shape}")
    if frame.dtype != np.uint8:
        raise DetectionError(f"frame: expected uint8 pixels, got {frame.dtype}")
    if background is not None and (not isinstance(background, np.ndarray) or background.shape != frame.shape or background.dtype != frame.dtype):
        shape = getattr(background, "shape", type(background).__name__)
        raise DetectionError(f"background: expected the frame's shape {frame.shape} and dtype uint8, got {shape}")


def otsu_threshold(diff: np.ndarray, *, zeros: int = 0) -> float:
    """Otsu's threshold of a difference image (clipped to 0..255), digital numbers.

    ``zeros``: further pixels of value 0 to count (the masked-out rest of a frame whose crop is
    given). Same rule as ``cv2.THRESH_OTSU``: the first level maximising the between-class variance.
    """
    u8 = diff if diff.dtype == np.uint8 else np.clip(diff, 0, 255).astype(np.uint8)
    hist = cv2.calcHist([u8], [0], None, [256], [0, 256]).ravel().astype(np.float64)
    hist[0] += zeros
    p = hist / hist.sum()
    level = np.arange(256.0)
    q1 = np.cumsum(p)
    m1 = np.cumsum(level * p)
    q2 = 1.0 - q1
    eps = float(np.finfo(np.float32).eps)
    valid = (np.minimum(q1, q2) >= eps) & (np.maximum(q1, q2) <= 1.0 - eps)
    with np.errstate(divide="ignore", invalid="ignore"):
        mu1 = m1 / q1
        mu2 = (m1[-1] - m1) / q2
        sigma = np.where(valid, q1 * q2 * (mu1 - mu2) ** 2, 0.0)
    return float(np.argmax(sigma)) if sigma.max() > 0 else 0.0


def _running_median(values: np.ndarray, half: int, at: np.ndarray) -> np.ndarray:
    """Median of the finite values within +-half positions of each position ``at`` (M,), NaN where there are none."""
    pad = np.concatenate([np.full(half, np.nan), values, np.full(half, np.nan)])
    win = pad[at[:, None] + np.arange(2 * half + 1)]
    srt = np.sort(win, axis=1)  # NaN last
    count = np.isfinite(srt).sum(axis=1)
    lo = np.clip((count - 1) // 2, 0, None)
    hi = np.clip(count // 2, 0, None)
    idx = np.arange(len(srt))
    med = 0.5 * (srt[idx, lo] + srt[idx, hi])
    return np.where(count > 0, med, np.nan)


def _subpixel(diff: np.ndarray, rows: np.ndarray, peak: np.ndarray, threshold: float | np.ndarray, config: DetectionConfig,
              col0: int = 0, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel columns (in ``diff``'s columns) and validity for integer peaks ``(rows, peak)``.

    ``threshold``: one value or one per peak (N,).

    ``diff`` may be a crop starting at image column ``col0`` of an image ``width`` columns wide:
    window samples outside the image are invalid, those outside the crop but inside the image 0.
    """
    w = diff.shape[1]
    width = w if width is None else width
    h = config.half_window if config.method != "parabolic" else 1
    offs = np.arange(-h, h + 1)
    cols = peak[:, None] + offs[None, :]
    inside = (cols + col0 >= 0) & (cols + col0 < width)
    in_crop = (cols >= 0) & (cols < w)  # within the image too
    vals = np.where(in_crop, np.take(diff, (rows * w)[:, None] + np.clip(cols, 0, w - 1)), 0).astype(np.float64)
    x = offs[None, :].astype(np.float64)
    threshold = np.asarray(threshold, dtype=np.float64).reshape(-1, 1) if np.ndim(threshold) else threshold
    if config.method == "com":
        wgt = np.clip(vals - threshold, 0.0, None)
        s = wgt.sum(axis=1)
        ok = s > 0
        off = (wgt * x).sum(axis=1) / np.where(ok, s, 1.0)
        return peak + off, ok
    if config.method == "parabolic":
        a, b, c = vals[:, 0], vals[:, 1], vals[:, 2]
        den = a - 2 * b + c
        ok = inside.all(axis=1) & (den < 0)
        off = 0.5 * (a - c) / np.where(ok, den, -1.0)
        ok &= np.abs(off) <= 1.0
        return peak + off, ok
    # gaussian: weighted LSQ of ln I = c0 + c1 x + c2 x^2, weights I^2, samples above threshold plus the peak's neighbours
    pos = inside & ((vals > threshold) | ((np.abs(x) <= 1) & (vals > 0.5)))
    y = np.log(np.where(pos, vals, 1.0))
    wgt = np.where(pos, vals * vals, 0.0)
    powers = x.T ** np.arange(5)[None, :]  # (2h + 1, 5): x^0 .. x^4
    s0, s1, s2, s3, s4 = (wgt @ powers).T
    t0, t1, t2 = ((wgt * y) @ powers[:, :3]).T
    # normal equations [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] c = t, solved by Cramer's rule
    m0, m1, m2 = s2 * s4 - s3 * s3, s1 * s4 - s2 * s3, s1 * s3 - s2 * s2
    det = s0 * m0 - s1 * m1 + s2 * m2
    n1 = s0 * (t1 * s4 - s3 * t2) - t0 * m1 + s2 * (s1 * t2 - t1 * s2)
    n2 = s0 * (s2 * t2 - t1 * s3) - s1 * (s1 * t2 - t1 * s2) + t0 * m2
    ok = (pos.sum(axis=1) >= 3) & (np.abs(det) > 1e-9 * np.maximum(s0, 1.0) ** 3)
    ok &= n2 * np.sign(det) < 0  # c2 = n2 / det < 0: a maximum
    off = -n1 / np.where(ok, 2 * n2, -1.0)
    ok &= np.abs(off) <= h
    return peak + off, ok


def _crop(shape: tuple[int, int], config: DetectionConfig, mask: np.ndarray | None, pad: int) -> tuple[int, int, int, int] | None:
    """``(row0, row1, col0, col1)``: the ROI and the mask's bounding box, grown by ``pad`` and clipped to the image."""
    h, w = shape
    r0, r1, c0, c1 = 0, h, 0, w
    if config.roi is not None:
        r0, r1, c0, c1 = max(config.roi[0], 0), min(config.roi[1], h), max(config.roi[2], 0), min(config.roi[3], w)
    if mask is not None:
        if mask.shape != (h, w):
            raise DetectionError(f"mask: expected shape {(h, w)}, got {mask.shape}")
        x, y, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask.view(np.uint8) if mask.dtype == bool else (mask != 0).view(np.uint8)))
        r0, r1, c0, c1 = max(r0, y), min(r1, y + bh), max(c0, x), min(c1, x + bw)
    if r0 >= r1 or c0 >= c1:
        return None
    return max(r0 - pad, 0), min(r1 + pad, h), max(c0 - pad, 0), min(c1 + pad, w)


def _channel_u8(frame: np.ndarray, channel: str) -> np.ndarray:
    """One channel of a (cropped) BGR or grey ``uint8`` frame, (h, w) uint8."""
    if frame.ndim == 2:
        return frame
    if channel == "red":
        return cv2.extractChannel(frame, 2)
    if channel == "max":
        return cv2.max(cv2.max(cv2.extractChannel(frame, 0), cv2.extractChannel(frame, 1)), cv2.extractChannel(frame, 2))
    return cv2.extractChannel(cv2.cvtColor(frame, cv2.COLOR_BGR2YCrCb), 1)


_EDGES = np.array([0, 8, 16, 24, 32, 48, 64, 80, 96, 128, 160, 192, 224, 250, 256])
"""Bins of background levels of :func:`noise_thresholds`."""
_BINS = len(_EDGES) - 1
_LEVEL_BIN = np.searchsorted(_EDGES, np.arange(256), side="right") - 1
_LEVELS = np.arange(256.0)
_DIFFERENCES = np.arange(-255.0, 256.0)


def _medians(counts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.median`` of each row's samples given as ``counts`` (n, k) of ascending ``values`` ((k,) or (n, k)), (n,) float:
    the middle value, or the mean of the two middle values."""
    cum = np.cumsum(counts, axis=1)
    total = cum[:, -1:]
    lo = (cum <= (total - 1) // 2).sum(axis=1)
    hi = (cum <= total // 2).sum(axis=1)
    values = np.broadcast_to(values, counts.shape)
    rows = np.arange(len(counts))
    return (values[rows, lo] + values[rows, hi]) / 2


def _histogram(images: list[np.ndarray], step: int) -> np.ndarray:
    """Counts of the level tuples of every ``step``-th row and column of (h, w) uint8 images, (256,) * len(images) float."""
    n, width, k = images[0].shape[1] // step, images[0].shape[1], len(images)
    sizes, ranges = [256] * k, [0, 256] * k
    parts = []
    if n:  # the columns 0, step, 2 step, ... are channel 0 of a step-channel view: calcHist reads them in place
        parts.append(cv2.calcHist([x[::step, : n * step].reshape(-1, n, step) for x in images], [i * step for i in range(k)], None, sizes, ranges))
    if n * step < width:  # the last column, when the width is not a multiple of step
        parts.append(cv2.calcHist([x[::step, n * step : n * step + 1] for x in images], list(range(k)), None, sizes, ranges))
    return sum(parts[1:], parts[0]).reshape(sizes)


def noise_thresholds(laser: np.ndarray, background: np.ndarray, factor: float, *, step: int = 3) -> np.ndarray:
    """Threshold of the difference ``laser - background`` per background level: (256,) float, DN.

    Two shots of one scene differ by noise that grows with the brightness (photon noise) and,
    when the camera's exposure or gain drifts between them, by a global change proportional to
    the brightness. Both are measured on the pair itself: the pixels of every ``step``-th row and
    column are binned by their background level; per bin the median of the signed difference
    (the offset) and its scaled median absolute deviation (the noise, robust to the few laser
    pixels) are fitted by ``offset = c0 + c1 B`` and ``noise^2 = a + b B`` (least squares weighted
    by the bins' counts; a, b >= 0). The threshold is ``offset + factor * noise``.

    Parameters
    ----------
    laser, background : (h, w) uint8
        One channel of the laser shot and of the laser-off shot.
    factor : float
        Standard deviations above the offset.
    step : int
        Subsampling of the statistics.
    """
    joint = _histogram([background, laser], step).ravel()  # [background level * 256 + laser level]
    pairs = np.flatnonzero(joint > 0)
    back, count = pairs >> 8, joint[pairs]
    # histograms of the difference laser - background (-255..255) and of the background level, per bin
    diffs = np.bincount(_LEVEL_BIN[back] * 511 + (pairs & 255) - back + 255, weights=count, minlength=_BINS * 511).reshape(_BINS, 511)
    levels = np.bincount(_LEVEL_BIN[back] * 256 + back, weights=count, minlength=_BINS * 256).reshape(_BINS, 256)
    counts = diffs.sum(axis=1)
    used = counts >= 64
    if not used.any():
        return np.zeros(256)
    diffs = diffs[used]
    offset = _medians(diffs, _DIFFERENCES)
    dist = np.abs(_DIFFERENCES[None, :] - offset[:, None])
    order = np.argsort(dist, axis=1, kind="stable")
    spread = 1.4826 * _medians(np.take_along_axis(diffs, order, axis=1), np.take_along_axis(dist, order, axis=1))
    x, w = _medians(levels[used], _LEVELS), np.sqrt(counts[used])
    off, var = offset, spread**2
    if len(x) >= 2 and np.ptp(x) > 0:
        design = np.column_stack([np.ones_like(x), x]) * w[:, None]
        c0, c1 = np.linalg.lstsq(design, off * w, rcond=None)[0]
        a, b = np.linalg.lstsq(design, var * w, rcond=None)[0]
        if a < 0 or b < 0:  # fit the constant or the slope alone
            a, b = (0.0, max(float(np.sum(w * w * var * x) / np.sum(w * w * x * x)), 0.0)) if a < 0 else (float(np.average(var, weights=w * w)), 0.0)
    else:
        c0, c1 = float(np.average(off, weights=w * w)), 0.0
        a, b = float(np.average(var, weights=w * w)), 0.0
    return c0 + c1 * _LEVELS + factor * np.sqrt(np.maximum(a + b * _LEVELS, 0.0))


def _difference_u8(frame: np.ndarray, background: np.ndarray | None, config: DetectionConfig, mask: np.ndarray | None,
                   box: tuple[int, int, int, int], threshold: float) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """The background-subtracted channel inside ``box``, negatives clipped, ROI and mask applied, (h, w) uint8;
    and, with ``noise_factor``, the background channel ((h, w) uint8) and the threshold per background level
    ((256,) uint8), or None: ``threshold`` everywhere."""
    r0, r1, c0, c1 = box
    img = _channel_u8(frame[r0:r1, c0:c1], config.channel)
    inside = None
    if mask is not None:
        m = mask[r0:r1, c0:c1]
        inside = m.view(np.uint8) if m.dtype == bool else (m != 0).view(np.uint8)
    limit = None
    if background is not None:
        back = _channel_u8(background[r0:r1, c0:c1], config.channel)
        if config.noise_factor > 0:
            lut = np.floor(np.clip(np.maximum(noise_thresholds(img, back, config.noise_factor), threshold), 0, 255))
            limit = back, lut.astype(np.uint8)
        img = cv2.subtract(img, back, mask=inside)  # 0 outside the mask (a new dst is cleared first)
    elif inside is not None:
        img = cv2.bitwise_and(img, img, mask=inside)
    elif frame.ndim == 2:
        img = img.copy()
    if config.roi is not None:
        q0, q1, p0, p1 = config.roi
        keep = np.zeros(img.shape, bool)
        keep[max(q0 - r0, 0) : max(q1 - r0, 0), max(p0 - c0, 0) : max(p1 - c0, 0)] = True
        img[~keep] = 0
    return img, limit


def detect_line(frame: np.ndarray, background: np.ndarray | None = None, *, config: DetectionConfig | None = None,
                mask: np.ndarray | None = None) -> LineDetection:
    """Find the laser line in a frame: at most one sub-pixel peak per image row.

    Only the bounding box of the ROI and mask (grown by the peak window) is read, in ``uint8``;
    the runs come from the few above-threshold pixels (``cv2.findNonZero``), so the cost beyond the
    crop's background subtraction and threshold is proportional to the line's length.

    Parameters
    ----------
    frame : (H, W, 3) uint8
        The frame with one laser on (BGR), or (H, W) grey.
    background : (H, W, 3) uint8, optional
        The laser-off frame of the same step (same shape), subtracted first.
    config : DetectionConfig, optional
    mask : (H, W) bool, optional
        Where the line may be (True); combined with ``config.roi``.

    Returns
    -------
    LineDetection
    """
    config = config or DetectionConfig()
    _check_frames(frame, background)
    h, w = frame.shape[:2]
    pad = max(config.half_window, 1) + 2
    box = _crop((h, w), config, mask, pad)
    if box is None:
        return _empty(float(config.threshold))
    r0, _, c0, _ = box
    diff, limit = _difference_u8(frame, background, config, mask, box, float(config.threshold))
    thr = max(config.threshold, otsu_threshold(diff, zeros=h * w - diff.size)) if config.otsu else float(config.threshold)
    if limit is not None:
        back, lut = limit
        lut = np.maximum(lut, np.uint8(min(np.floor(thr), 255))) if config.otsu else lut
        # reported: the typical threshold (the median over every 4th row and column), never below the set one
        levels = _histogram([back], 4)
        order = np.argsort(lut, kind="stable")
        thr = max(thr, float(_medians(levels[order][None], lut[order][None].astype(np.float64))[0]))
        _, on = cv2.threshold(diff, float(lut.min()), 1, cv2.THRESH_BINARY)  # the candidates: above the lowest threshold
    else:
        _, on = cv2.threshold(diff, thr, 1, cv2.THRESH_BINARY)
    nz = cv2.findNonZero(on)
    if nz is None:
        return _empty(thr)
    nz = nz.reshape(-1, 2)
    pc, pr = nz[:, 0].astype(np.int64), nz[:, 1].astype(np.int64)  # row-major order
    if limit is not None:  # those above the threshold of their background level
        at = pr * diff.shape[1] + pc
        above = np.take(diff, at) > np.take(lut, np.take(back, at))
        pc, pr = pc[above], pr[above]
        if not len(pc):
            return _empty(thr)
    # runs, with the 1 x 3 closing done on them: gaps of <= 2 px within a row are bridged, and a
    # run starting (ending) one pixel from the crop's edge reaches it (OpenCV's border rule)
    new_run = np.ones(len(pr), bool)
    new_run[1:] = (pr[1:] != pr[:-1]) | (pc[1:] > pc[:-1] + 3)
    first = np.flatnonzero(new_run)
    last = np.append(first[1:], len(pr)) - 1
    rr, sc, ec = pr[first], pc[first], pc[last] + 1
    cw = diff.shape[1]
    sc = np.where(sc == 1, 0, sc)
    ec = np.where(ec == cw - 1, cw, ec)
    width = ec - sc
    keep = (width >= config.min_width) & (width <= config.max_width)
    if not keep.any():
        return _empty(thr)
    sr, sc, ec, width = rr[keep], sc[keep], ec[keep], width[keep]
    # each run's pixels (int16, -1 past its end), its summed intensity and its brightest pixel
    span = np.arange(int(width.max()))
    cols = sc[:, None] + span[None, :]
    inseg = cols < ec[:, None]
    vals = np.where(inseg, np.take(diff, (sr * cw)[:, None] + np.minimum(cols, cw - 1)), np.int16(-1))
    strength = np.where(inseg, vals, 0).sum(axis=1)
    arg = np.argmax(vals, axis=1)
    peak = sc + arg
    peak_val = vals.max(axis=1).astype(np.float64)
    # the strongest run of each row (the first of equals); runs come by row, then column
    new_row = np.empty(len(sr), bool)
    new_row[0] = True
    np.not_equal(sr[1:], sr[:-1], out=new_row[1:])
    starts = np.flatnonzero(new_row)
    if len(starts) == len(sr):  # one run per row
        sel = starts
    else:
        count = np.diff(starts, append=len(sr))
        top = np.maximum.reduceat(strength, starts)
        sel = np.minimum.reduceat(np.where(strength == np.repeat(top, count), np.arange(len(sr)), len(sr)), starts)
        if config.continuity_rows > 0:
            sel = _continuity(sr, peak, strength, starts, count, sel, diff.shape[0], config)
    rows = sr[sel]
    level = np.take(lut, np.take(back, rows * cw + peak[sel])).astype(np.float64) if limit is not None else thr
    col, ok = _subpixel(diff, rows, peak[sel], level, config, c0, w)
    col = col + c0
    ok &= (col >= -0.5) & (col <= w - 0.5)
    if config.support > 0:
        ok[ok] = _supported(rows[ok], col[ok]) >= config.support
    return LineDetection((rows[ok] + r0).astype(np.int64), col[ok], peak_val[sel][ok], width[sel][ok].astype(np.int64), thr)


def _continuity(rows: np.ndarray, peak: np.ndarray, strength: np.ndarray, starts: np.ndarray, count: np.ndarray,
                best: np.ndarray, height: int, config: DetectionConfig) -> np.ndarray:
    """The run chosen in each row, (len(starts),) int: where a row has several runs (N runs at ``rows``,
    increasing, ``count`` of them from ``starts`` per row), of those at least ``ratio`` as strong as the
    row's strongest (``best``) the one whose ``peak`` is nearest to the running median of the peaks of
    the neighbouring rows with one run (the first of equals; ``best`` where no such row is near)."""
    group = np.repeat(np.arange(len(starts)), count)  # run -> its row's position
    multi = count > 1
    guide_col = np.full(height, np.nan)
    guide_col[rows[best[~multi]]] = peak[best[~multi]]
    many = np.flatnonzero(multi[group])
    guide = _running_median(guide_col, config.continuity_rows, rows[many])
    rivals = (strength[many] >= config.ratio * strength[best[group[many]]]) & np.isfinite(guide)
    if not rivals.any():
        return best
    cand = many[rivals]
    dist = np.abs(peak[cand] - guide[rivals])
    o = np.lexsort((dist, rows[cand]))
    first = np.ones(len(o), bool)
    first[1:] = rows[cand][o][1:] != rows[cand][o][:-1]
    win = cand[o[first]]
    chosen = best.copy()
    chosen[group[win]] = win
    return chosen


def _empty(threshold: float) -> LineDetection:
    return LineDetection(np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), threshold)


def _supported(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """For peaks at increasing, distinct ``rows`` (N,): how many peaks within ``SUPPORT_ROWS`` rows
    above and below lie within ``SUPPORT_PX`` px per row apart, (N,) int."""
    count = np.zeros(len(rows), np.int64)
    if len(rows) == 0:
        return count
    at = rows - rows[0] + SUPPORT_ROWS
    by_row = np.full(int(at[-1]) + SUPPORT_ROWS + 1, np.nan)  # the peak's column per row, NaN: none
    by_row[at] = cols
    for off in range(1, SUPPORT_ROWS + 1):
        for sign in (-1, 1):
            count += np.abs(by_row[at + sign * off] - cols) <= SUPPORT_PX * off
    return count
