"""A whole simulated scanner in one call: mock board, simulated camera, renderer, on one clock.

For tests and ``lasersurf scan --simulate``::

    scanner = simulated_scanner(shape="sphere", object_size=50.0)     # virtual clock
    runner = ScanRunner(plan, board=scanner.board, camera=scanner.camera, clock=scanner.clock,
                        rig=scanner.rig_dict(), recorder=SessionRecorder(out / "session"))

The board is the real driver (:class:`~lasersurf.acquisition.board.HorusBoard`, or
:class:`~lasersurf.acquisition.fabscan_board.FabScanBoard` with ``dialect="fabscan"``) on a
``sim://`` port onto the mock firmware of that dialect; the camera is a
:class:`~lasersurf.simulators.camera.SimulatedCamera` watching that firmware's table and lasers. Its
sensor noise is seeded per table state (angle in motor steps, lasers on), so the same capture
gives the same frame in any run: a resumed simulated scan reproduces an uninterrupted one
frame for frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import serial

from lasersurf.acquisition.board import STEPS_PER_REV, Board, HorusBoard
from lasersurf.acquisition.camera import CameraSettings, Frame
from lasersurf.acquisition.clock import Clock, VirtualClock
from lasersurf.acquisition.fabscan_board import FabScanBoard
from lasersurf.simulators.board import mock_port
from lasersurf.simulators.camera import SimulatedCamera
from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.mock_device import Faults
from lasersurf.simulators.serial_handlers.protocol_sim import MockBoard

DRIVERS: dict[str, type[Any]] = {"horus": HorusBoard, "fabscan": FabScanBoard}
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, make_object, webcam_object
from lasersurf.simulators.simrig import SimulatedRig, ciclop_small
from lasersurf.simulators.webcam import WebcamEffects


class SimulatedScannerError(SimulatorError, ValueError):
    """The simulated scanner was asked for an inconsistent set-up."""


class StateSeededCamera:
    """A :class:`SimulatedCamera` whose noise generator is re-seeded from the table state per read.

    Parameters
    ----------
    camera : SimulatedCamera
        The camera to drive (its ``rng`` is replaced before every read).
    seed : int
        Base seed of the noise.
    """

    def __init__(self, camera: SimulatedCamera, *, seed: int = 0) -> None:
        self.inner = camera
        self.seed = int(seed)

    @property
    def clock(self) -> Clock:
        return self.inner.clock

    @property
    def frames_read(self) -> int:
        return self.inner.frames_read

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def configure(self, settings: CameraSettings) -> CameraSettings:
        return self.inner.configure(settings)

    def settings(self) -> CameraSettings:
        return self.inner.settings()

    def flush(self) -> None:
        self.inner.flush()

    def read(self) -> Frame:
        state = self.inner.board.table_state()
        steps = int(round(state.angle_deg * getattr(self.inner.board, "steps_per_rev", STEPS_PER_REV) / 360.0))
        mask = sum(1 << i for i in state.lasers_on)
        self.inner.rng = np.random.default_rng([self.seed, steps % (1 << 32), mask])
        return self.inner.read()


@dataclass(eq=False)
class SimulatedScanner:
    """The parts of a simulated scanner (see :func:`simulated_scanner`)."""

    clock: Clock
    firmware: MockBoard
    port: serial.SerialBase
    board: Board
    camera: StateSeededCamera
    renderer: Renderer
    dialect: str = "horus"

    @property
    def sim(self) -> SimulatedRig:
        """The true rig and the simulation parameters."""
        return self.renderer.sim

    def rig_dict(self) -> dict[str, Any]:
        """The true rig model as a mapping (for the start document)."""
        return self.renderer.sim.rig.to_dict()

    def new_board(self, **options: Any) -> Board:
        """Another (not connected) driver on a new port onto the same firmware.

        Stands for a host that reconnects to a board that kept running (e.g. after the scanning
        process was killed). Opening the port resets a board with ``auto_reset`` (an Arduino on
        USB), so the table's position survives only on a board without it.
        """
        port = mock_port(clock=self.clock, firmware=self.firmware)
        defaults: dict[str, Any] = {"poll_interval": self.board.poll_interval} if isinstance(self.board, HorusBoard) else {}
        return DRIVERS[self.dialect](port, **{**defaults, **options})

    def close(self) -> None:
        """Close camera and board (lasers and motor off)."""
        self.camera.close()
        self.board.close()


def simulated_scanner(*, rig: SimulatedRig | None = None, scene: Scene | None = None, shape: str = "sphere",
                      object_size: float = 50.0, renderer: Renderer | None = None, clock: Clock | None = None,
                      faults: Faults | None = None, url: str | None = None, seed: int = 0, noise: bool = True,
                      effects: WebcamEffects | None = None,
                      connect: bool = True, poll_interval: float = 0.01, dialect: str = "horus",
                      auto_reset: bool = True, **board_options: Any) -> SimulatedScanner:
    """Assemble a simulated scanner.

    Parameters
    ----------
    rig : SimulatedRig, optional
        Default :func:`~lasersurf.simulators.simrig.ciclop_small` (480 x 640).
    scene : Scene, optional
        Default: ``shape`` of ``object_size`` mm on the platform before the background wall.
    shape : str
        A built-in shape name or mesh path (``sphere``, ``cylinder``, ``torus``, ``vase``, ``box``).
    object_size : float
        Size of the object, mm.
    renderer : Renderer, optional
        Reuse a renderer (building one costs seconds); ``rig`` and ``scene`` are then its own.
    clock : Clock, optional
        The board's clock; default a new :class:`VirtualClock` (ignored with ``url``).
    faults : Faults, optional
        Fault injection of the mock firmware (ignored with ``url``).
    url : str, optional
        Open the board through a ``sim://horus?...`` or ``sim://fabscan?...`` URL instead (clock,
        faults and dialect from it).
    seed : int
        Seed of the sensor noise.
    noise : bool
        False: no sensor noise (ignored with ``renderer``).
    effects : WebcamEffects, optional
        What a cheap webcam adds (:mod:`lasersurf.simulators.webcam`): on the rig's camera, and
        the texture and gloss on the object built from ``shape`` (ignored with ``renderer``).
    connect : bool
        Run the board's handshake.
    poll_interval : float
        Seconds between status queries while the table moves (horus-fw).
    dialect : str
        ``horus`` (horus-fw 0.2) or ``fabscan`` (the FabScan firmware).
    auto_reset : bool
        The mock board resets when its port is opened, as an Arduino on USB does (it then
        prints its hello after its boot time); False for a link that does not.
    **board_options
        Further driver options (``speed``, ``acceleration``, ``reply_timeout``...).
    """
    if renderer is None:
        sim = rig if rig is not None else ciclop_small()
        if not noise:
            sim = sim.with_params(noise_sigma=0.0)
        if effects is not None:
            sim = sim.with_params(effects=effects)
        if scene is None:
            scene = Scene(object=webcam_object(shape, object_size, effects) if effects is not None else make_object(shape, object_size))
        renderer = Renderer(scene, sim)
    elif rig is not None or scene is not None:
        raise SimulatedScannerError("renderer: give either a renderer or a rig/scene to build one, not both")
    if url is not None:
        if clock is not None or faults is not None:
            raise SimulatedScannerError("url: clock and faults come from the URL's options, do not pass them too")
        dialect = "fabscan" if url.startswith("sim://fabscan") else "horus"
        port = serial.serial_for_url(url, baudrate=57600 if dialect == "fabscan" else 115200, timeout=0.02)
        firmware = port.firmware
        clock = firmware.clock
    else:
        if dialect not in DRIVERS:
            raise SimulatedScannerError(f"dialect must be one of {sorted(DRIVERS)}, got {dialect!r}")
        clock = clock if clock is not None else VirtualClock()
        port = mock_port(clock=clock, faults=faults, dialect=dialect, auto_reset=auto_reset)
        firmware = port.firmware
    options = {"poll_interval": poll_interval} if dialect == "horus" else {}
    board = DRIVERS[dialect](port, clock=clock, **{**options, **board_options})
    if connect:
        board.connect()
    camera = StateSeededCamera(SimulatedCamera(renderer, firmware, rng=np.random.default_rng(seed)), seed=seed)
    camera.open()
    return SimulatedScanner(clock=clock, firmware=firmware, port=port, board=board, camera=camera, renderer=renderer,
                            dialect=dialect)
