"""Cameras: a device protocol and a driver over OpenCV's ``cv2.VideoCapture``.

A camera is opened, optionally configured (resolution, exposure, gain where the device supports
them), read frame by frame (BGR ``uint8`` with a timestamp from an injected clock) and closed.
Webcams buffer a few frames; after a change of scene (the table turned, a laser switched) the
frames already in the buffer show the old scene, so :meth:`Camera.flush` reads and discards them.
"""

from __future__ import annotations

import glob
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

import cv2
import numpy as np

from lasersurf.acquisition.clock import Clock, SystemClock
from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.loader import limits, load

DEFAULT_STALE_FRAMES = 4
"""Frames discarded by ``flush()``: V4L2 drivers queue 4 buffers by default."""


class CameraError(AcquisitionError):
    """A camera failed; the subclasses say how."""


class CameraUnavailableError(CameraError):
    """The camera could not be opened (absent, busy, or not a video source)."""


class NoFrameError(CameraError):
    """The camera is open but delivered no frame (unplugged, end of a file, timeout)."""


class CameraStateError(CameraError):
    """The camera was used in the wrong state (read before open, after close)."""


class CameraSettingsError(CameraError, ValueError):
    """Camera settings (from a file or a document) that are not settings a camera takes."""


@dataclass(frozen=True)
class CameraSettings:
    """Requested (or, as returned by ``configure``, applied) camera settings; None: leave as is.

    Parameters
    ----------
    width, height : int, optional
        Frame size in pixels.
    exposure : float, optional
        Exposure time in seconds (manual exposure).
    gain : float, optional
        Sensor gain in the device's units.
    """

    width: int | None = field(default=None, metadata=limits(1))
    height: int | None = field(default=None, metadata=limits(1))
    exposure: float | None = field(default=None, metadata=limits(0, lo_open=True))
    gain: float | None = field(default=None, metadata=limits(0))

    def to_dict(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "exposure": self.exposure, "gain": self.gain}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], *, source: str | None = None) -> CameraSettings:
        """Build from a mapping (``None`` values: leave as is); unknown keys, types and ranges are errors."""
        return load(cls, doc, source=source, section="camera settings", error=CameraSettingsError)


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera frame.

    Attributes
    ----------
    image : (H, W, 3) uint8
        BGR.
    timestamp : float
        Clock time at which the frame was complete (end of exposure / read returned), s.
    metadata : mapping
        Device-specific facts (a simulated camera reports the table angle, lasers, motion).
    """

    image: np.ndarray
    timestamp: float
    metadata: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))


class Camera(Protocol):
    """What the scan runner needs from a camera."""

    def open(self) -> None:
        """Open the device; raises :class:`CameraUnavailableError` if it cannot."""
        ...

    def configure(self, settings: CameraSettings) -> CameraSettings:
        """Apply the given settings (None fields untouched); returns the settings now in effect."""
        ...

    def read(self) -> Frame:
        """The next frame; raises :class:`NoFrameError` if none comes."""
        ...

    def flush(self) -> None:
        """Discard frames buffered before now (call after the scene changed)."""
        ...

    def close(self) -> None:
        """Release the device (idempotent)."""
        ...


class TableStateLike(Protocol):
    """What a camera watching the turntable reads of its state (``simulators.firmware.TableState``)."""

    @property
    def angle_deg(self) -> float: ...

    @property
    def moving(self) -> bool: ...

    @property
    def lasers_on(self) -> frozenset[int]: ...


class TableSource(Protocol):
    """A board whose physical state can be observed (e.g. ``simulators.firmware.MockFirmware``)."""

    clock: Clock

    def table_state(self, t: float | None = None) -> TableStateLike:
        """Table state at clock time ``t`` (default now)."""
        ...


ROTATIONS = {0: None, 90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


def _as_source(source: int | str) -> int | str:
    """An integer index for "0", "1", ...; device paths and URLs stay strings."""
    if isinstance(source, str) and source.strip().isdigit():
        return int(source.strip())
    return source


class OpenCVCamera:
    """A camera (index, device path such as ``/dev/video0``, file or URL) over ``cv2.VideoCapture``.

    Parameters
    ----------
    source : int or str
        Device index, device path, video file, image sequence pattern (``frames/%03d.png``) or
        stream URL.
    clock : Clock
        Timestamps frames; the system clock by default.
    backend : int, optional
        A ``cv2.CAP_*`` backend; default V4L2 on Linux for device indices and ``/dev/`` paths,
        OpenCV's choice otherwise.
    stale_frames : int
        How many buffered frames :meth:`flush` discards.
    rotation : {0, 90, 180, 270}
        Clockwise rotation applied to every frame: a Ciclop's webcam delivers landscape frames
        (1280 x 960) but is mounted in portrait, and the rig model's rows are heights.
    """

    def __init__(self, source: int | str, *, clock: Clock | None = None, backend: int | None = None,
                 stale_frames: int = DEFAULT_STALE_FRAMES, rotation: int = 0) -> None:
        if rotation not in ROTATIONS:
            raise CameraStateError(f"camera rotation must be one of {sorted(ROTATIONS)} degrees, got {rotation!r}")
        self.rotation = rotation
        self.source = _as_source(source)
        self.clock: Clock = clock if clock is not None else SystemClock()
        if backend is None:
            is_device = isinstance(self.source, int) or str(self.source).startswith("/dev/")
            backend = cv2.CAP_V4L2 if (is_device and sys.platform.startswith("linux")) else cv2.CAP_ANY
        self.backend = backend
        if stale_frames < 0:
            raise ValueError(f"stale_frames: expected >= 0, got {stale_frames}")
        self.stale_frames = stale_frames
        self._cap: cv2.VideoCapture | None = None
        self.frames_read = 0

    def __enter__(self) -> OpenCVCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._cap is not None

    def open(self) -> None:
        if self._cap is not None:
            return
        cap = cv2.VideoCapture(self.source, self.backend)
        if not cap.isOpened():
            cap.release()
            present = sorted(glob.glob("/dev/video*"))
            where = f"video devices present now: {', '.join(present)}" if present else "no /dev/video* is present now"
            raise CameraUnavailableError(
                f"camera {self.source!r}: cannot open it (absent, busy or not a video source); give the camera with "
                f"--camera: an index (0, 1...), a device (/dev/video*; {where}), a video file or a stream URL")
        self._cap = cap

    def _need(self) -> cv2.VideoCapture:
        if self._cap is None:
            raise CameraStateError(f"camera {self.source!r}: not open (call open() first)")
        return self._cap

    def configure(self, settings: CameraSettings) -> CameraSettings:
        """Apply settings the device accepts and read back what is in effect.

        Exposure (seconds) is set in V4L2's units of 100 us with auto exposure off; with other
        backends it is passed through as seconds. A setting the device ignores comes back as the
        device reports it (or None when it reports nothing).
        """
        cap = self._need()
        v4l2 = self.backend == cv2.CAP_V4L2
        if settings.width is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(settings.width))
        if settings.height is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(settings.height))
        if settings.exposure is not None:
            if v4l2:
                cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1.0)  # V4L2: 1 = manual, 3 = aperture priority
            cap.set(cv2.CAP_PROP_EXPOSURE, settings.exposure * 1e4 if v4l2 else settings.exposure)
        if settings.gain is not None:
            cap.set(cv2.CAP_PROP_GAIN, float(settings.gain))
        return self.settings()

    def settings(self) -> CameraSettings:
        """The settings the device reports now (None where it reports nothing)."""
        cap = self._need()

        def get(prop: int) -> float | None:
            value = cap.get(prop)
            return None if value <= 0 and prop != cv2.CAP_PROP_GAIN else float(value)

        w, h = get(cv2.CAP_PROP_FRAME_WIDTH), get(cv2.CAP_PROP_FRAME_HEIGHT)
        exposure = get(cv2.CAP_PROP_EXPOSURE)
        if exposure is not None and self.backend == cv2.CAP_V4L2:
            exposure *= 1e-4
        return CameraSettings(
            width=None if w is None else int(w), height=None if h is None else int(h),
            exposure=exposure, gain=get(cv2.CAP_PROP_GAIN),
        )

    def read(self) -> Frame:
        cap = self._need()
        ok, image = cap.read()
        if not ok or image is None or image.size == 0:
            raise NoFrameError(f"camera {self.source!r}: no frame (device gone, stream ended or timed out)")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        if image.dtype != np.uint8:
            raise NoFrameError(f"camera {self.source!r}: expected 8-bit frames, got {image.dtype}")
        turn = ROTATIONS[self.rotation]
        if turn is not None:
            image = cv2.rotate(image, turn)
        self.frames_read += 1
        return Frame(np.ascontiguousarray(image), self.clock.now(), MappingProxyType({"index": self.frames_read - 1}))

    def flush(self) -> None:
        """Grab and drop ``stale_frames`` buffered frames (without decoding them)."""
        cap = self._need()
        for _ in range(self.stale_frames):
            if not cap.grab():
                raise NoFrameError(f"camera {self.source!r}: no frame while discarding stale frames")
            self.frames_read += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

