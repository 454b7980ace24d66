"""The rig the web view drives: one board and one camera, one user of them at a time.

:class:`LiveRig` holds the opened devices (the simulated scanner's, or a real board and camera
opened from the configuration), remembers what it commanded (lasers, motor) and serialises every
use behind one lock: the Rig page's commands, the Adjust page's frames and a scan (which holds
the rig for its whole run) never interleave. :meth:`LiveRig.safe` switches every laser and the
motor off, whatever state the board is in.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from lasersurf.acquisition.board import LASERS, BoardError
from lasersurf.acquisition.camera import CameraSettings, OpenCVCamera
from lasersurf.config import ScannerConfig
from lasersurf.devices import open_rig
from lasersurf.scanning import open_simulated_scanner
from lasersurf.triangulation.rig import RigModel

log = logging.getLogger("lasersurf")

REASSERT_S = 1.0  # resend the laser state this often while streaming (the firmware's 255 s auto-off)


class RigBusyError(RuntimeError):
    """The rig is in use by a scan (or another long command); the message says by what."""


class RigCommandError(ValueError):
    """A rig command with a value the rig cannot take; the message names it and the allowed range."""


@dataclass(frozen=True)
class RigInfo:
    """What the pages show about the rig (fixed while it is open)."""

    simulated: bool
    board: str
    firmware: str | None
    camera: str
    width: int
    height: int
    lasers: tuple[int, ...]
    calibrated: bool


class LiveRig:
    """Board, camera and rig model for the web view.

    Parameters
    ----------
    board : HorusBoard
        Connected driver.
    camera : Camera
        Opened camera.
    clock : Clock
        The board's clock (virtual for the simulated rig).
    rig : RigModel, optional
        The calibration (the true rig for the simulated scanner); without it scans are refused.
    simulated : SimulatedScanner, optional
        The simulated scanner the devices belong to.
    discard_frames : int
        Frames dropped after each change of lasers (the plan's ``discard_frames``).
    camera_factory : callable, optional
        ``device -> opened camera``, for choosing another camera (real rigs only).
    wall : callable
        Monotonic seconds for re-sending the laser state (injected for tests).
    closer : callable, optional
        Closes what opened the devices (``open_rig``'s block); default: close camera and board.
    """

    def __init__(self, *, board: Any, camera: Any, clock: Any, rig: RigModel | None = None, simulated: Any = None,
                 discard_frames: int = 1, camera_factory: Callable[[str], Any] | None = None,
                 camera_name: str = "", wall: Callable[[], float] = time.monotonic,
                 closer: Callable[[], None] | None = None) -> None:
        self.board = board
        self.camera = camera
        self.clock = clock
        self.rig = rig
        self.simulated = simulated
        self.discard_frames = int(discard_frames)
        self.camera_factory = camera_factory
        self.camera_name = camera_name or ("simulated" if simulated is not None else "?")
        self.wall = wall
        self.closer = closer
        self.lasers_on: set[int] = set()
        self.motor = False
        self.busy: str | None = None
        self.generation = 0  # counts changes of the view (turns, camera settings): held frames go stale
        self._lock = threading.RLock()
        self._asserted = -float("inf")
        self._closed = False

    # ------------------------------------------------------------------ access

    @contextlib.contextmanager
    def hold(self, what: str) -> Iterator[None]:
        """Hold the rig for a long job (a scan): other users get :class:`RigBusyError` meanwhile."""
        with self._lock:
            if self.busy is not None:
                raise RigBusyError(f"the rig is busy: {self.busy}")
            self.busy = what
        try:
            yield
        finally:
            with self._lock:
                self.busy = None
                self.generation += 1
                self.lasers_on.clear()  # the scan runner switched them and the motor off
                self.motor = False

    @contextlib.contextmanager
    def _use(self) -> Iterator[None]:
        with self._lock:
            if self.busy is not None:
                raise RigBusyError(f"the rig is busy: {self.busy}")
            if self._closed:
                raise RigBusyError("the rig is closed (the server is shutting down)")
            yield

    @property
    def lasers(self) -> tuple[int, ...]:
        """The rig's lasers (the calibrated ones, else the board's four)."""
        return tuple(self.rig.laser_indices) if self.rig is not None else LASERS

    def info(self) -> RigInfo:
        settings = self.camera.settings()
        height, width = (self.rig.camera.height, self.rig.camera.width) if self.rig is not None else (
            settings.height or 0, settings.width or 0)
        return RigInfo(simulated=self.simulated is not None, board=self.board.name, firmware=self.board.version,
                       camera=self.camera_name, width=width, height=height, lasers=self.lasers,
                       calibrated=self.rig is not None)

    def state(self) -> dict[str, Any]:
        """Board and camera state as the pages show it (JSON types)."""
        settings = self.camera.settings()
        return {
            "angle_deg": float(self.board.angle_deg),
            "lasers_on": sorted(self.lasers_on),
            "motor": self.motor,
            "busy": self.busy,
            "exposure_s": settings.exposure,
            "gain": settings.gain,
        }

    # ------------------------------------------------------------------ commands

    def set_laser(self, index: int, on: bool) -> None:
        if index not in self.lasers:
            raise RigCommandError(f"laser: expected one of {list(self.lasers)}, got {index!r}")
        with self._use():
            (self.board.laser_on if on else self.board.laser_off)(index)
            (self.lasers_on.add if on else self.lasers_on.discard)(index)

    def set_motor(self, on: bool) -> None:
        with self._use():
            (self.board.motor_on if on else self.board.motor_off)()
            self.motor = bool(on)

    def turn(self, degrees: float) -> float:
        """Turn the table by ``degrees`` (motor on first); returns the new angle."""
        if not (isinstance(degrees, (int, float)) and np.isfinite(degrees) and abs(degrees) <= 3600):
            raise RigCommandError(f"turn: expected degrees in -3600..3600, got {degrees!r}")
        with self._use():
            if not self.motor:
                self.board.motor_on()
                self.motor = True
            self.generation += 1
            self.board.move_by(float(degrees))
            return float(self.board.angle_deg)

    def light_sensor(self, channel: int = 0) -> int:
        with self._use():
            return int(self.board.light_sensor(channel))

    def configure_camera(self, *, exposure_s: float | None = None, gain: float | None = None) -> CameraSettings:
        for name, value in (("exposure_s", exposure_s), ("gain", gain)):
            if value is not None and not (isinstance(value, (int, float)) and 0 < value <= 10):
                raise RigCommandError(f"{name}: expected a number in (0, 10], got {value!r}")
        with self._use():
            self.generation += 1
            return self.camera.configure(CameraSettings(exposure=exposure_s, gain=gain))

    def choose_camera(self, device: str) -> None:
        """Close the camera and open ``device`` instead (real rigs)."""
        if self.camera_factory is None:
            raise RigCommandError("camera: the simulated rig has one camera")
        with self._use():
            new = self.camera_factory(device)
            self.generation += 1
            self.camera.close()
            self.camera, self.camera_name = new, device

    def capture(self, laser: int) -> np.ndarray:
        """A frame with only ``laser`` on (0: all off), (H, W, 3) uint8 BGR.

        After a change of lasers the camera is flushed and ``discard_frames`` frames are dropped,
        as the scan runner does.
        """
        with self._use():
            want = {laser} if laser else set()
            changed = want != self.lasers_on
            now = self.wall()
            if changed or now - self._asserted >= REASSERT_S:
                for index in sorted(self.lasers_on - want):
                    self.board.laser_off(index)
                for index in sorted(want):
                    self.board.laser_on(index)
                self.lasers_on = set(want)
                self._asserted = now
            if changed:
                self.camera.flush()
                for _ in range(self.discard_frames):
                    self.camera.read()
            return self.camera.read().image

    def lasers_off(self) -> None:
        """Switch off the lasers this rig switched on."""
        with self._use():
            for index in sorted(self.lasers_on):
                self.board.laser_off(index)
            self.lasers_on.clear()

    def picture(self) -> np.ndarray:
        """A frame as the camera sees it now (lasers as they are), (H, W, 3) uint8 BGR."""
        with self._use():
            self.camera.flush()
            return self.camera.read().image

    def safe(self) -> list[str]:
        """Every laser and the motor off (also while a scan holds the rig); the problems met."""
        problems = []
        with self._lock:
            for index in LASERS:
                try:
                    self.board.laser_off(index)
                except BoardError as exc:
                    problems.append(f"laser {index} off: {exc}")
            try:
                self.board.motor_off()
            except BoardError as exc:
                problems.append(f"motor off: {exc}")
            self.lasers_on.clear()
            self.motor = False
        return problems

    def close(self) -> None:
        """Lasers and motor off, then close camera and board (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for problem in self.safe():
                log.error("closing the rig: %s", problem)
            self.camera.close()  # also one chosen on the Rig page
            try:
                if self.closer is not None:
                    self.closer()  # open_rig's block: the board (lasers and motor off again), its camera
                else:
                    self.board.close()
            except BoardError as exc:  # the link is gone: said, not raised (the server is shutting down)
                log.error("closing the board: %s", exc)


def open_live_rig(config: ScannerConfig, *, simulate: bool, rig: RigModel | None = None) -> LiveRig:
    """The simulated scanner of ``config`` or its real board and camera, opened and connected.

    Parameters
    ----------
    rig : RigModel, optional
        The calibration of a real rig (the simulated one uses its true rig model).
    """
    discard = config.plan.discard_frames
    if simulate:
        scanner = open_simulated_scanner(config)
        return LiveRig(board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                       rig=RigModel.from_dict(scanner.rig_dict()), simulated=scanner, discard_frames=discard)
    cam_cfg = config.camera
    stack = contextlib.ExitStack()
    devices = stack.enter_context(open_rig(config))  # as lasersurf scan opens them; closed by LiveRig.close

    def open_camera(device: str) -> OpenCVCamera:  # another camera chosen on the Rig page, set up the same way
        camera = OpenCVCamera(device, clock=devices.clock, stale_frames=cam_cfg.stale_frames,
                              rotation=cam_cfg.rotation)
        camera.open()
        try:
            camera.configure(CameraSettings(width=cam_cfg.width, height=cam_cfg.height, exposure=cam_cfg.exposure_s))
        except BaseException:
            camera.close()
            raise
        return camera

    return LiveRig(board=devices.board, camera=devices.camera, clock=devices.clock, rig=rig, discard_frames=discard,
                   camera_factory=open_camera, camera_name=cam_cfg.device, closer=stack.close)
