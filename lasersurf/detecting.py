"""Detection of the laser line on single frames with its overlay (``lasersurf detect``, the web view's Adjust).

The detection is the scan's: :func:`~lasersurf.triangulation.laser_line.detect_line` with the
configuration's ``[detection]`` and, given a rig model and ``[reconstruction] mask_to_crop``, the
same crop mask as :class:`~lasersurf.triangulation.grid_builder.GridBuilder` uses
(:func:`~lasersurf.triangulation.triangulate.laser_mask`).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from lasersurf.config import ScannerConfig
from lasersurf.fitting.atomic_file import atomic_write
from lasersurf.overlay import DetectionFigures, draw_overlay, mask_outline
from lasersurf.triangulation.laser_line import DetectionError, LineDetection, detect_line
from lasersurf.triangulation.rig import RigModel
from lasersurf.triangulation.triangulate import laser_mask

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_frame(path: str | os.PathLike[str]) -> np.ndarray:
    """A colour frame from an image file, (H, W, 3) uint8 BGR.

    Raises
    ------
    FileNotFoundError
        No such file.
    DetectionError
        The file is not an image OpenCV reads.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "no such image file", str(path))
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DetectionError(f"{path}: not an image file OpenCV can read (PNG, JPEG, BMP, TIFF)")
    return image


def write_image(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an image atomically, in the format its suffix names."""
    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise DetectionError(f"{path}: expected an image file name ending in {', '.join(IMAGE_SUFFIXES)}")
    ok, data = cv2.imencode(path.suffix.lower(), image)
    if not ok:
        raise DetectionError(f"{path}: OpenCV could not encode the image")
    with atomic_write(path) as fh:
        fh.write(data.tobytes())
    return path


class OverlayDetector:
    """Detects the line in frames and draws the overlay; crop masks are computed once per laser.

    Parameters
    ----------
    config : ScannerConfig
        Its ``detection``, ``crop`` and ``reconstruction.mask_to_crop`` are used.
    rig : RigModel, optional
        Without one there is no crop mask (only ``[detection] roi``).
    """

    def __init__(self, config: ScannerConfig, rig: RigModel | None = None) -> None:
        self.config = config
        self.rig = rig
        self._masks: dict[int, tuple[np.ndarray, list[np.ndarray]] | None] = {}

    def mask(self, laser: int) -> tuple[np.ndarray, list[np.ndarray]] | None:
        """(mask (H, W) bool, its outline) of laser ``laser``, or None without a rig or ``mask_to_crop``."""
        if laser not in self._masks:
            if self.rig is None or not self.config.reconstruction.mask_to_crop:
                self._masks[laser] = None
            else:
                m = laser_mask(self.rig, laser, self.config.crop)
                self._masks[laser] = (m, mask_outline(m))
        return self._masks[laser]

    def detect(self, frame: np.ndarray, background: np.ndarray | None, laser: int = 1, *,
               title: str | None = None) -> tuple[np.ndarray, DetectionFigures, LineDetection]:
        """(overlay (H, W, 3) uint8 BGR, figures, detection) of one laser frame."""
        if self.rig is not None:
            cam = self.rig.camera
            if frame.shape[:2] != (cam.height, cam.width):
                raise DetectionError(f"frame: expected {cam.width} x {cam.height} pixels (the rig's camera), "
                                     f"got {frame.shape[1]} x {frame.shape[0]}")
        crop = self.mask(laser)
        detection = detect_line(frame, background, config=self.config.detection,
                                mask=None if crop is None else crop[0])
        figures = DetectionFigures.of(detection, frame.shape[0], self.config.detection)
        overlay = draw_overlay(frame, detection, figures=figures, outline=None if crop is None else crop[1],
                               roi=self.config.detection.roi, title=title)
        return overlay, figures, detection


def detect_frame(frame: np.ndarray, background: np.ndarray | None, config: ScannerConfig, *,
                 rig: RigModel | None = None, laser: int = 1) -> tuple[np.ndarray, DetectionFigures]:
    """Overlay and figures of one frame (see :class:`OverlayDetector`)."""
    if rig is not None:
        rig.laser(laser)  # an unknown laser fails here, naming the rig's lasers
    overlay, figures, _ = OverlayDetector(config, rig).detect(frame, background, laser,
                                                              title=f"laser {laser}" if rig is not None else None)
    return overlay, figures
