"""pyserial ``sim://`` handler: a real :class:`serial.SerialBase` talking to a mock board.

URL form::

    sim://horus[?clock=system|virtual][&firmware=Horus%200.2][&baud=115200][&autoreset=1][&boot=2.0]
        [&sync=motion|queue][&latency=0.01][&drop=5][&garbage=N][&disconnect=N][&reset=N][&stuck=N][&seed=N]
    sim://fabscan[?clock=...][&firmware=v.20190211][&baud=57600][&autoreset=1][&boot=2.0][&<faults>]

``serial.serial_for_url(url, baudrate=115200, timeout=0.1)`` returns an opened :class:`Serial`;
its ``firmware`` attribute is the mock (``port.firmware.table_state()``, ``port.firmware.clock``).
Opening the port (and any later raising of DTR) resets a board with ``autoreset`` as an
Arduino does; it then prints its hello after ``boot`` seconds. Read timeouts are measured on
the firmware's clock, so with ``clock=virtual`` a read that waits for a reply advances virtual
time instead of wall time. Bytes sent at another baud rate than the firmware's (``baud``)
arrive garbled, as on a real line.
"""

from __future__ import annotations

import urllib.parse
from typing import Any, Protocol

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from lasersurf.acquisition.clock import Clock, SystemClock, VirtualClock
from lasersurf.simulators.fabscan_firmware import MockFabScanFirmware
from lasersurf.simulators.firmware import MockFirmware
from lasersurf.simulators.mock_device import Faults, FaultSpecError, TableState

POLL = 0.005  # s: wait step when nothing is scheduled (another thread may write meanwhile)
DIALECTS = {"horus": MockFirmware, "fabscan": MockFabScanFirmware}


class MockBoard(Protocol):
    """What a transport needs of a mock board (see :mod:`lasersurf.simulators.mock_device`)."""

    clock: Clock
    connected: bool
    baudrate: int

    def write(self, data: bytes) -> None: ...
    def read(self) -> bytes: ...
    def next_output_time(self) -> float | None: ...
    def port_opened(self) -> None: ...
    def table_state(self, t: float | None = None) -> TableState: ...


def garble(data: bytes) -> bytes:
    """Framing errors of a line read at the wrong speed (deterministic)."""
    return bytes((b * 37 + 11) & 0xFF for b in data)


class Serial(SerialBase):
    """Serial port whose far end is an in-process mock board."""

    BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400)
    is_open: bool

    def __init__(self, *args: Any, firmware: MockBoard | None = None, **kwargs: Any) -> None:
        self.firmware: MockBoard | None = firmware
        self._rx = bytearray()
        super().__init__(*args, **kwargs)

    # ---------------------------------------------------------------- opening

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        if self.firmware is None:
            self.firmware = firmware_from_url(self._port)
        self._rx.clear()
        self.is_open = True
        self._dtr_applied = False
        self._update_dtr_state()  # DTR rises as the port opens: an Arduino resets

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self, *args: object) -> None:
        if not isinstance(self._baudrate, int) or self._baudrate <= 0:
            raise ValueError(f"invalid baudrate: {self._baudrate!r}")

    @property
    def clock(self) -> Clock:
        """The firmware's clock: read timeouts are measured on it, and drivers may wait on it."""
        return self._fw().clock

    # ---------------------------------------------------------------- data

    def _fw(self) -> MockBoard:
        if not self.is_open or self.firmware is None:
            raise PortNotOpenError()
        return self.firmware

    def _pull(self) -> None:
        firmware = self._fw()
        data = firmware.read()
        if data and self._baudrate != firmware.baudrate:
            data = garble(data)
        self._rx += data

    def _check_link(self) -> None:
        if not self._fw().connected and not self._rx:
            raise SerialException("device reports readiness to read but returned no data "
                                  "(device disconnected or multiple access on port?)")

    @property
    def in_waiting(self) -> int:
        self._pull()
        self._check_link()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        firmware = self._fw()
        clock = firmware.clock
        virtual = isinstance(clock, VirtualClock)
        deadline = None if self._timeout is None else clock.now() + self._timeout
        while True:
            self._pull()
            self._check_link()
            if len(self._rx) >= size:
                break
            now = clock.now()
            if deadline is not None and now >= deadline:
                break
            upcoming = firmware.next_output_time()
            limits = [x for x in (upcoming, deadline) if x is not None and x > now]
            if not limits:
                if virtual and deadline is None:
                    raise SerialException("sim://: read() without timeout would wait forever: "
                                          "the mock firmware has nothing scheduled to send")
                clock.sleep(POLL)
                continue
            wait = min(limits) - now
            clock.sleep(wait if virtual else min(wait, POLL))
        data = bytes(self._rx[:size])
        del self._rx[:size]
        return data

    def write(self, data: bytes | bytearray | memoryview) -> int:
        firmware = self._fw()
        if not firmware.connected:
            raise SerialException("write failed: [Errno 5] Input/output error (device disconnected)")
        payload = bytes(data)
        firmware.write(garble(payload) if self._baudrate != firmware.baudrate else payload)
        return len(payload)

    def reset_input_buffer(self) -> None:
        self._pull()
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        self._fw()  # writes are delivered at once: nothing waits in an output buffer

    @property
    def out_waiting(self) -> int:
        self._fw()
        return 0

    # ---------------------------------------------------------------- modem lines

    def _update_break_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        """A rising DTR (port open, or ``port.dtr = True`` after False) resets a board with auto-reset."""
        level = bool(self._dtr_state)
        if level and not getattr(self, "_dtr_applied", False) and self.firmware is not None:
            self.firmware.port_opened()
        self._dtr_applied = level

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True


def firmware_from_url(url: str, *, clock: Clock | None = None) -> MockBoard:
    """Build the mock board a ``sim://horus?...`` or ``sim://fabscan?...`` URL describes.

    Parameters
    ----------
    url : str
        ``sim://horus`` or ``sim://fabscan`` with optional query options (see the module docstring).
    clock : Clock, optional
        Overrides the URL's ``clock`` option.
    """
    parts = urllib.parse.urlsplit(url)
    dialect = parts.netloc or "horus"
    if parts.scheme != "sim" or dialect not in DIALECTS:
        raise SerialException(f"expected a URL like 'sim://horus?latency=0.01' or 'sim://fabscan', got {url!r}")
    options = {key: values[-1] for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items()}
    clock_name = options.pop("clock", "system")
    if clock is None:
        if clock_name == "system":
            clock = SystemClock()
        elif clock_name == "virtual":
            clock = VirtualClock()
        else:
            raise SerialException(f"sim:// option clock must be 'system' or 'virtual', got {clock_name!r}")
    kwargs: dict[str, Any] = {}
    try:
        if "firmware" in options:
            kwargs["name"] = options.pop("firmware")
        if "baud" in options:
            kwargs["baudrate"] = int(options.pop("baud"))
        if "autoreset" in options:
            kwargs["auto_reset"] = options.pop("autoreset") not in ("0", "false", "no", "off")
        if "boot" in options:
            kwargs["boot_seconds"] = float(options.pop("boot"))
        if "sync" in options:
            if dialect != "horus":
                raise FaultSpecError("sync is an option of sim://horus only")
            sync = options.pop("sync")
            if sync not in ("motion", "queue"):
                raise FaultSpecError(f"sync must be 'motion' (horus-fw 0.2) or 'queue' (ok once queued), got {sync!r}")
            kwargs["sync_lines"] = sync == "motion"
        faults = Faults.from_dict(options)
        return DIALECTS[dialect](clock=clock, faults=faults, **kwargs)
    except ValueError as exc:
        raise SerialException(f"bad sim:// URL {url!r}: {exc}") from exc
