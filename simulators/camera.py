"""A simulated camera: renders what the mock board's turntable and lasers show at virtual time.

It implements :class:`lasersurf.acquisition.camera.Camera`. Each :meth:`SimulatedCamera.read` exposes for
the exposure time on the board's clock (advancing it), samples the table state at several times
within the exposure and, if anything changed (the table moved, a laser switched), averages renders
at those times: a frame taken while the table turns is motion-blurred, and flagged in its metadata,
so a scan runner that does not wait for the motion to end is caught. The same light, noise
state and exposure as the last read's give that read's frame again without exposing it anew (a
runner's discarded frame after a laser change and the frame it then keeps, with the noise seeded
per table state: :class:`~lasersurf.simulators.rig_session.StateSeededCamera`).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from lasersurf.acquisition.camera import CameraSettings, CameraStateError, Frame, TableSource
from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.renderer import Radiance, Renderer


class SimulatedCameraError(SimulatorError, ValueError):
    """A simulated camera was asked for settings it cannot have."""


class SimulatedCamera:
    """A camera whose frames are rendered from the board's state on the board's clock.

    Parameters
    ----------
    renderer : Renderer
        Scene and simulated rig.
    board : TableSource
        The mock board (its ``clock`` is the camera's clock).
    rng : int, Generator or None
        Seed or generator of the sensor noise (None: fresh entropy).
    blur_samples : int
        Renders averaged over an exposure during which the state changes (>= 2).
    """

    def __init__(self, renderer: Renderer, board: TableSource, *, rng: int | np.random.Generator | None,
                 blur_samples: int = 5) -> None:
        if blur_samples < 2:
            raise SimulatedCameraError(f"blur_samples: expected >= 2, got {blur_samples}")
        self.renderer = renderer
        self.board = board
        self.rng = np.random.default_rng(rng)
        self.blur_samples = blur_samples
        cam = renderer.camera
        self._settings = CameraSettings(width=cam.width, height=cam.height, exposure=renderer.sim.params.exposure, gain=1.0)
        self._open = False
        self.frames_read = 0
        # the last exposure: light, noise state before, exposure, a copy of the frame, noise state after
        self._last: tuple[Radiance, Mapping[str, Any], float, np.ndarray, Mapping[str, Any]] | None = None

    @property
    def clock(self) -> Clock:
        return self.board.clock

    def __enter__(self) -> SimulatedCamera:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def _need(self) -> None:
        if not self._open:
            raise CameraStateError("simulated camera: not open (call open() first)")

    def configure(self, settings: CameraSettings) -> CameraSettings:
        """Exposure and gain are applied; the resolution is the rig's and cannot change."""
        self._need()
        cur = self._settings
        for key, have in (("width", cur.width), ("height", cur.height)):
            want = getattr(settings, key)
            if want is not None and want != have:
                raise SimulatedCameraError(f"{key}: the simulated rig's camera has {have} px, got a request for {want}")
        if settings.exposure is not None and not settings.exposure > 0:
            raise SimulatedCameraError(f"exposure: expected a positive time in s, got {settings.exposure}")
        if settings.gain is not None and not settings.gain > 0:
            raise SimulatedCameraError(f"gain: expected a positive factor, got {settings.gain}")
        self._settings = CameraSettings(
            width=cur.width, height=cur.height,
            exposure=cur.exposure if settings.exposure is None else float(settings.exposure),
            gain=cur.gain if settings.gain is None else float(settings.gain),
        )
        return self._settings

    def settings(self) -> CameraSettings:
        return self._settings

    def flush(self) -> None:
        """Nothing is buffered: every read starts a fresh exposure."""
        self._need()

    def read(self) -> Frame:
        """Expose now for the exposure time (advancing the board's clock) and return the frame.

        Metadata: ``angle_deg`` (at mid-exposure), ``lasers_on`` (sorted tuple, mid-exposure),
        ``moving`` (the table moved during the exposure), ``changed`` (anything changed, so the
        frame is an average over time), ``exposure_start``, ``exposure``.
        """
        self._need()
        assert self._settings.exposure is not None and self._settings.gain is not None  # the simulated camera has both
        exposure = float(self._settings.exposure)
        start = self.clock.now()
        self.clock.sleep(exposure)
        times = start + exposure * (np.arange(self.blur_samples) + 0.5) / self.blur_samples
        probe = [start, *times.tolist(), start + exposure]
        states = [self.board.table_state(t) for t in probe]
        moving = any(s.moving for s in states) or len({s.angle_deg for s in states}) > 1
        changed = moving or len({frozenset(s.lasers_on) for s in states}) > 1
        if changed:
            frames = (self.renderer.render_radiance(s.angle_deg, s.lasers_on) for s in states[1:-1])
            linear = functools.reduce(operator.add, frames) / self.blur_samples
        else:
            linear = self.renderer.render_radiance(states[0].angle_deg, states[0].lasers_on)
        scale = float(self._settings.gain) * exposure
        image = self._expose(linear, scale)
        mid = states[1 + self.blur_samples // 2]
        self.frames_read += 1
        meta = {
            "angle_deg": float(mid.angle_deg),
            "lasers_on": tuple(sorted(mid.lasers_on)),
            "moving": bool(moving),
            "changed": bool(changed),
            "exposure_start": start,
            "exposure": exposure,
            "index": self.frames_read - 1,
        }
        return Frame(image, self.clock.now(), MappingProxyType(meta))

    def _expose(self, linear: Radiance, scale: float) -> np.ndarray:
        """``renderer.expose(linear, self.rng, exposure=scale)``, or a copy of the last read's frame
        when its light (the same object: the renderer's are read-only), noise state and exposure
        were these (the noise generator is then left as that exposure left it)."""
        before = self.rng.bit_generator.state
        last = self._last
        if last is not None and last[0] is linear and last[1] == before and last[2] == scale:
            self.rng.bit_generator.state = last[4]
            return last[3].copy()
        image = self.renderer.expose(linear, self.rng, exposure=scale)
        self._last = (linear, before, scale, image.copy(), self.rng.bit_generator.state)
        return image
