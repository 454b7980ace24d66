"""A mock board as an opened serial port, for in-process use with an injected clock.

A URL cannot carry a clock object, so code that drives the simulated rig on a
:class:`~lasersurf.acquisition.clock.VirtualClock` builds its port here::

    port = mock_port(clock=clock, faults=Faults(latency=0.01))
    port.firmware.table_state()
"""

from __future__ import annotations

from typing import Any

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.mock_device import Faults
from lasersurf.simulators.serial_handlers.protocol_sim import DIALECTS, MockBoard, Serial

MOCK_URLS = {"horus": "sim://horus", "fabscan": "sim://fabscan"}
MOCK_URL = MOCK_URLS["horus"]


def mock_firmware(dialect: str = "horus", *, clock: Clock, faults: Faults | None = None, **options: Any) -> MockBoard:
    """A new mock board of ``dialect`` (``horus`` or ``fabscan``); ``options`` go to its constructor."""
    if dialect not in DIALECTS:
        raise ValueError(f"dialect must be one of {sorted(DIALECTS)}, got {dialect!r}")
    return DIALECTS[dialect](clock=clock, faults=faults, **options)


def mock_port(*, clock: Clock, faults: Faults | None = None, firmware: MockBoard | None = None,
              dialect: str = "horus", baudrate: int | None = None, timeout: float | None = 0.05,
              **options: Any) -> Serial:
    """An opened ``sim://`` serial port talking to a new (or the given) mock board.

    Opening it raises DTR: a board with ``auto_reset`` (the default, as an Arduino) reboots
    and prints its hello after its boot time.

    Parameters
    ----------
    clock : Clock
        The board's clock (ignored when ``firmware`` is given).
    faults : Faults, optional
        Fault injection of the new board.
    firmware : MockBoard, optional
        Use this board instead of building one.
    dialect : str
        ``horus`` (:class:`~lasersurf.simulators.firmware.MockFirmware`) or ``fabscan``
        (:class:`~lasersurf.simulators.fabscan_firmware.MockFabScanFirmware`).
    baudrate : int, optional
        Host side speed (default: the firmware's); another rate garbles the bytes, as on a real line.
    timeout : float or None
        Read timeout in seconds of the board's clock.
    **options
        Further options of the new board (``name``, ``auto_reset``, ``boot_seconds``, ``sync_lines``...).
    """
    if firmware is None:
        firmware = mock_firmware(dialect, clock=clock, faults=faults, **options)
    port = Serial(None, firmware=firmware, baudrate=baudrate or firmware.baudrate, timeout=timeout)
    port.port = MOCK_URLS.get(dialect, MOCK_URL)
    port.open()
    return port
