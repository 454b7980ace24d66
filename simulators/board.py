"""The mock board as an opened serial port, for in-process use with an injected clock.

A URL cannot carry a clock object, so code that drives the simulated rig on a
:class:`~lasersurf.acquisition.clock.VirtualClock` builds its port here::

    port = mock_port(clock=clock, faults=Faults(latency=0.01))
    port.firmware.table_state()
"""

from __future__ import annotations

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.firmware import DEFAULT_NAME, Faults, MockFirmware
from lasersurf.simulators.serial_handlers.protocol_sim import Serial

MOCK_URL = "sim://horus"


def mock_port(*, clock: Clock, faults: Faults | None = None, name: str = DEFAULT_NAME,
              firmware: MockFirmware | None = None, baudrate: int = 115200,
              timeout: float | None = 0.05) -> Serial:
    """An opened ``sim://`` serial port talking to a new (or the given) mock firmware.

    Parameters
    ----------
    clock : Clock
        The firmware's clock (ignored when ``firmware`` is given).
    faults : Faults, optional
        Fault injection of the new firmware.
    name : str
        Firmware name in the hello (``"Horus 0.2"``).
    firmware : MockFirmware, optional
        Use this firmware instead of building one.
    baudrate : int
        Host side speed; anything but 115200 garbles the bytes, as on a real line.
    timeout : float or None
        Read timeout in seconds of the firmware's clock.
    """
    if firmware is None:
        firmware = MockFirmware(clock=clock, faults=faults, name=name)
    port = Serial(None, firmware=firmware, baudrate=baudrate, timeout=timeout)
    port.port = MOCK_URL
    port.open()
    return port
