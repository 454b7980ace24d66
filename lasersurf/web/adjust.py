"""The Adjust page's stream: camera frames with the detected laser line, as Horus's adjustment workbench.

While the controlling page shows Adjust (and no scan holds the rig) a thread takes, per frame, the laser-off
background (when background subtraction is on) and the frame with the chosen laser alone, runs
the scan's detection on them (:class:`~lasersurf.detecting.OverlayDetector`) and publishes the
overlay as a JPEG with the figures. Its rate is capped (``max_fps``); the rate it reaches is
measured and sent along. The background is taken for every frame (``background="each"``: two
changes of lasers per frame, with the plan's discarded frames after each), or *held*
(``"held"``, the default): taken again after anything that changes the view (a turn, the
exposure, another camera or laser) and every :data:`HOLD_S` seconds, so most frames need one
capture; or not at all (``"none"``). Watching pages on Adjust get the frames too. When the controlling page
leaves Adjust the lasers go off.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from lasersurf.detecting import OverlayDetector
from lasersurf.web.hub import Hub
from lasersurf.web.rig import LiveRig, RigBusyError

log = logging.getLogger("lasersurf")

JPEG_QUALITY = 80
HOLD_S = 2.0  # a held background is taken again after this many seconds (ambient light drifts)
BACKGROUNDS = ("held", "each", "none")


@dataclass(frozen=True)
class AdjustSettings:
    """What the Adjust stream shows: which laser, and how the laser-off background is taken."""

    laser: int = 1
    background: str = "held"

    def to_dict(self) -> dict[str, Any]:
        return {"laser": self.laser, "background": self.background}


class AdjustStream:
    """The thread publishing overlay frames while pages watch Adjust.

    Parameters
    ----------
    rig : LiveRig
    hub : Hub
    detector : OverlayDetector
        Replaced with :meth:`set_detector` when the detection options change.
    active : callable
        Whether to stream now (the controlling page is on Adjust and no scan holds the rig).
    max_fps : float
        Upper bound of the frame rate (the rest of the time is left to the machine).
    wall : callable
        Monotonic seconds (pacing and the measured rate).
    sleep : callable
        Waits that many seconds (pacing).
    """

    def __init__(self, rig: LiveRig, hub: Hub, detector: OverlayDetector, *, active: Callable[[], bool],
                 max_fps: float = 15.0,
                 wall: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        self.rig = rig
        self.hub = hub
        self.detector = detector
        self.active = active
        self.settings = AdjustSettings(laser=rig.lasers[0])
        self.max_fps = float(max_fps)
        self.wall = wall
        self.sleep = sleep
        self.fps: float | None = None
        self.frames = 0
        self.error: str | None = None
        self._wake = threading.Event()
        self._quit = threading.Event()
        self._lit = False
        self._held: tuple[int, float, np.ndarray] | None = None  # (rig generation, time, frame)
        self._thread = threading.Thread(target=self._run, name="adjust-stream", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def wake(self) -> None:
        """Re-check whether to stream (a page arrived or left, a scan ended, settings changed)."""
        self._wake.set()

    def set_detector(self, detector: OverlayDetector) -> None:
        self.detector = detector
        self.wake()

    def set_settings(self, **changes: Any) -> AdjustSettings:
        self.settings = replace(self.settings, **changes)
        self.wake()
        return self.settings

    def stop(self) -> None:
        self._quit.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)

    def _run(self) -> None:
        last = None
        while not self._quit.is_set():
            if not self.active() or self.rig.busy is not None:
                self._dark()
                last = None
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            t0 = self.wall()
            try:
                self._frame()
                self.error = None
            except RigBusyError:
                continue
            except Exception as exc:  # a camera or board failure: say it on the page, keep trying slowly
                message = f"{type(exc).__name__}: {exc}"
                if message != self.error:
                    log.error("adjust stream: %s", message)
                    self.hub.publish({"type": "error", "where": "adjust", "message": message})
                self.error = message
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            now = self.wall()
            if last is not None:
                dt = max(now - last, 1e-6)
                self.fps = 1.0 / dt if self.fps is None else 0.8 * self.fps + 0.2 / dt
            last = now
            wait = 1.0 / self.max_fps - (now - t0)
            if wait > 0:
                self.sleep(wait)

    def _frame(self) -> None:
        settings, detector = self.settings, self.detector
        background = self._background(settings)
        frame = self.rig.capture(settings.laser)
        self._lit = True
        overlay, figures, _ = detector.detect(frame, background, settings.laser, title=f"laser {settings.laser}")
        ok, jpeg = cv2.imencode(".jpg", overlay, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError("JPEG encoding of the overlay failed")
        self.frames += 1
        header = {"seq": self.frames, "laser": settings.laser, "background": settings.background,
                  "figures": figures.to_dict(), "lines": figures.lines(), "fps": self.fps,
                  "width": int(frame.shape[1]), "height": int(frame.shape[0])}
        self.hub.publish_binary("frame", header, jpeg.tobytes())

    def _background(self, settings: AdjustSettings) -> np.ndarray | None:
        if settings.background == "none":
            return None
        if settings.background == "each":
            return self.rig.capture(0)
        key, now = self.rig.generation, self.wall()
        held = self._held
        if held is None or held[0] != key or now - held[1] >= HOLD_S:
            held = self._held = (key, now, self.rig.capture(0))
        return held[2]

    def _dark(self) -> None:
        """Lasers off once the stream pauses (nobody on Adjust)."""
        if self._lit and self.rig.busy is None:
            try:
                self.rig.lasers_off()
            except RigBusyError:
                return
            except Exception as exc:
                log.error("adjust stream: switching the lasers off failed: %s", exc)
            self._lit = False
