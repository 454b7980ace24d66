"""What every mock board shares: fault injection, the table state it shows the camera, and its
serial output as time-stamped bytes.

A mock board is a state machine driven by an injected clock: the transport (the ``sim://``
pyserial handler or the pty server) calls ``write(data)`` when the host sends bytes, ``read()``
to collect the bytes the board has sent by now, ``next_output_time()`` to know when to look
again, and ``port_opened()`` when the host opens the port (the DTR line: an Arduino resets).
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.errors import SimulatorError

HISTORY = 64  # finished moves / laser spans kept so table_state() can look back over an exposure


class FirmwareStateError(SimulatorError):
    """A question the mock cannot answer (e.g. a state before its retained history)."""


class FaultSpecError(SimulatorError, ValueError):
    """A fault-injection option with a bad name or value."""


@dataclass(frozen=True)
class Faults:
    """Fault injection for the mock boards; line numbers count non-empty lines from 1.

    Attributes
    ----------
    latency : float
        Seconds added before every byte the board sends.
    drop : int or None
        The reply to this line is never sent (the line is still executed).
    garbage : int or None
        Random non-line bytes are sent just before the reply to this line.
    disconnect : int or None
        The link breaks when this line is sent: no reply, the port reports a disconnection.
    reset : int or None
        The board reboots on this line instead of executing it (prints its hello again).
    stuck : int or None
        This move (counting moves from 1) never finishes: the table does not turn.
    seed : int
        Seed of the garbage bytes.
    """

    latency: float = 0.0
    drop: int | None = None
    garbage: int | None = None
    disconnect: int | None = None
    reset: int | None = None
    stuck: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency) and self.latency >= 0):
            raise FaultSpecError(f"latency must be a finite number of seconds >= 0, got {self.latency!r}")
        for name in ("drop", "garbage", "disconnect", "reset", "stuck"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise FaultSpecError(f"{name} must be a line/move number >= 1 or None, got {value!r}")

    def to_dict(self) -> dict[str, float | int | None]:
        """Plain dictionary of the fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> Faults:
        """Build from a mapping of field names to values (strings are parsed).

        Parameters
        ----------
        data : mapping
            Field names to values, e.g. the query of a ``sim://`` URL.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise FaultSpecError(f"unknown fault option(s) {unknown}; expected some of {sorted(known)}")
        kwargs: dict[str, object] = {}
        for key, value in data.items():
            try:
                if key == "latency":
                    kwargs[key] = float(value)  # type: ignore[arg-type]
                elif value is None or value == "" or value == "none":
                    kwargs[key] = None if key != "seed" else 0
                else:
                    kwargs[key] = int(value)  # type: ignore[call-overload]
            except (TypeError, ValueError):
                raise FaultSpecError(f"fault option {key} must be a number, got {value!r}") from None
        return cls(**kwargs)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TableState:
    """What the turntable and lasers physically do at one instant (for the simulated camera)."""

    time: float  # clock time this state is for, seconds
    angle_deg: float  # actual table angle (quantised to whole steps), degrees, running total
    moving: bool  # True while a move is in progress
    lasers_on: frozenset[int]  # indices 1..4 currently on
    motor_enabled: bool


class Output:
    """The bytes a board has sent, each released at its clock time (plus the latency fault).

    Parameters
    ----------
    faults : Faults
        ``latency``, ``drop`` and ``garbage`` act here.
    """

    def __init__(self, faults: Faults) -> None:
        self.faults = faults
        self._rng = np.random.default_rng(faults.seed)
        self._queue: list[tuple[float, int, bytes]] = []  # (release time, sequence, bytes)
        self._seq = 0

    def emit(self, t: float, data: bytes) -> None:
        """Send ``data`` at clock time ``t``."""
        if not data:
            return
        self._seq += 1
        bisect.insort(self._queue, (t + self.faults.latency, self._seq, data))

    def reply(self, t: float, number: int, data: bytes) -> None:
        """Send the answer to non-empty line ``number`` (0: not a counted line), applying faults."""
        if number and number == self.faults.drop:
            return
        if number and number == self.faults.garbage:
            noise = [b for b in self._rng.integers(0, 256, size=6).tolist() if b not in (10, 13)]
            data = bytes(noise) + data
        self.emit(t, data)

    def release(self, now: float) -> bytes:
        """Every byte due by ``now``, once."""
        cut = bisect.bisect_right(self._queue, (now, math.inf, b""))
        ready, self._queue = self._queue[:cut], self._queue[cut:]
        return b"".join(chunk for _, _, chunk in ready)

    def next_time(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def clear(self) -> None:
        self._queue.clear()


class LaserSpans:
    """On-intervals ``[on, off)`` of one laser (``off`` may be in the future or ``inf``)."""

    def __init__(self) -> None:
        self.spans: list[tuple[float, float]] = []

    def on_at(self, t: float) -> bool:
        for on, off in reversed(self.spans):
            if on <= t < off:
                return True
            if off <= t:
                return False
        return False

    def switch_on(self, t: float, until: float = math.inf) -> None:
        """On from ``t`` (no change if it already is) until ``until`` at the latest."""
        if self.on_at(t) or until <= t:
            return
        self.spans.append((t, until))
        if len(self.spans) > HISTORY:
            del self.spans[: len(self.spans) - HISTORY]

    def switch_off(self, t: float) -> None:
        if self.spans and self.spans[-1][0] <= t < self.spans[-1][1]:
            self.spans[-1] = (self.spans[-1][0], t)


class MockDevice:
    """The host side every mock board shares: bytes in at ``clock.now()``, bytes out when due.

    Subclasses hold the firmware: ``_receive(byte, now)`` takes one byte as the serial
    interrupt does, ``_advance(now)`` runs the firmware up to ``now``, ``_next_event_time()`` says
    when it next does something, ``_power_on(t, boot=...)`` (re)starts it.

    Parameters
    ----------
    clock : Clock
        Source of time. Public attribute ``clock``.
    faults : Faults, optional
        Fault injection.
    baudrate : int
        The firmware's line speed (transports garble the bytes of a host at another rate).
    auto_reset : bool
        The board resets when a host opens the port (an Arduino's DTR line).
    boot_seconds : float
        Bootloader time after such a reset; bytes sent meanwhile are lost.
    """

    def __init__(self, *, clock: Clock, faults: Faults | None, baudrate: int, auto_reset: bool,
                 boot_seconds: float) -> None:
        if not (math.isfinite(boot_seconds) and boot_seconds >= 0):
            raise FaultSpecError(f"boot_seconds must be a finite number >= 0, got {boot_seconds!r}")
        self.clock = clock
        self.faults = faults if faults is not None else Faults()
        self.baudrate = int(baudrate)
        self.auto_reset = bool(auto_reset)
        self.boot_seconds = float(boot_seconds)
        self.lines_received = 0
        self.moves_received = 0
        self.rx_overflows = 0
        self.connected = True
        self._lock = threading.RLock()
        self._out = Output(self.faults)
        self._rx: deque[tuple[float, int]] = deque()  # bytes in the receive ring: (arrival, byte)
        self._discard_until = -math.inf  # bytes arriving earlier are lost (booting, re-initialising)

    def write(self, data: bytes) -> None:
        """Bytes from the host arrive now (``clock.now()``), one after another."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if not self.connected:
                return
            for byte in bytes(data):
                if now >= self._discard_until:
                    self._receive(byte, now)
            self._advance(now)

    def read(self) -> bytes:
        """All bytes the firmware has sent by now; each byte is returned once."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if not self.connected:
                return b""
            return self._out.release(now)

    def next_output_time(self) -> float | None:
        """Clock time at which more bytes may be readable, or None if nothing is scheduled."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if not self.connected:
                return None
            candidates = [t for t in (self._out.next_time(), self._next_event_time()) if t is not None]
            finite = [t for t in candidates if math.isfinite(t)]
            return min(finite) if finite else None

    def port_opened(self) -> None:
        """The host opened the port: with ``auto_reset`` the DTR pulse reboots the board."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if self.auto_reset and self.connected:
                self._power_on(now, boot=self.boot_seconds)

    def power_cycle(self) -> None:
        """Switch the board off and on (it restarts after the bootloader time)."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            self._power_on(now, boot=self.boot_seconds)

    def _enqueue(self, byte: int, now: float, capacity: int) -> None:
        """Into the receive ring of ``capacity`` bytes; a full ring drops it (the firmware reads as bytes come)."""
        if len(self._rx) >= capacity:
            self._advance(now)
        if len(self._rx) >= capacity:
            self.rx_overflows += 1
        else:
            self._rx.append((now, byte))

    def _receive(self, byte: int, now: float) -> None:
        raise NotImplementedError

    def _advance(self, now: float) -> None:
        raise NotImplementedError

    def _next_event_time(self) -> float | None:
        raise NotImplementedError

    def _power_on(self, t: float, *, boot: float | None) -> None:
        raise NotImplementedError


def default_sensor(channel: int, state: TableState) -> int:
    """Light reading of the mock LDR: dim ambient light plus each laser that is on, 0..1023."""
    return min(1023, 60 + 240 * len(state.lasers_on) + 3 * channel)
