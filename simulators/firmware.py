"""A stateful mock of the horus-fw 0.2 firmware (a GRBL 0.9 fork): bytes in, bytes out.

The mock keeps the board's state (angle in whole motor steps, motion queue, lasers, motor,
settings) and answers exactly like the firmware: ``ok`` / ``error: <text>`` per line, the
real-time ``?`` status ``<Idle,MPos:x,y,z,WPos:x,y,z>``, the hello on Ctrl-X. Time comes from an
injected :class:`~lasersurf.acquisition.clock.Clock`, so with a :class:`~lasersurf.acquisition.clock.VirtualClock` a
full revolution takes no wall time. Everything is evaluated lazily at ``clock.now()`` whenever the
host writes or reads.

Behaviour taken from horus-fw / GRBL 0.9 (``protocol.c``, ``gcode.c``, ``report.c``):

- ``\\r`` and ``\\n`` each end a line; an empty line is answered ``ok`` (so a host sending
  ``\\r\\n`` gets two replies per command, as from the real board); spaces, control characters and
  ``( comments )`` are dropped, letters are upper-cased, lines over 79 characters give
  ``error: Line overflow``.
- ``G1X<deg>`` queues an absolute move (``ok`` once queued), ``G1F<deg/s>`` sets the feed rate,
  ``G50`` zeroes the position, ``M17``/``M18`` motor on/off, ``M71T<n>``/``M70T<n>`` laser n on/off,
  ``M50T<n>`` prints a sensor reading line before ``ok``, ``$120=<deg/s^2>`` the acceleration,
  ``$X`` unlocks an alarm, ``$`` prints the help.
- A Ctrl-X during motion aborts it: ``ALARM: Abort during cycle``, the hello, then
  ``['$H'|'$X' to unlock]``; g-code is refused with ``error: Alarm lock`` until ``$X``.
- A laser switches itself off 255 s after it was switched on.

Modelling choices (documented, not firmware facts): laser commands and ``G50`` wait until all
queued motion has ended before they act and answer (the issue's horus-fw 0.2 timing); each move
is its own trapezoid that starts and ends at rest (no junction blending); the planner queue is
unbounded; bytes that follow a Ctrl-X in the same write are lost in the reset, as they are on
the board; a soft reset switches the lasers and the motor off; ``M0``/``M2`` are not modelled.
"""

from __future__ import annotations

import bisect
import math
import re
import threading
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.errors import SimulatorError

STEPS_PER_REV = 3200
DEFAULT_SPEED = 180.0  # deg/s
DEFAULT_ACCELERATION = 180.0  # deg/s^2
LASER_AUTO_OFF = 255.0  # s
LINE_BUFFER_SIZE = 80
DEFAULT_NAME = "Horus 0.2"
HISTORY = 64  # finished moves kept so table_state() can look back over an exposure

_NUMBER = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)")
_SETTING = re.compile(r"^\$(\d+)=(.*)$")
_HELP = (
    "$$ (view settings)\r\n$# (view # parameters)\r\n$G (view parser state)\r\n"
    "$I (view build info)\r\n$N (view startup blocks)\r\n$x=value (save setting)\r\n"
    "$Nx=line (save startup block)\r\n$C (check gcode mode)\r\n$X (kill alarm lock)\r\n"
    "~ (cycle start)\r\n! (feed hold)\r\n? (current status)\r\nctrl-x (reset)\r\n"
)


class FirmwareStateError(SimulatorError):
    """A question the mock cannot answer (e.g. a state before its retained history)."""


class FaultSpecError(SimulatorError, ValueError):
    """A fault-injection option with a bad name or value."""


@dataclass(frozen=True)
class Faults:
    """Fault injection for :class:`MockFirmware`; line numbers count non-empty lines from 1.

    Attributes
    ----------
    latency : float
        Seconds added before every byte the firmware sends.
    drop : int or None
        The reply to this line is never sent (the line is still executed).
    garbage : int or None
        Random non-line bytes are sent just before the reply to this line.
    disconnect : int or None
        The link breaks when this line is sent: no reply, the port reports a disconnection.
    reset : int or None
        The board reboots on this line instead of executing it (prints the hello again).
    stuck : int or None
        This G1 move (counting moves from 1) never finishes: the status stays ``Run``.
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


@dataclass(frozen=True)
class _Move:
    """One queued trapezoidal move between whole-step positions."""

    start: float  # clock time the motion begins, s
    start_steps: int
    end_steps: int
    speed: float  # deg/s
    acceleration: float  # deg/s^2
    stuck: bool

    @property
    def duration(self) -> float:
        if self.stuck:
            return math.inf
        return trapezoid_time(abs(self.end_steps - self.start_steps) * 360.0 / STEPS_PER_REV,
                              self.speed, self.acceleration)

    @property
    def end(self) -> float:
        return self.start + self.duration

    def steps_at(self, t: float) -> int:
        """Whole-step position at time ``t`` (steps are only taken once fully travelled)."""
        if self.stuck or t <= self.start:
            return self.start_steps
        if t >= self.end:
            return self.end_steps
        travelled = trapezoid_distance(t - self.start,
                                       abs(self.end_steps - self.start_steps) * 360.0 / STEPS_PER_REV,
                                       self.speed, self.acceleration)
        done = min(int(math.floor(travelled * STEPS_PER_REV / 360.0 + 1e-9)),
                   abs(self.end_steps - self.start_steps))
        return self.start_steps + (done if self.end_steps > self.start_steps else -done)


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move with a trapezoidal (or triangular) speed profile.

    Parameters
    ----------
    distance : float
        Path length, degrees (>= 0).
    speed, acceleration : float
        Cruise speed (deg/s) and acceleration (deg/s^2), both > 0.
    """
    if distance <= 0:
        return 0.0
    ramp = speed * speed / acceleration  # distance of both ramps at full speed
    if distance >= ramp:
        return 2.0 * speed / acceleration + (distance - ramp) / speed
    return 2.0 * math.sqrt(distance / acceleration)


def trapezoid_distance(elapsed: float, distance: float, speed: float, acceleration: float) -> float:
    """Distance travelled ``elapsed`` seconds into the move of :func:`trapezoid_time`."""
    total = trapezoid_time(distance, speed, acceleration)
    if elapsed >= total:
        return distance
    peak = min(speed, math.sqrt(acceleration * distance))
    ramp_time = peak / acceleration
    if elapsed <= ramp_time:
        return 0.5 * acceleration * elapsed * elapsed
    if elapsed <= total - ramp_time:
        return 0.5 * peak * ramp_time + peak * (elapsed - ramp_time)
    remaining = total - elapsed
    return distance - 0.5 * acceleration * remaining * remaining


def default_sensor(channel: int, state: TableState) -> int:
    """Light reading of the mock LDR: dim ambient light plus each laser that is on, 0..1023."""
    return min(1023, 60 + 240 * len(state.lasers_on) + 3 * channel)


class MockFirmware:
    """The horus-fw 0.2 board as a state machine: :meth:`write` bytes in, :meth:`read` bytes out.

    Parameters
    ----------
    clock : Clock
        Source of time (a virtual clock in tests). Public attribute ``clock``.
    faults : Faults, optional
        Fault injection; none by default.
    name : str
        Firmware name and version printed in the hello (``"Horus 0.1"`` for an old board,
        ``"Grbl 0.9j"`` for a wrong one).
    sensor : callable, optional
        ``sensor(channel, state) -> int`` gives the ``M50T<channel>`` reading.
    """

    def __init__(self, *, clock: Clock, faults: Faults | None = None, name: str = DEFAULT_NAME,
                 sensor: Callable[[int, TableState], int] = default_sensor) -> None:
        self.clock = clock
        self.faults = faults if faults is not None else Faults()
        self.name = name
        self._sensor = sensor
        self._rng = np.random.default_rng(self.faults.seed)
        self._lock = threading.RLock()
        self.acceleration = DEFAULT_ACCELERATION  # "EEPROM" setting: survives resets
        self.lines_received = 0
        self.moves_received = 0
        self.connected = True
        self._out: list[tuple[float, int, bytes]] = []  # (release time, sequence, bytes)
        self._out_seq = 0
        self._pending: list[tuple[bytes, float]] = []  # complete lines waiting to execute
        self._partial = bytearray()
        self._overflow = False
        self._in_comment = False
        self._steps_base = 0
        self._moves: list[_Move] = []
        self._history_start = -math.inf  # earliest time table_state() can answer for
        self._power_on(self.clock.now(), hello=False)  # already booted when the host connects

    # ------------------------------------------------------------------ host side

    def write(self, data: bytes) -> None:
        """Bytes from the host arrive now (``clock.now()``)."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if not self.connected:
                return
            for i, byte in enumerate(bytes(data)):
                if byte == 0x18:  # Ctrl-X: soft reset; the rest of this chunk is lost in it
                    self._soft_reset(now)
                    return
                if byte == ord("?"):
                    self._emit(now, self._status_line(now))
                elif byte in (ord("~"), ord("!")):
                    continue  # cycle start / feed hold: nothing to resume or hold in this model
                elif byte in (10, 13):
                    self._end_line(now)
                    if not self.connected:
                        return
                else:
                    self._add_char(byte)

    def read(self) -> bytes:
        """All bytes the firmware has sent by now; each byte is returned once."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            if not self.connected:
                return b""
            cut = bisect.bisect_right(self._out, (now, math.inf, b""))
            ready, self._out = self._out[:cut], self._out[cut:]
            return b"".join(chunk for _, _, chunk in ready)

    def next_output_time(self) -> float | None:
        """Clock time at which more bytes will be readable, or None if none are scheduled.

        Lines waiting for motion to end count as scheduled (at the end of that motion).
        """
        with self._lock:
            self._advance(self.clock.now())
            if not self.connected:
                return None
            candidates = [self._out[0][0]] if self._out else []
            if self._pending:
                ready = self._ready_time(self._pending[0][0], self._pending[0][1])
                if math.isfinite(ready):
                    candidates.append(ready + self.faults.latency)
            return min(candidates) if candidates else None

    # ------------------------------------------------------------------ state

    def table_state(self, t: float | None = None) -> TableState:
        """Table and laser state at clock time ``t`` (default now).

        ``t`` may be any time from the last command on (also in the future, e.g. to sample
        motion blur across an exposure); commands still waiting to execute are not anticipated.
        """
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            return self._state_at(now if t is None else float(t))

    @property
    def speed(self) -> float:
        """Current feed rate, deg/s."""
        return self._speed

    # ------------------------------------------------------------------ internals: time

    def _state_at(self, t: float) -> TableState:
        if t < self._history_start:
            raise FirmwareStateError(
                f"state at t={t:.6f} s is before the retained history (from {self._history_start:.6f} s)")
        steps = self._steps_at(t)
        moving = any(m.start <= t < m.end and m.start_steps != m.end_steps for m in self._moves)
        lasers = frozenset(i for i in range(1, 5) if self._laser_on_at(i, t))
        return TableState(time=t, angle_deg=steps * 360.0 / STEPS_PER_REV, moving=moving,
                          lasers_on=lasers, motor_enabled=self.motor_enabled)

    def _advance(self, now: float) -> None:
        """Execute every pending line whose time has come (lines run one after the other)."""
        while self._pending and self.connected:
            line, arrival = self._pending[0]
            at = self._ready_time(line, arrival)
            if at > now:
                break
            self._pending.pop(0)
            self._busy_until = at
            self._execute(line, at)
        self._fold_history()

    def _ready_time(self, line: bytes, arrival: float) -> float:
        start = max(arrival, self._busy_until)
        if self._needs_sync(line):
            return max(start, self._motion_end())
        return start

    def _motion_end(self) -> float:
        return max((m.end for m in self._moves), default=-math.inf)

    def _steps_at(self, t: float) -> int:
        steps = self._steps_base
        for move in self._moves:
            if t < move.start:
                break
            steps = move.steps_at(t)
        return steps

    def _moving_at(self, t: float) -> bool:
        return any(m.start <= t < m.end for m in self._moves)

    def _laser_on_at(self, index: int, t: float) -> bool:
        for on, off in self._lasers[index]:
            if on <= t < min(off, on + LASER_AUTO_OFF):
                return True
        return False

    def _fold_history(self) -> None:
        while len(self._moves) > HISTORY and self._moves[0].end <= self.clock.now():
            done = self._moves.pop(0)
            self._steps_base = done.end_steps
            self._history_start = done.end
        for index, spans in self._lasers.items():
            if len(spans) > HISTORY:
                del spans[: len(spans) - HISTORY]

    # ------------------------------------------------------------------ internals: output

    def _emit(self, t: float, data: bytes) -> None:
        release = t + self.faults.latency
        self._out_seq += 1
        bisect.insort(self._out, (release, self._out_seq, data))

    def _reply(self, t: float, number: int, data: bytes) -> None:
        """Send the answer to non-empty line ``number`` (0 for empty lines), applying faults."""
        if number and number == self.faults.drop:
            return
        if number and number == self.faults.garbage:
            noise = [b for b in self._rng.integers(0, 256, size=6).tolist() if b not in (10, 13)]
            data = bytes(noise) + data
        self._emit(t, data)

    def _status_line(self, t: float) -> bytes:
        if self._alarm:
            state = "Alarm"
        elif self._moving_at(t):
            state = "Run"
        else:
            state = "Idle"
        x = self._steps_at(t) * 360.0 / STEPS_PER_REV
        pos = f"{x:.3f},0.000,0.000"
        return f"<{state},MPos:{pos},WPos:{pos}>\r\n".encode("ascii")

    # ------------------------------------------------------------------ internals: input

    def _add_char(self, byte: int) -> None:
        if self._in_comment:
            if byte == ord(")"):
                self._in_comment = False
            return
        if byte <= 0x20:
            return
        if byte == ord("("):
            self._in_comment = True
        elif len(self._partial) >= LINE_BUFFER_SIZE - 1:
            self._overflow = True
        else:
            self._partial.append(byte - 32 if 0x61 <= byte <= 0x7A else byte)

    def _end_line(self, now: float) -> None:
        line = b"\x00" if self._overflow else bytes(self._partial)
        self._partial.clear()
        self._overflow = False
        self._in_comment = False
        self._pending.append((line, now))
        self._advance(now)

    def _needs_sync(self, line: bytes) -> bool:
        if not line or line.startswith(b"$") or line == b"\x00":
            return False
        words = _words(line)
        if words is None:
            return False
        return any((k == "M" and v in (70.0, 71.0)) or (k == "G" and v == 50.0) for k, v in words)

    def _execute(self, line: bytes, t: float) -> None:
        if not line:
            self._reply(t, 0, b"ok\r\n")
            return
        self.lines_received += 1
        number = self.lines_received
        if number == self.faults.disconnect:
            self.connected = False
            self._out.clear()
            self._pending.clear()
            return
        if number == self.faults.reset:
            self._power_on(t, hello=True)
            return
        if line == b"\x00":
            self._reply(t, number, b"error: Line overflow\r\n")
            return
        if line.startswith(b"$"):
            text, status = self._system_line(line.decode("ascii", "replace"), t)
        elif self._alarm:
            text, status = "", "Alarm lock"
        else:
            text, status = self._gcode_line(line, t)
        answer = "ok\r\n" if status is None else f"error: {status}\r\n"
        self._reply(t, number, (text + answer).encode("ascii"))

    def _system_line(self, line: str, t: float) -> tuple[str, str | None]:
        if line == "$":
            return _HELP, None
        if line == "$X":
            was_alarm, self._alarm = self._alarm, False
            return ("[Caution: Unlocked]\r\n" if was_alarm else ""), None
        match = _SETTING.match(line)
        if match is None:
            return "", "Invalid statement"
        if self._moving_at(t):
            return "", "Not idle"
        key, raw = int(match.group(1)), match.group(2).encode("ascii")
        number = _NUMBER.fullmatch(raw)
        if number is None:
            return "", "Bad number format"
        value = float(raw)
        if value < 0:
            return "", "Value < 0"
        if key != 120:
            return "", "Invalid statement"
        if value == 0:
            return "", "Invalid statement"  # the real board would divide by zero; refuse it
        self.acceleration = value
        return "", None

    def _gcode_line(self, line: bytes, t: float) -> tuple[str, str | None]:
        words = _words(line)
        if words is None:
            return "", _word_error(line)
        g_seen: set[float] = set()
        values: dict[str, float] = {}
        motion = reset_position = False
        m_codes: list[int] = []
        for letter, value in words:
            integer = math.trunc(value)
            mantissa = round(100 * (value - integer))
            if letter == "G":
                if integer not in (1, 50):
                    return "", "Unsupported command"
                if mantissa:
                    return "", "Invalid gcode ID:23"
                if integer in g_seen:
                    return "", "Modal group violation"
                g_seen.add(integer)
                motion = motion or integer == 1
                reset_position = reset_position or integer == 50
            elif letter == "M":
                if mantissa:
                    return "", "Invalid gcode ID:23"
                if integer not in (17, 18, 50, 70, 71):
                    return "", "Unsupported command"
                m_codes.append(integer)
            elif letter in ("F", "T", "X"):
                if letter in values:
                    return "", "Invalid gcode ID:25"
                if letter in ("F", "T") and value < 0:
                    return "", "Value < 0"
                values[letter] = value
            else:
                return "", "Unsupported command"
        motion = motion or "X" in values
        feed = values.get("F", self._speed)
        if motion and feed == 0:
            return "", "Undefined feed rate"
        # execute in the firmware's order: feed, G50, motion, lasers, motor, sensor
        self._speed = feed
        if reset_position:
            self._steps_base = 0
            self._moves.clear()
            self._history_start = t
        if motion and "X" in values:
            self._queue_move(values["X"], t)
        tool = int(values.get("T", 0))
        text = ""
        for code in m_codes:
            if code in (70, 71) and 1 <= tool <= 4:
                self._set_laser(tool, code == 71, t)
            elif code == 17:
                self.motor_enabled = True
            elif code == 18:
                self.motor_enabled = False
            elif code == 50:
                text += f"{int(self._sensor(tool, self._state_at(t)))}\r\n"
        return text, None

    def _queue_move(self, target_deg: float, t: float) -> None:
        target = int(round(target_deg * STEPS_PER_REV / 360.0))
        start_steps = self._moves[-1].end_steps if self._moves else self._steps_base
        if target == start_steps:
            return  # zero-length block: the planner drops it
        self.moves_received += 1
        start = max(t, self._motion_end())
        self._moves.append(_Move(start=start, start_steps=start_steps, end_steps=target,
                                 speed=self._speed, acceleration=self.acceleration,
                                 stuck=self.moves_received == self.faults.stuck))

    def _set_laser(self, index: int, on: bool, t: float) -> None:
        spans = self._lasers[index]
        if on:
            if not self._laser_on_at(index, t):
                spans.append((t, math.inf))
        elif spans and spans[-1][1] > t:
            spans[-1] = (spans[-1][0], t)

    # ------------------------------------------------------------------ internals: resets

    def _stop_motion(self, t: float) -> None:
        """Freeze the table where it is at ``t`` and forget queued motion."""
        steps = self._steps_at(t)
        kept = [m for m in self._moves if m.end <= t]
        if self._moving_at(t) or len(kept) != len(self._moves):
            kept.append(_Move(start=t, start_steps=steps, end_steps=steps, speed=self._speed,
                              acceleration=self.acceleration, stuck=False))
        self._moves = kept

    def _all_lasers_off(self, t: float) -> None:
        for index in range(1, 5):
            self._set_laser(index, False, t)

    def _soft_reset(self, t: float) -> None:
        aborted = self._moving_at(t)
        self._stop_motion(t)
        self._all_lasers_off(t)
        self._pending.clear()
        self._partial.clear()
        self._in_comment = self._overflow = False
        self._out = [entry for entry in self._out if entry[0] <= t]  # unsent bytes are lost
        self._busy_until = t
        self._speed = DEFAULT_SPEED
        self.motor_enabled = False
        self._alarm = self._alarm or aborted
        if aborted:
            self._emit(t, b"ALARM: Abort during cycle\r\n")
        self._emit(t, self._hello())
        if self._alarm:
            self._emit(t, b"['$H'|'$X' to unlock]\r\n")

    def _power_on(self, t: float, *, hello: bool) -> None:
        """Boot: position 0, lasers and motor off, default feed; the acceleration is kept."""
        self._moves = []
        self._steps_base = 0
        self._history_start = t
        self._lasers: dict[int, list[tuple[float, float]]] = {i: [] for i in range(1, 5)}
        self._pending = []
        self._partial = bytearray()
        self._out = []
        self._busy_until = t
        self._speed = DEFAULT_SPEED
        self.motor_enabled = False
        self._alarm = False
        if hello:
            self._emit(t, self._hello())

    def _hello(self) -> bytes:
        return f"\r\n{self.name} ['$' for help]\r\n".encode("ascii")


def _words(line: bytes) -> list[tuple[str, float]] | None:
    """Split a cleaned g-code line into (letter, value) words; None if it is malformed."""
    words = []
    pos = 0
    while pos < len(line):
        letter = chr(line[pos])
        if not "A" <= letter <= "Z":
            return None
        match = _NUMBER.match(line, pos + 1)
        if match is None:
            return None
        words.append((letter, float(match.group())))
        pos = match.end()
    return words


def _word_error(line: bytes) -> str:
    pos = 0
    while pos < len(line):
        if not 0x41 <= line[pos] <= 0x5A:
            return "Expected command letter"
        match = _NUMBER.match(line, pos + 1)
        if match is None:
            return "Bad number format"
        pos = match.end()
    return "Expected command letter"
