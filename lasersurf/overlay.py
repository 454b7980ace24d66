"""The detection overlay: a frame with the laser line found in it, the crop region and the figures.

One picture for diagnosing detection (``lasersurf detect`` writes it, the web view's Adjust page
streams it): the camera frame as it is, the detected peak of every row in green, the region the
line is looked for in (the crop mask's outline in cyan, the ROI rectangle in yellow) and, in the
top-left corner, the figures: rows found of the frame's height, the threshold used, the median
peak intensity and width.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lasersurf.triangulation.laser_line import DetectionConfig, LineDetection

LINE_BGR = (0, 255, 0)
MASK_BGR = (255, 255, 0)
ROI_BGR = (0, 220, 255)


@dataclass(frozen=True)
class DetectionFigures:
    """What one detection found (shown on the overlay, sent to the web view, logged by ``detect``).

    Attributes
    ----------
    rows : int
        Image rows with a line.
    height : int
        Rows of the frame.
    threshold : float
        The threshold used, digital numbers (Otsu's when automatic).
    automatic : bool
        The threshold came from Otsu's method.
    median_quality : float or None
        Median background-subtracted peak intensity, digital numbers (None: no line).
    median_width : float or None
        Median width of the above-threshold runs, pixels.
    """

    rows: int
    height: int
    threshold: float
    automatic: bool
    median_quality: float | None
    median_width: float | None

    @classmethod
    def of(cls, detection: LineDetection, height: int, config: DetectionConfig) -> DetectionFigures:
        found = len(detection) > 0
        return cls(
            rows=len(detection), height=int(height), threshold=float(detection.threshold), automatic=config.otsu,
            median_quality=float(np.median(detection.quality)) if found else None,
            median_width=float(np.median(detection.width)) if found else None,
        )

    def lines(self) -> list[str]:
        """The figures as short lines of text."""
        kind = "Otsu" if self.automatic else "fixed"
        out = [f"rows found {self.rows} / {self.height}", f"threshold {self.threshold:.4g} ({kind})"]
        if self.median_quality is not None:
            out.append(f"peak {self.median_quality:.0f}, width {self.median_width:.0f} px (median)")
        else:
            out.append("no laser line found")
        return out

    def to_dict(self) -> dict[str, float | int | bool | None]:
        return {"rows": self.rows, "height": self.height, "threshold": self.threshold, "automatic": self.automatic,
                "median_quality": self.median_quality, "median_width": self.median_width}


def mask_outline(mask: np.ndarray) -> list[np.ndarray]:
    """The outer contours of a boolean (H, W) mask, for :func:`draw_overlay` (compute once per mask)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return list(contours)


def draw_overlay(frame: np.ndarray, detection: LineDetection, *, figures: DetectionFigures,
                 outline: list[np.ndarray] | None = None, roi: tuple[int, int, int, int] | None = None,
                 title: str | None = None) -> np.ndarray:
    """The frame with the detected line, the crop region and the figures drawn on it.

    Parameters
    ----------
    frame : (H, W, 3) or (H, W) uint8
        The laser frame (BGR or grey); it is not modified.
    detection : LineDetection
    figures : DetectionFigures
    outline : list of contours, optional
        The crop mask's outline (:func:`mask_outline`).
    roi : (row0, row1, col0, col1), optional
    title : str, optional
        A first line of text (e.g. which laser).

    Returns
    -------
    (H, W, 3) uint8
        BGR.
    """
    out = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.ndim == 2 else frame.copy()
    h, w = out.shape[:2]
    thick = max(1, round(max(h, w) / 640))
    if outline:
        cv2.drawContours(out, outline, -1, MASK_BGR, thick, cv2.LINE_AA)
    if roi is not None:
        r0, r1, c0, c1 = roi
        cv2.rectangle(out, (c0, r0), (c1 - 1, r1 - 1), ROI_BGR, thick)
    if len(detection):
        cols = np.clip(np.round(detection.columns).astype(np.int64), 0, w - 1)
        rows = detection.rows
        for dc in range(-thick + 1, thick):  # a line `thick` px wide, one peak per row
            out[rows, np.clip(cols + dc, 0, w - 1)] = LINE_BGR
    text = ([title] if title else []) + figures.lines()
    scale = 0.45 * max(h, w) / 640
    pad = max(2, round(6 * scale))
    sizes = [cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)[0] for t in text]
    line_h = max(s[1] for s in sizes) + pad
    box_w = max(s[0] for s in sizes) + 2 * pad
    box_h = line_h * len(text) + pad
    region = out[:box_h, :box_w]
    region[:] = (region * 0.35).astype(np.uint8)  # darken under the text so it reads on any image
    for i, t in enumerate(text):
        cv2.putText(out, t, (pad, (i + 1) * line_h), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick,
                    cv2.LINE_AA)
    return out
