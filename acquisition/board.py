"""The turntable board: the device protocol and the horus-fw 0.2 driver over an opened pyserial port.

horus-fw 0.2 (a GRBL 0.9 fork; its source is what the mock in ``simulators/firmware.py``
follows) answers each line once: ``ok`` or ``error: <text>``; a line only answers once all
motion has ended (``laser_control.c`` laser_run synchronises the planner for every line), so the
``ok`` to ``G1X<deg>`` comes when the table is there. Plain GRBL (and horus-fw builds without
that synchronisation) answers ``ok`` as soon as a move is queued. The driver works with both:
the reply deadline of a move comes from the motion model (distance at the set speed and
acceleration, the speed capped at the board's ``$110``) plus a margin, it polls the real-time
``?`` status meanwhile, and a move is done only once ``ok`` has come and a status taken after it
says ``Idle`` at the target. A motor that never gets there ends in :class:`MotorStuckError`.

The handshake sends Ctrl-X and waits for the hello ``Horus 0.2 ['$' for help]``, also the one an
Arduino prints ~2 s after it reset because the port was opened; it reads the board's settings
(``$$``: steps per degree, maximum rate, acceleration) and applies speed (``G1F``: the feed
rate is 0 after every reset), acceleration (``$120``, only if it differs: it is written to
EEPROM) and zero (``G50``). Lines end in ``\\n`` alone (one reply per line; the firmware ignores
the empty line of a ``\\r\\n``). Time (polling, deadlines) comes from an injected
:class:`~lasersurf.acquisition.clock.Clock`.

The port is opened by the caller (``serial.serial_for_url``) or by :func:`open_board`;
:meth:`HorusBoard.close` always tries to switch every laser and the motor off, also after an
error (resetting the board first if its state is unknown).
"""

from __future__ import annotations

import errno
import glob
import logging
import math
import re
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

import serial

from lasersurf.acquisition.clock import Clock, SystemClock
from lasersurf.acquisition.errors import AcquisitionError

log = logging.getLogger(__name__)

STEPS_PER_REV = 3200  # horus-fw defaults.h DEFAULTS_HORUS: 16/1.8 step/deg (until a board reports its own)
LASERS = (1, 2, 3, 4)  # horus-fw laser_control.c: T1..T4
CTRL_X = b"\x18"
SUPPORTED_VERSION = "0.2"
OLD_VERSIONS = ("0.1",)
HORUS_BAUDRATE = 115200  # config.h BAUD_RATE
BLUETOOTH_BAUDRATE = 19200  # config.h with BTENABLED
MOVE_SLACK = 0.25  # fraction of the computed move time allowed on top of it (segment timing, idle delays)
READ_POLL = 0.005  # s to wait on the clock after a read that returned nothing
STATES = ("Idle", "Queue", "Run", "Hold", "Home", "Alarm", "Check")  # report.c report_realtime_status
_HELLO = re.compile(r"^(?P<name>\S+) (?P<version>\S+) \['\$' for help\]$")
_SETTING = re.compile(r"^\$(?P<key>\d+)=(?P<value>-?\d+(?:\.\d*)?)")
_INTEGER = re.compile(r"^-?\d+$")
PORT_PATTERNS = ("/dev/ttyUSB*", "/dev/ttyACM*")


class BoardError(AcquisitionError):
    """Root of every board (serial link / firmware) failure."""


class BoardArgumentError(BoardError, ValueError):
    """A driver call with a value the board cannot take (laser 5, speed 0, NaN angle)."""


class UnsupportedError(BoardArgumentError):
    """The board's firmware has no such function (e.g. the FabScan firmware has no light sensor)."""


class BoardPortError(BoardError):
    """The board's port could not be opened (missing device, permissions, busy)."""


class BoardTimeoutError(BoardError):
    """The board stayed silent (or never answered what was asked) past a deadline."""


class MotorStuckError(BoardTimeoutError):
    """The table did not reach Idle at its target within the time the move should take."""


class BoardDisconnectedError(BoardError):
    """The serial link went away (cable pulled, device gone)."""


class FirmwareError(BoardError):
    """The board answered ``error: <text>`` to a command."""


class WrongFirmwareError(BoardError):
    """The device on the port is not the expected firmware."""


class OldFirmwareError(WrongFirmwareError):
    """The board runs an old horus-fw (0.1) that this driver does not support."""


class UnexpectedReplyError(BoardError):
    """A reply that is not what the protocol allows at that point (e.g. line noise)."""


class BoardResetError(BoardError):
    """The board printed its hello unasked: it reset itself, position and lasers are lost."""


class BoardAlarmError(BoardError):
    """The board reports an alarm (e.g. a move aborted by a reset) and locks out motion."""


@dataclass(frozen=True)
class BoardStatus:
    """What the board says about the table now.

    Attributes
    ----------
    state : str
        GRBL state (``Idle``, ``Run``, ``Alarm``...); ``Idle`` for a board without status reports.
    position_deg : float or None
        Table position the board reports, degrees; None if the board cannot report it.
    """

    state: str
    position_deg: float | None


@dataclass(frozen=True)
class BoardProbe:
    """What the board said before the handshake (see :meth:`Board.probe`).

    Attributes
    ----------
    state : str
        GRBL state (``Idle``, ``Alarm``, ...), or ``unknown`` for a board without status reports.
    position_deg : float or None
        Reported table position, degrees; None if the board cannot tell.
    hello_seen : bool
        The board printed its hello unasked (it reset itself, e.g. when the port was opened).
    """

    state: str
    position_deg: float | None
    hello_seen: bool


@runtime_checkable
class Board(Protocol):
    """A turntable board: handshake, table moves that wait until done, lasers, light sensor.

    ``steps_per_rev`` is the motor's steps per table turn (the angles a table stops at are
    whole steps: ``360 / steps_per_rev``); ``lasers`` the laser indices the board switches.
    """

    name: str
    dialect: str
    steps_per_rev: int
    lasers: tuple[int, ...]
    speed: float
    acceleration: float

    @property
    def angle_deg(self) -> float:
        """Commanded table angle, degrees, running total since :meth:`connect` or :meth:`zero`."""
        ...

    def probe(self) -> BoardProbe:
        """Before :meth:`connect`: ask the board where it stands without resetting it."""
        ...

    def connect(self) -> None:
        """Handshake, apply speed and acceleration, make the current position zero."""
        ...

    def status(self) -> BoardStatus:
        """The board's state and table position now."""
        ...

    def zero(self) -> None:
        """Make the current table position 0 deg."""
        ...

    def move_to(self, angle_deg: float) -> None:
        """Move to an absolute angle (running total, degrees); returns once the table is there."""
        ...

    def move_by(self, delta_deg: float) -> None:
        """Move by a relative angle, degrees; returns once the table is there."""
        ...

    def set_speed(self, deg_per_s: float) -> None:
        """Set the table's cruise speed, deg/s (> 0)."""
        ...

    def set_acceleration(self, deg_per_s2: float) -> None:
        """Set the table's acceleration, deg/s^2 (> 0)."""
        ...

    def motor_on(self) -> None:
        """Power the stepper motor (it holds the table)."""
        ...

    def motor_off(self) -> None:
        """Release the stepper motor."""
        ...

    def laser_on(self, index: int) -> None:
        """Switch laser ``index`` (one of ``lasers``) on."""
        ...

    def laser_off(self, index: int) -> None:
        """Switch laser ``index`` off."""
        ...

    def light_sensor(self, channel: int = 0) -> int:
        """Read the light sensor on analog ``channel`` (0..1023)."""
        ...

    def close(self) -> None:
        """Switch every laser and the motor off and release the port."""
        ...

    def __enter__(self) -> Any:
        """Connect (unless connected); the board itself."""
        ...

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close (keeping the block's own error when the shutdown fails too)."""
        ...


def move_time(distance_deg: float, speed: float, acceleration: float) -> float:
    """Time of a rest-to-rest move with a trapezoidal speed profile.

    Parameters
    ----------
    distance_deg : float
        Path length, degrees (>= 0).
    speed, acceleration : float
        Cruise speed (deg/s) and acceleration (deg/s^2), both > 0.
    """
    if distance_deg <= 0:
        return 0.0
    ramp = speed * speed / acceleration
    if distance_deg >= ramp:
        return 2.0 * speed / acceleration + (distance_deg - ramp) / speed
    return 2.0 * math.sqrt(distance_deg / acceleration)


def format_number(value: float) -> str:
    """A number as the board reads it: at most 4 decimals, no exponent, no trailing zeros."""
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def parse_status(line: str) -> tuple[str, float | None] | None:
    """``<State,MPos:x,y,z,WPos:x,y,z,...>`` -> (state, x in degrees; None without a position field)."""
    if not (line.startswith("<") and line.endswith(">")):
        return None
    fields = line[1:-1].split(",")
    state = fields[0]
    if not state.isalpha():
        return None
    position = None
    for k, item in enumerate(fields[1:], start=1):
        for key in ("MPos:", "WPos:"):
            if item.startswith(key):
                try:
                    value = float(item[len(key):])
                except ValueError:
                    return None
                if key == "MPos:" or position is None:
                    position = value
    return state, position


def positive(name: str, value: float, *, error: type[Exception] = ValueError) -> float:
    """``value`` as a float if it is finite and > 0, else ``error`` naming ``name``."""
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise error(f"{name} must be a finite number > 0, got {value!r}")
    return number


def _port_name(port: Any) -> str:
    return str(getattr(port, "port", None) or getattr(port, "name", None) or port)


class LineBoard:
    """Line I/O of a board on an opened pyserial port: deadlines on an injected clock, failures marked.

    The public commands of the drivers built on it may be called from several threads (a web
    view asking for the status while a scan runs): one command runs at a time.

    Parameters
    ----------
    port : serial.SerialBase
        Opened port, ideally with a short read timeout (the driver keeps its own deadlines).
    clock : Clock, optional
        Default: the port's ``clock`` attribute (simulated ports carry one), else the system clock.
    reply_timeout : float
        Seconds to wait for the reply to one command.
    received : bytes
        Bytes already read from the port by someone else (e.g. :func:`identify_board`).
    close_port : bool
        Close ``port`` in :meth:`close`.
    """

    dialect = "unknown"

    def __init__(self, port: serial.SerialBase, *, clock: Clock | None = None, reply_timeout: float = 2.0,
                 received: bytes = b"", close_port: bool = False) -> None:
        self.port = port
        self.clock: Clock = clock if clock is not None else (getattr(port, "clock", None) or SystemClock())
        self.reply_timeout = positive("reply_timeout", reply_timeout)
        self._close_port = close_port
        self._rx = bytearray(received)
        self._lock = threading.RLock()  # one command at a time, whichever thread asks (a web UI polling status)
        self._closed = False
        self._state_unknown = False  # set by any failure: close() recovers the board first
        self._disconnected = False

    @property
    def name(self) -> str:
        """The port's name or URL, for messages."""
        return _port_name(self.port)

    def _failing(self) -> _Failing:
        return _Failing(self)

    def _write(self, data: bytes, command: str) -> None:
        log.debug("%s -> %r", self.name, data)
        try:
            self.port.write(data)
        except serial.SerialException as exc:
            self._disconnected = True
            raise BoardDisconnectedError(f"{self.name}: link lost sending {command!r}: {exc}") from exc

    def _fill(self, command: str) -> bool:
        """Read what the port has into the buffer; True if anything came."""
        try:
            chunk = self.port.read(max(1, self.port.in_waiting))  # in_waiting may raise too
        except serial.SerialException as exc:
            self._disconnected = True
            raise BoardDisconnectedError(f"{self.name}: link lost waiting for the reply to {command!r}: {exc}") from exc
        if chunk:
            self._rx += chunk
            return True
        return False

    def _read_line(self, deadline: float, command: str, *, until: float | None = None) -> str | None:
        """Next non-empty line (without line ending) before ``deadline``.

        With ``until``, returns None once that time passes without a line (the deadline still
        raises :class:`BoardTimeoutError`).
        """
        while True:
            end = self._rx.find(b"\n")
            if end >= 0:
                raw = bytes(self._rx[:end]).rstrip(b"\r")
                del self._rx[: end + 1]
                if not raw.strip():
                    continue
                try:
                    text = raw.decode("ascii")
                except UnicodeDecodeError:
                    raise UnexpectedReplyError(
                        f"{self.name}: unreadable bytes {raw!r} in reply to {command!r} "
                        "(line noise or a wrong baud rate: check --baud)") from None
                if not text.isprintable():
                    raise UnexpectedReplyError(f"{self.name}: control bytes {raw!r} in reply to {command!r}")
                log.debug("%s <- %s", self.name, text)
                return text
            if self._fill(command):
                continue
            now = self.clock.now()
            if now >= deadline:
                partial = f" (got {bytes(self._rx)!r} without a line end)" if self._rx else ""
                raise BoardTimeoutError(f"{self.name}: no reply to {command!r} within the timeout{partial}")
            if until is not None and now >= until:
                return None
            self.clock.sleep(min(READ_POLL, max(0.0, min(deadline, until if until is not None else deadline) - now)))

    def _command(self, command: str, *, timeout: float | None = None, data_lines: int = 0) -> list[str]:
        raise NotImplementedError

    def _shut_down(self, commands: Sequence[str], *, ready: bool, recover: Callable[[], object], hint: str) -> None:
        """close(): send ``commands`` (lasers and motor off), after ``recover()`` if a command had failed.

        ``ready``: a board of this kind ever answered (else nothing is sent). Closes the port if
        it owns it; raises :class:`BoardError` listing what could not be confirmed, with ``hint``.
        """
        with self._lock:
            self._shut_down_locked(commands, ready=ready, recover=recover, hint=hint)

    def _shut_down_locked(self, commands: Sequence[str], *, ready: bool, recover: Callable[[], object],
                          hint: str) -> None:
        if self._closed:
            return
        self._closed = True
        problems: list[str] = []
        try:
            if not ready:
                return  # nothing of ours ever reached such a board: nothing to switch off
            if self._state_unknown and not self._disconnected:
                try:
                    recover()
                except BoardError as exc:
                    problems.append(f"reset: {exc}")
            for command in commands:
                if self._disconnected:
                    problems.append(f"{command}: link is gone")
                    continue
                try:
                    self._command(command)
                except BoardError as exc:
                    problems.append(f"{command}: {exc}")
        finally:
            if self._close_port:
                self.port.close()
        if problems:
            raise BoardError(f"{self.name}: could not confirm lasers and motor off ({'; '.join(problems)}); {hint}")

    def __enter__(self) -> Any:
        if not getattr(self, "_connected", False):
            try:
                self.connect()  # type: ignore[attr-defined]
            except BaseException as exc:
                self.__exit__(type(exc), exc, exc.__traceback__)
                raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.close()  # type: ignore[attr-defined]
        except BoardError as close_error:
            if exc is None:
                raise
            log.error("%s", close_error)  # keep the original error; report the failed shutdown


class _Failing:
    """Context of every public command: one at a time (the board's lock), and a failure marks the
    board's state unknown (close() then recovers it first)."""

    def __init__(self, board: LineBoard) -> None:
        self.board = board

    def __enter__(self) -> None:
        self.board._lock.acquire()
        if self.board._closed:
            self.board._lock.release()
            raise BoardError(f"{self.board.name}: board is closed")

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None:
            self.board._state_unknown = True
        self.board._lock.release()


class HorusBoard(LineBoard):
    """Driver of a horus-fw 0.2 board on an already-opened pyserial port.

    Parameters
    ----------
    port : serial.SerialBase
        Opened port (``serial.serial_for_url(...)``), ideally with a short read timeout
        (e.g. 0.02 s): the driver keeps its own deadlines.
    clock : Clock, optional
        Time for polling and deadlines (default: the port's ``clock`` attribute if it has one,
        as simulated ports do, else the system clock).
    reply_timeout : float
        Seconds to wait for the reply to one command that does not move the table.
    hello_timeout : float
        Seconds to wait for the hello after Ctrl-X (an Arduino that resets on open needs ~2 s).
    poll_interval : float
        Seconds between ``?`` status queries while a move runs.
    speed, acceleration : float
        Table speed (deg/s) and acceleration (deg/s^2) applied on :meth:`connect`.
    steps_per_rev : int, optional
        Motor steps per table revolution; default: what the board reports (``$100``). A value
        given here must agree with the board's.
    move_margin : float
        Seconds allowed beyond ``(1 + MOVE_SLACK)`` x the computed move time before a move
        counts as stuck.
    received : bytes
        Bytes already read from the port (by :func:`identify_board`).
    close_port : bool
        Close ``port`` in :meth:`close` (:func:`open_board` sets it, as it opened the port).
    """

    dialect = "horus"
    lasers = LASERS

    def __init__(self, port: serial.SerialBase, *, clock: Clock | None = None, reply_timeout: float = 2.0,
                 hello_timeout: float = 3.0, poll_interval: float = 0.05, speed: float = 180.0,
                 acceleration: float = 180.0, steps_per_rev: int | None = None, move_margin: float = 2.0,
                 received: bytes = b"", close_port: bool = False) -> None:
        super().__init__(port, clock=clock, reply_timeout=reply_timeout, received=received, close_port=close_port)
        self.hello_timeout = positive("hello_timeout", hello_timeout)
        self.poll_interval = positive("poll_interval", poll_interval)
        self.move_margin = positive("move_margin", move_margin)
        self._steps_per_rev_given = None if steps_per_rev is None else int(positive("steps_per_rev", steps_per_rev))
        self.steps_per_rev = self._steps_per_rev_given or STEPS_PER_REV
        self.speed = positive("speed", speed)
        self.acceleration = positive("acceleration", acceleration)
        self.max_rate: float | None = None  # the board's $110, deg/s (read on connect)
        self._board_acceleration: float | None = None  # its $120
        self.version: str | None = None
        self._angle = 0.0
        self._connected = False
        self._hello_ok = False  # a horus-fw hello was seen: commands may be sent
        self._modal_laser = 0  # gcode.c: the laser state a T word re-applies (0 after a reset)
        self._lasers_on: set[int] = set()

    @property
    def angle_deg(self) -> float:
        return self._angle

    # ------------------------------------------------------------------ public commands

    def connect(self) -> None:
        """Handshake (Ctrl-X, check the hello), read the settings, apply speed and acceleration, zero.

        Raises
        ------
        OldFirmwareError, WrongFirmwareError
            The hello names another firmware or version, or ``steps_per_rev`` disagrees with the board.
        BoardTimeoutError
            Nothing at all came back.
        """
        with self._failing():
            self.version = self._handshake(check_version=True)
            self._read_settings()
            if self.max_rate is not None and self.speed > self.max_rate:
                raise BoardArgumentError(f"{self.name}: speed {self.speed:g} deg/s is above the board's maximum rate "
                                         f"$110={self.max_rate:g} deg/s; use a lower speed or raise $110")
            self._command(f"G1F{format_number(self.speed)}")
            if self._board_acceleration is None or abs(self._board_acceleration - self.acceleration) > 1e-3:
                self._command(f"$120={format_number(self.acceleration)}")
            self._command("G50")
            self._angle = 0.0
            self._connected = True

    def probe(self) -> BoardProbe:
        """Ask for the status without resetting the board (no Ctrl-X, no ``G50``).

        Waits while the table still moves (a move the interrupted scan queued runs to its end),
        and notes a hello the board printed on its own (it reset, e.g. when the port was opened).
        """
        hello_seen = False
        deadline = self.clock.now() + self.hello_timeout
        rest_deadline = self.clock.now() + 2.0 * move_time(360.0, self.speed, self.acceleration) + self.move_margin
        with self._failing():
            self._write(b"?", "?")
            while True:
                try:
                    line = self._read_line(deadline, "? (probe)")
                except BoardTimeoutError:
                    raise BoardTimeoutError(
                        f"{self.name}: no status reply to '?' within {self.hello_timeout:g} s (is a horus-fw board "
                        f"on this port, at {HORUS_BAUDRATE} baud? Bluetooth builds use --baud {BLUETOOTH_BAUDRATE})"
                    ) from None
                assert line is not None
                if _HELLO.match(line):
                    hello_seen = True
                    self._hello_ok = True
                    self._write(b"?", "?")  # a query sent while the board booted is lost
                    deadline = self.clock.now() + self.hello_timeout
                    continue
                status = parse_status(line)
                if status is None:
                    continue  # stale replies of the interrupted scan ("ok", "[...]")
                state, position = status
                if state in ("Run", "Queue", "Hold") and self.clock.now() < rest_deadline:
                    self.clock.sleep(self.poll_interval)
                    self._write(b"?", "?")
                    deadline = self.clock.now() + self.hello_timeout
                    continue
                return BoardProbe(state=state, position_deg=position, hello_seen=hello_seen)

    def status(self) -> BoardStatus:
        """The real-time status (``?``): state and table position."""
        with self._failing():
            state, position = self._status("?")
            return BoardStatus(state=state, position_deg=position)

    def zero(self) -> None:
        """``G50``: the current position becomes 0 deg."""
        with self._failing():
            self._command("G50")
            self._angle = 0.0

    def set_speed(self, deg_per_s: float) -> None:
        value = positive("speed", deg_per_s, error=BoardArgumentError)
        if self.max_rate is not None and value > self.max_rate:
            raise BoardArgumentError(f"{self.name}: speed {value:g} deg/s is above the board's maximum rate "
                                     f"$110={self.max_rate:g} deg/s (the board would move slower than asked)")
        with self._failing():
            self._command(f"G1F{format_number(value)}")
            self.speed = value

    def set_acceleration(self, deg_per_s2: float) -> None:
        value = positive("acceleration", deg_per_s2, error=BoardArgumentError)
        with self._failing():
            self._command(f"$120={format_number(value)}")
            self.acceleration = value
            self._board_acceleration = value

    def motor_on(self) -> None:
        with self._failing():
            self._command("M17")

    def motor_off(self) -> None:
        with self._failing():
            self._command("M18")

    def laser_on(self, index: int) -> None:
        with self._failing():
            self._command(f"M71T{laser_index(index, self.lasers)}")
            self._modal_laser = 1
            self._lasers_on.add(index)

    def laser_off(self, index: int) -> None:
        with self._failing():
            self._command(f"M70T{laser_index(index, self.lasers)}")
            self._modal_laser = 0
            self._lasers_on.discard(index)

    def light_sensor(self, channel: int = 0) -> int:
        """``M50T<channel>``, with the modal laser state set so that laser ``channel`` keeps its state.

        (gcode.c: every line with a T word re-applies the modal M70/M71 state to laser T.)
        """
        if not isinstance(channel, int) or isinstance(channel, bool) or not 0 <= channel <= 7:
            raise BoardArgumentError(f"sensor channel must be an integer 0..7, got {channel!r}")
        keep = ""
        if channel in self.lasers:
            wanted = 1 if channel in self._lasers_on else 0
            if wanted != self._modal_laser:
                keep = "M71" if wanted else "M70"
        command = f"{keep}M50T{channel}"
        with self._failing():
            data = self._command(command, data_lines=1)
            if keep:
                self._modal_laser = 1 if keep == "M71" else 0
        if len(data) != 1 or not _INTEGER.match(data[0]):
            self._state_unknown = True
            raise UnexpectedReplyError(f"{self.name}: expected one integer line before ok to {command!r}, got {data!r}")
        return int(data[0])

    def move_by(self, delta_deg: float) -> None:
        self.move_to(self._angle + float(delta_deg))

    def move_to(self, angle_deg: float) -> None:
        """Move to ``angle_deg`` (running total) and wait until the board reports it Idle there.

        Works whether the ``ok`` comes after the motion (horus-fw) or when the move is queued
        (plain GRBL): done once ``ok`` has come and a later status says Idle at the target.

        Raises
        ------
        MotorStuckError
            Not done within ``(1 + MOVE_SLACK)`` x the move time plus ``move_margin``.
        BoardError
            The table stopped elsewhere, the board reset, alarmed or answered an error.
        """
        target = float(angle_deg)
        if not math.isfinite(target):
            raise BoardArgumentError(f"angle must be a finite number of degrees, got {angle_deg!r}")
        step = 360.0 / self.steps_per_rev
        target_q = round(target / step) * step
        start_q = round(self._angle / step) * step
        rate = min(self.speed, self.max_rate) if self.max_rate is not None else self.speed
        expected = move_time(abs(target_q - start_q), rate, self.acceleration)
        allowed = (1.0 + MOVE_SLACK) * expected + self.move_margin
        command = f"G1X{format_number(target)}"
        with self._failing():
            self._write(command.encode("ascii") + b"\n", command)
            self._angle = target
            deadline = self.clock.now() + allowed
            got_ok = asked = arrived = False
            last = "no status yet"
            next_poll = self.clock.now()
            while True:
                now = self.clock.now()
                if not asked and now >= next_poll:
                    self._write(b"?", "?")
                    asked, next_poll = True, now + self.poll_interval
                try:
                    line = self._read_line(deadline, command, until=now + self.poll_interval)
                except BoardTimeoutError:
                    if arrived and not got_ok:
                        raise BoardTimeoutError(
                            f"{self.name}: no reply to {command!r} within {allowed:.2f} s although the table is Idle "
                            "at the target (the reply was lost)") from None
                    raise MotorStuckError(
                        f"{self.name}: table not there {allowed:.2f} s after {command!r} (a {expected:.2f} s move at "
                        f"{rate:g} deg/s, {self.acceleration:g} deg/s^2; {'ok came' if got_ok else 'no ok'}); "
                        f"last status {last}") from None
                if line is None:
                    continue
                if line == "ok":
                    got_ok = True
                    if not asked:
                        next_poll = self.clock.now()
                    continue
                status = parse_status(line)
                if status is not None:
                    asked = False
                    state, position = status
                    last = f"{state} at {position:.3f} deg" if position is not None else state
                    if state == "Alarm":
                        raise BoardAlarmError(f"{self.name}: board in alarm during {command!r}; '$X' unlocks it")
                    if state not in STATES:
                        raise UnexpectedReplyError(f"{self.name}: unknown board state {state!r} during {command!r}")
                    if position is None:
                        raise UnexpectedReplyError(f"{self.name}: status {line!r} has no position (check $10)")
                    if state == "Idle" and abs(position - target_q) <= step / 2:
                        arrived = True
                    if got_ok and state == "Idle":
                        if abs(position - target_q) > step / 2:
                            raise UnexpectedReplyError(
                                f"{self.name}: table Idle at {position:.3f} deg after {command!r}, "
                                f"expected {target_q:.4f} deg")
                        return
                    continue
                self._raise_for(line, command)
                if line.startswith("[") and line.endswith("]"):
                    log.info("%s: %s", self.name, line)
                    continue
                raise UnexpectedReplyError(f"{self.name}: expected 'ok' or a status to {command!r}, got {line!r}")

    def close(self) -> None:
        """Switch every laser and the motor off (resetting the board first after a failure).

        Raises
        ------
        BoardError
            Lasers or motor could not be confirmed off (e.g. the link is gone). A laser left on
            switches itself off 255 s after it was switched on.
        """
        self._shut_down([f"M70T{i}" for i in self.lasers] + ["M18"], ready=self._hello_ok,
                        recover=lambda: self._handshake(check_version=False),
                        hint="the firmware switches each laser off 255 s after it was switched on")

    # ------------------------------------------------------------------ protocol internals

    def _command(self, command: str, *, timeout: float | None = None, data_lines: int = 0) -> list[str]:
        """Send one line, return the data lines before its ``ok``; raise on anything else."""
        self._write(command.encode("ascii") + b"\n", command)
        deadline = self.clock.now() + (self.reply_timeout if timeout is None else timeout)
        data: list[str] = []
        while True:
            line = self._read_line(deadline, command)
            assert line is not None
            if line == "ok":
                return data
            self._raise_for(line, command)
            if line.startswith("[") and line.endswith("]"):
                log.info("%s: %s", self.name, line)
                continue
            if len(data) < data_lines:
                data.append(line)
                continue
            raise UnexpectedReplyError(f"{self.name}: expected 'ok' to {command!r}, got {line!r}")

    def _raise_for(self, line: str, command: str) -> None:
        """Raise the specific error a firmware line stands for (error:, hello, ALARM:)."""
        if line.startswith("error:"):
            raise FirmwareError(f"{self.name}: board answered {line!r} to {command!r}")
        if _HELLO.match(line):
            self._modal_laser = 0
            raise BoardResetError(f"{self.name}: board reset itself ({line!r} in reply to {command!r}); "
                                  "position and laser states are lost")
        if line.startswith("ALARM:"):
            raise BoardAlarmError(f"{self.name}: {line!r} in reply to {command!r}")

    def _status(self, command: str, *, skip_resets: bool = False) -> tuple[str, float]:
        """Send ``?`` and parse ``<State,MPos:x,...>``; returns (state, x in degrees).

        ``skip_resets`` (during the handshake) skips hellos and stale ``ok`` lines.
        """
        self._write(b"?", "?")
        deadline = self.clock.now() + self.reply_timeout
        while True:
            line = self._read_line(deadline, f"? (during {command!r})")
            assert line is not None
            status = parse_status(line)
            if status is not None:
                state, position = status
                if position is None:
                    raise UnexpectedReplyError(f"{self.name}: status {line!r} has no position (check $10)")
                return state, position
            if skip_resets and (_HELLO.match(line) or line == "ok" or line.startswith("ALARM:")):
                if _HELLO.match(line):
                    self._write(b"?", "?")  # a reset swallowed the query
                continue
            self._raise_for(line, command)
            if line.startswith("[") and line.endswith("]"):
                log.info("%s: %s", self.name, line)
                continue
            raise UnexpectedReplyError(f"{self.name}: expected a status '<Idle,MPos:...>' to '?', got {line!r}")

    def _read_settings(self) -> None:
        """``$$``: steps per degree ($100), maximum rate ($110) and acceleration ($120) of the X axis."""
        self._board_acceleration = None
        lines = self._command("$$", data_lines=200)
        values: dict[int, float] = {}
        for line in lines:
            match = _SETTING.match(line)
            if match:
                values[int(match.group("key"))] = float(match.group("value"))
        if 100 in values:
            board_steps = int(round(360.0 * values[100]))
            if self._steps_per_rev_given is not None and board_steps != self._steps_per_rev_given:
                raise WrongFirmwareError(
                    f"{self.name}: the board turns {board_steps} steps per revolution ($100={values[100]:g} step/deg), "
                    f"not the {self._steps_per_rev_given} configured; fix the configuration or the board's $100")
            self.steps_per_rev = board_steps
        self.max_rate = values.get(110)
        self._board_acceleration = values.get(120)

    def _handshake(self, *, check_version: bool) -> str:
        """Ctrl-X, wait for the hello (also the one after an auto-reset), unlock an alarm; returns the version."""
        try:
            self.port.reset_input_buffer()
        except serial.SerialException as exc:
            self._disconnected = True
            raise BoardDisconnectedError(f"{self.name}: link lost before the handshake: {exc}") from exc
        self._rx.clear()
        self._write(CTRL_X, "Ctrl-X")
        deadline = self.clock.now() + self.hello_timeout
        seen: list[str] = []
        while True:
            try:
                line = self._read_line(deadline, "Ctrl-X (hello)")
            except BoardTimeoutError:
                if self._rx:
                    seen.append(f"{len(self._rx)} bytes without a line end: {bytes(self._rx[:16])!r}...")
                if seen and check_version:
                    raise WrongFirmwareError(
                        f"{self.name}: no horus-fw hello after Ctrl-X, got {seen[:3]!r} (another device, or a wrong "
                        f"baud rate: horus-fw runs at {HORUS_BAUDRATE}, its Bluetooth build at {BLUETOOTH_BAUDRATE}: "
                        "check --baud)") from None
                raise BoardTimeoutError(
                    f"{self.name}: no hello within {self.hello_timeout:g} s after Ctrl-X (is a horus-fw board on "
                    f"this port, at {HORUS_BAUDRATE} baud? Bluetooth builds use --baud {BLUETOOTH_BAUDRATE})") from None
            except UnexpectedReplyError as exc:
                seen.append(str(exc))
                continue
            assert line is not None
            match = _HELLO.match(line)
            if match is None:
                seen.append(line)  # stale replies, an ALARM: line, the ok of an aborted line...
                continue
            name, version = match.group("name"), match.group("version")
            if check_version:
                if name != "Horus":
                    raise WrongFirmwareError(f"{self.name}: expected a 'Horus {SUPPORTED_VERSION}' board, "
                                             f"got hello {line!r}")
                if version in OLD_VERSIONS:
                    raise OldFirmwareError(f"{self.name}: board runs old firmware {line!r}; flash horus-fw "
                                           f"{SUPPORTED_VERSION} (e.g. from Horus' preferences)")
                if version != SUPPORTED_VERSION:
                    raise WrongFirmwareError(f"{self.name}: expected horus-fw {SUPPORTED_VERSION}, got {line!r}")
            break
        self._hello_ok = True
        self._modal_laser = 0
        self._lasers_on.clear()
        state, _ = self._status("Ctrl-X", skip_resets=True)
        if state == "Alarm":
            self._command("$X")
        return version


def laser_index(index: int, lasers: Sequence[int]) -> int:
    """``index`` if it is one of the board's ``lasers``, else :class:`BoardArgumentError`."""
    if not isinstance(index, int) or isinstance(index, bool) or index not in lasers:
        raise BoardArgumentError(f"laser index must be one of {tuple(lasers)}, got {index!r}")
    return index


# ---------------------------------------------------------------------- opening a port

DIALECTS = ("horus", "fabscan")
DEFAULT_BAUDRATES = {"horus": HORUS_BAUDRATE, "fabscan": 57600}


def port_candidates() -> list[str]:
    """Serial devices boards usually appear as, present now (``/dev/ttyUSB*``, ``/dev/ttyACM*``)."""
    return sorted(path for pattern in PORT_PATTERNS for path in glob.glob(pattern))


def open_port(url: str, *, baudrate: int, timeout: float = 0.02) -> serial.SerialBase:
    """``serial.serial_for_url`` with errors that name the fix (one line, no errno twice).

    Raises
    ------
    BoardPortError
        The device does not exist, may not be opened, or is busy.
    """
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout)
    except (serial.SerialException, ValueError) as exc:
        code = getattr(exc, "errno", None)
        found = port_candidates()
        there = f"serial devices present now: {', '.join(found)}" if found else "no /dev/ttyUSB* or /dev/ttyACM* is present now"
        if code == errno.ENOENT or (code is None and "No such file" in str(exc)):
            raise BoardPortError(
                f"board port {url!r} does not exist: plug the board in and give its device with --port (USB boards "
                f"appear as /dev/ttyUSB* or /dev/ttyACM*; {there})") from None
        if code == errno.EACCES:
            raise BoardPortError(
                f"board port {url!r}: permission denied; add your user to the 'dialout' group "
                "(sudo usermod -aG dialout $USER, then log in again)") from None
        if code == errno.EBUSY:
            raise BoardPortError(f"board port {url!r} is busy: another program (Horus, a serial monitor) has it open")
        detail = getattr(exc, "strerror", None) or str(exc)
        raise BoardPortError(f"cannot open board port {url!r} at {baudrate} baud: {detail}") from None


def identify_board(port: serial.SerialBase, *, clock: Clock, timeout: float = 3.0,
                   probe_interval: float = 0.5) -> tuple[str | None, bytes]:
    """Which firmware answers on ``port``, without resetting a horus-fw board.

    Sends ``?\\n`` (again every ``probe_interval`` while nothing comes: a board that reset as
    the port opened ignores bytes while it boots). horus-fw answers the real-time status (or
    prints its hello after a reset); the FabScan firmware echoes the bytes and prompts ``>``.

    Returns
    -------
    dialect : str or None
        ``horus``, ``fabscan``, or None if neither answered (another device or baud rate).
    received : bytes
        Everything read, for the driver to parse (a hello seen here still counts).
    """
    buffer = bytearray()
    start = clock.now()
    deadline = start + timeout
    next_probe = start
    while clock.now() < deadline:
        if clock.now() >= next_probe and not buffer.strip():
            try:
                port.write(b"?\n")
            except serial.SerialException as exc:
                raise BoardDisconnectedError(f"{_port_name(port)}: link lost probing the board: {exc}") from exc
            next_probe = clock.now() + probe_interval
        try:
            chunk = port.read(max(1, port.in_waiting))
        except serial.SerialException as exc:
            raise BoardDisconnectedError(f"{_port_name(port)}: link lost probing the board: {exc}") from exc
        buffer += chunk
        for raw in bytes(buffer).split(b"\n"):
            text = raw.strip(b"\r").decode("ascii", "replace")
            if _HELLO.match(text) or parse_status(text) is not None:
                return "horus", bytes(buffer)
        if b">\r\n" in buffer:
            return "fabscan", bytes(buffer)
        if not chunk:
            clock.sleep(READ_POLL)
    return None, bytes(buffer)


def open_board(url: str, *, board: str = "horus", baudrate: int | None = None, timeout: float = 2.0,
               clock: Clock | None = None, connect: bool = True, **options: Any) -> Board:
    """Open ``url`` with pyserial and return a (connected) driver that owns the port.

    Parameters
    ----------
    url : str
        Device or URL: ``/dev/ttyUSB0``, ``/dev/ttyACM0``, ``COM3``, ``socket://host:port``,
        ``rfc2217://host:port``, ``sim://horus?clock=virtual``, ``sim://fabscan``.
    board : str
        ``horus``, ``fabscan``, or ``auto``: whichever firmware answers (tried at each
        dialect's baud rate unless ``baudrate`` is given).
    baudrate : int, optional
        Default: the dialect's (115200 horus-fw, 19200 its Bluetooth build; 57600 FabScan).
    timeout : float
        Seconds to wait for each reply.
    clock : Clock, optional
        Clock for polling and deadlines (default: the port's, else the system clock).
    connect : bool
        Run the handshake before returning.
    **options
        Further driver options (``speed``, ``acceleration``, ``hello_timeout``...).

    Raises
    ------
    BoardPortError
        The port cannot be opened (the message says what to do).
    WrongFirmwareError, BoardTimeoutError
        ``auto`` found no board that answers.
    """
    from lasersurf.acquisition.fabscan_board import FabScanBoard

    if board not in (*DIALECTS, "auto"):
        raise BoardArgumentError(f"board must be one of {DIALECTS + ('auto',)}, got {board!r}")
    drivers: dict[str, type[Any]] = {"horus": HorusBoard, "fabscan": FabScanBoard}
    if board != "auto":
        port = open_port(url, baudrate=baudrate or DEFAULT_BAUDRATES[board])
        driver = drivers[board](port, clock=clock, reply_timeout=timeout, close_port=True, **options)
    else:
        driver = None
        tried: list[tuple[str, int]] = []
        for dialect in DIALECTS:
            rate = baudrate or DEFAULT_BAUDRATES[dialect]
            if any(rate == r for _, r in tried):
                continue
            port = open_port(url, baudrate=rate)
            found, received = identify_board(port, clock=clock or getattr(port, "clock", None) or SystemClock(),
                                             timeout=float(options.get("hello_timeout", 3.0)))
            tried.append((dialect, rate))
            if found is not None:
                driver = drivers[found](port, clock=clock, reply_timeout=timeout, received=received,
                                        close_port=True, **options)
                log.info("%s: %s firmware answered at %d baud", url, found, rate)
                break
            port.close()
        if driver is None:
            rates = ", ".join(f"{r} baud" for _, r in tried)
            raise WrongFirmwareError(f"{url}: neither horus-fw nor the FabScan firmware answered (tried {rates}); "
                                     "check the port (--port), the board's power and its baud rate (--baud)")
    if connect:
        try:
            driver.connect()
        except BaseException:
            try:
                driver.close()
            except BoardError as close_error:
                log.error("%s", close_error)
            raise
    return driver
