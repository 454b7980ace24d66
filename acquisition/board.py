"""The turntable board: a device protocol and the horus-fw 0.2 driver over an opened pyserial port.

The driver speaks the horus-fw 0.2 protocol (a GRBL 0.9 fork): Ctrl-X and the hello
``Horus 0.2 ['$' for help]``, one ``ok`` / ``error: <text>`` per line, ``G1X<deg>`` absolute
moves (``ok`` once queued), ``G1F<deg/s>``, ``$120=<deg/s^2>``, ``G50``, ``M17``/``M18``,
``M71T<n>``/``M70T<n>``, ``M50T<n>`` and the real-time ``?`` status ``<Idle,MPos:...>``.

Lines are sent terminated by ``\\n`` alone: GRBL ends a line at ``\\r`` *and* at ``\\n`` and
answers an empty line with ``ok``, so a ``\\r\\n`` host gets two replies per command and has to
flush them blindly (as Horus does); a bare ``\\n`` gives exactly one reply, which the driver
verifies. A move is reported done only once the board's status says ``Idle`` at the target
position; the wait has a deadline from the move time at the set speed and acceleration plus a
margin, so a stuck motor ends in :class:`MotorStuckError`. Time (polling, deadlines) comes from
an injected :class:`~lasersurf.acquisition.clock.Clock`.

The port is opened by the caller (``serial.serial_for_url``) or by :func:`open_board`; parsing
never opens anything. :meth:`HorusBoard.close` always tries to switch every laser and the motor
off, also after an error (resetting the board first if its state is unknown).
"""

from __future__ import annotations

import logging
import math
import re
from types import TracebackType
from typing import Protocol, runtime_checkable

import serial

from lasersurf.acquisition.clock import Clock, SystemClock
from lasersurf.acquisition.errors import AcquisitionError

log = logging.getLogger(__name__)

STEPS_PER_REV = 3200
LASERS = (1, 2, 3, 4)
CTRL_X = b"\x18"
SUPPORTED_VERSION = "0.2"
OLD_VERSIONS = ("0.1",)
_HELLO = re.compile(r"^(?P<name>\S+) (?P<version>\S+) \['\$' for help\]$")
_STATUS = re.compile(r"^<(?P<state>[A-Za-z]+)(?:,MPos:(?P<mx>-?\d+(?:\.\d*)?),[^>]*?)?"
                     r"(?:,WPos:(?P<wx>-?\d+(?:\.\d*)?)[^>]*)?>$")
_INTEGER = re.compile(r"^-?\d+$")
READ_POLL = 0.005  # s to wait on the clock after a read that returned nothing


class BoardError(AcquisitionError):
    """Root of every board (serial link / firmware) failure."""


class BoardArgumentError(BoardError, ValueError):
    """A driver call with a value the board cannot take (laser 5, speed 0, NaN angle)."""


class BoardTimeoutError(BoardError):
    """The board stayed silent (or never answered what was asked) past a deadline."""


class MotorStuckError(BoardTimeoutError):
    """The table did not reach Idle at its target within the time the move should take."""


class BoardDisconnectedError(BoardError):
    """The serial link went away (cable pulled, device gone)."""


class FirmwareError(BoardError):
    """The board answered ``error: <text>`` to a command."""


class WrongFirmwareError(BoardError):
    """The device on the port is not a horus-fw 0.2 board."""


class OldFirmwareError(WrongFirmwareError):
    """The board runs an old horus-fw (0.1) that this driver does not support."""


class UnexpectedReplyError(BoardError):
    """A reply that is not what the protocol allows at that point (e.g. line noise)."""


class BoardResetError(BoardError):
    """The board printed its hello unasked: it reset itself, position and lasers are lost."""


class BoardAlarmError(BoardError):
    """The board reports an alarm (e.g. a move aborted by a reset) and locks out motion."""


@runtime_checkable
class Board(Protocol):
    """A turntable board: handshake, table moves that wait until done, lasers, light sensor."""

    @property
    def angle_deg(self) -> float:
        """Commanded table angle, degrees, running total since :meth:`connect`."""
        ...

    def connect(self) -> None:
        """Handshake, apply speed and acceleration, make the current position zero."""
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
        """Switch laser ``index`` (1..4) on."""
        ...

    def laser_off(self, index: int) -> None:
        """Switch laser ``index`` (1..4) off."""
        ...

    def light_sensor(self, channel: int = 0) -> int:
        """Read the light sensor on analog ``channel`` (0..1023)."""
        ...

    def close(self) -> None:
        """Switch every laser and the motor off and release the port."""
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


class HorusBoard:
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
        Seconds to wait for the reply to one command.
    hello_timeout : float
        Seconds to wait for the hello after Ctrl-X (an Arduino that resets on open needs ~2 s).
    poll_interval : float
        Seconds between ``?`` status queries while a move runs.
    speed, acceleration : float
        Table speed (deg/s) and acceleration (deg/s^2) applied on :meth:`connect`.
    steps_per_rev : int
        Motor steps per table revolution (positions are whole steps).
    move_margin : float
        Seconds allowed beyond 1.5 x the computed move time before a move counts as stuck.
    close_port : bool
        Close ``port`` in :meth:`close` (:func:`open_board` sets it, as it opened the port).
    """

    def __init__(self, port: serial.SerialBase, *, clock: Clock | None = None,
                 reply_timeout: float = 2.0, hello_timeout: float = 3.0, poll_interval: float = 0.05,
                 speed: float = 180.0, acceleration: float = 180.0, steps_per_rev: int = STEPS_PER_REV,
                 move_margin: float = 2.0, close_port: bool = False) -> None:
        self.port = port
        # a simulated port carries its own clock (``port.clock``); the driver then waits on it
        self.clock: Clock = clock if clock is not None else (getattr(port, "clock", None) or SystemClock())
        self.reply_timeout = _positive("reply_timeout", reply_timeout)
        self.hello_timeout = _positive("hello_timeout", hello_timeout)
        self.poll_interval = _positive("poll_interval", poll_interval)
        self.move_margin = _positive("move_margin", move_margin)
        self.steps_per_rev = int(steps_per_rev)
        self.speed = _positive("speed", speed)
        self.acceleration = _positive("acceleration", acceleration)
        self.version: str | None = None
        self._close_port = close_port
        self._rx = bytearray()
        self._angle = 0.0
        self._connected = False
        self._closed = False
        self._state_unknown = False  # set by any failure: close() resets the board first
        self._disconnected = False
        self._hello_ok = False  # a horus-fw hello was seen: commands may be sent

    @property
    def name(self) -> str:
        """The port's name or URL, for messages."""
        return str(getattr(self.port, "port", None) or getattr(self.port, "name", None) or self.port)

    @property
    def angle_deg(self) -> float:
        return self._angle

    # ------------------------------------------------------------------ public commands

    def connect(self) -> None:
        """Handshake (Ctrl-X, check the hello), apply speed and acceleration, zero the position.

        Raises
        ------
        OldFirmwareError, WrongFirmwareError
            The hello names another firmware or version.
        BoardTimeoutError
            Nothing at all came back.
        """
        with self._failing():
            self.version = self._handshake(check_version=True)
            self._command(f"G1F{format_number(self.speed)}")
            self._command(f"$120={format_number(self.acceleration)}")
            self._command("G50")
            self._angle = 0.0
            self._connected = True

    def set_speed(self, deg_per_s: float) -> None:
        value = _positive("speed", deg_per_s, error=BoardArgumentError)
        with self._failing():
            self._command(f"G1F{format_number(value)}")
            self.speed = value

    def set_acceleration(self, deg_per_s2: float) -> None:
        value = _positive("acceleration", deg_per_s2, error=BoardArgumentError)
        with self._failing():
            self._command(f"$120={format_number(value)}")
            self.acceleration = value

    def motor_on(self) -> None:
        with self._failing():
            self._command("M17")

    def motor_off(self) -> None:
        with self._failing():
            self._command("M18")

    def laser_on(self, index: int) -> None:
        with self._failing():
            self._command(f"M71T{_laser(index)}", timeout=self._sync_timeout())

    def laser_off(self, index: int) -> None:
        with self._failing():
            self._command(f"M70T{_laser(index)}", timeout=self._sync_timeout())

    def light_sensor(self, channel: int = 0) -> int:
        if not isinstance(channel, int) or not 0 <= channel <= 7:
            raise BoardArgumentError(f"sensor channel must be an integer 0..7, got {channel!r}")
        command = f"M50T{channel}"
        with self._failing():
            data = self._command(command, data_lines=1)
        if len(data) != 1 or not _INTEGER.match(data[0]):
            self._state_unknown = True
            raise UnexpectedReplyError(f"{self.name}: expected one integer line before ok to {command!r}, got {data!r}")
        return int(data[0])

    def move_by(self, delta_deg: float) -> None:
        self.move_to(self._angle + float(delta_deg))

    def move_to(self, angle_deg: float) -> None:
        """Move to ``angle_deg`` (running total) and wait until the board reports it Idle there.

        Raises
        ------
        MotorStuckError
            Not Idle at the target within 1.5 x the move time plus ``move_margin``.
        BoardError
            The table stopped elsewhere, the board reset, alarmed or answered an error.
        """
        target = float(angle_deg)
        if not math.isfinite(target):
            raise BoardArgumentError(f"angle must be a finite number of degrees, got {angle_deg!r}")
        step = 360.0 / self.steps_per_rev
        target_q = round(target / step) * step
        start_q = round(self._angle / step) * step
        expected = move_time(abs(target_q - start_q), self.speed, self.acceleration)
        command = f"G1X{format_number(target)}"
        with self._failing():
            self._command(command)
            self._angle = target
            deadline = self.clock.now() + 1.5 * expected + self.move_margin
            while True:
                state, position = self._status(command)
                if state == "Idle":
                    if abs(position - target_q) > step / 2:
                        raise UnexpectedReplyError(
                            f"{self.name}: table Idle at {position:.3f} deg after {command!r}, "
                            f"expected {target_q:.4f} deg")
                    return
                if state == "Alarm":
                    raise BoardAlarmError(f"{self.name}: board in alarm during {command!r}; '$X' unlocks it")
                if state not in ("Run", "Queue", "Hold"):
                    raise UnexpectedReplyError(f"{self.name}: unknown board state {state!r} during {command!r}")
                if self.clock.now() >= deadline:
                    raise MotorStuckError(
                        f"{self.name}: table not Idle {1.5 * expected + self.move_margin:.2f} s after "
                        f"{command!r} (a {expected:.2f} s move at {self.speed:g} deg/s, "
                        f"{self.acceleration:g} deg/s^2); last status {state} at {position:.3f} deg")
                self.clock.sleep(self.poll_interval)

    def close(self) -> None:
        """Switch every laser and the motor off (resetting the board first after a failure).

        Raises
        ------
        BoardError
            Lasers or motor could not be confirmed off (e.g. the link is gone). A laser left on
            switches itself off 255 s after it was switched on.
        """
        if self._closed:
            return
        self._closed = True
        problems: list[str] = []
        try:
            if not self._hello_ok:
                return  # nothing of ours ever reached a horus-fw board: nothing to switch off
            if self._state_unknown and not self._disconnected:
                try:
                    self._handshake(check_version=False)
                except BoardError as exc:
                    problems.append(f"reset: {exc}")
            for command in [f"M70T{i}" for i in LASERS] + ["M18"]:
                if self._disconnected:
                    problems.append(f"{command}: link is gone")
                    continue
                try:
                    self._command(command, timeout=self._sync_timeout())
                except BoardError as exc:
                    problems.append(f"{command}: {exc}")
        finally:
            if self._close_port:
                self.port.close()
        if problems:
            raise BoardError(f"{self.name}: could not confirm lasers and motor off ({'; '.join(problems)}); "
                             "the firmware switches each laser off 255 s after it was switched on")

    def __enter__(self) -> HorusBoard:
        if not self._connected:
            try:
                self.connect()
            except BaseException as exc:
                self.__exit__(type(exc), exc, exc.__traceback__)
                raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.close()
        except BoardError as close_error:
            if exc is None:
                raise
            log.error("%s", close_error)  # keep the original error; report the failed shutdown

    # ------------------------------------------------------------------ protocol internals

    def _failing(self) -> _Failing:
        return _Failing(self)

    def _sync_timeout(self) -> float:
        """Laser commands answer only after motion ends: allow for a full turn at the set speed."""
        return self.reply_timeout + move_time(360.0, self.speed, self.acceleration)

    def _write(self, data: bytes, command: str) -> None:
        try:
            self.port.write(data)
        except serial.SerialException as exc:
            self._disconnected = True
            raise BoardDisconnectedError(f"{self.name}: link lost sending {command!r}: {exc}") from exc

    def _read_line(self, deadline: float, command: str) -> str:
        """Next non-empty line (without line ending) before ``deadline``."""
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
                        "(line noise or wrong baud rate?)") from None
                if not text.isprintable():
                    raise UnexpectedReplyError(f"{self.name}: control bytes {raw!r} in reply to {command!r}")
                log.debug("%s <- %s", self.name, text)
                return text
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))  # in_waiting may raise too
            except serial.SerialException as exc:
                self._disconnected = True
                raise BoardDisconnectedError(f"{self.name}: link lost waiting for the reply to {command!r}: {exc}") from exc
            if chunk:
                self._rx += chunk
                continue
            if self.clock.now() >= deadline:
                partial = f" (got {bytes(self._rx)!r} without a line end)" if self._rx else ""
                raise BoardTimeoutError(f"{self.name}: no reply to {command!r} within the timeout{partial}")
            self.clock.sleep(min(READ_POLL, deadline - self.clock.now()))

    def _command(self, command: str, *, timeout: float | None = None, data_lines: int = 0) -> list[str]:
        """Send one line, return the data lines before its ``ok``; raise on anything else."""
        log.debug("%s -> %s", self.name, command)
        self._write(command.encode("ascii") + b"\n", command)
        deadline = self.clock.now() + (self.reply_timeout if timeout is None else timeout)
        data: list[str] = []
        while True:
            line = self._read_line(deadline, command)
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
            raise BoardResetError(f"{self.name}: board reset itself ({line!r} in reply to {command!r}); "
                                  "position and laser states are lost")
        if line.startswith("ALARM:"):
            raise BoardAlarmError(f"{self.name}: {line!r} in reply to {command!r}")

    def _status(self, command: str, *, stray_ok: bool = False) -> tuple[str, float]:
        """Send ``?`` and parse ``<State,MPos:x,...>``; returns (state, x in degrees).

        ``stray_ok`` skips ``ok`` lines (after a reset the board may answer the ``\r\n`` that
        followed Ctrl-X).
        """
        self._write(b"?", "?")
        deadline = self.clock.now() + self.reply_timeout
        while True:
            line = self._read_line(deadline, f"? (during {command!r})")
            match = _STATUS.match(line)
            if match:
                x = match.group("mx") or match.group("wx")
                if x is None:
                    raise UnexpectedReplyError(f"{self.name}: status {line!r} has no position (check $10)")
                return match.group("state"), float(x)
            self._raise_for(line, command)
            if (line.startswith("[") and line.endswith("]")) or (stray_ok and line == "ok"):
                log.info("%s: %s", self.name, line)
                continue
            raise UnexpectedReplyError(f"{self.name}: expected a status '<Idle,MPos:...>' to '?', got {line!r}")

    def _handshake(self, *, check_version: bool) -> str:
        """Ctrl-X, wait for the hello, unlock an alarm; returns the firmware version."""
        try:
            self.port.reset_input_buffer()
        except serial.SerialException as exc:
            self._disconnected = True
            raise BoardDisconnectedError(f"{self.name}: link lost before the handshake: {exc}") from exc
        self._rx.clear()
        self._write(CTRL_X + b"\r\n", "Ctrl-X")
        deadline = self.clock.now() + self.hello_timeout
        seen: list[str] = []
        while True:
            try:
                line = self._read_line(deadline, "Ctrl-X (hello)")
            except BoardTimeoutError:
                if seen and check_version:
                    raise WrongFirmwareError(f"{self.name}: no horus-fw hello after Ctrl-X, got {seen[:3]!r} "
                                             "(another device, or a wrong baud rate?)") from None
                raise BoardTimeoutError(f"{self.name}: no hello within {self.hello_timeout:g} s after Ctrl-X "
                                        "(is a horus-fw board on this port, at 115200 baud?)") from None
            except UnexpectedReplyError as exc:
                seen.append(str(exc))
                continue
            match = _HELLO.match(line)
            if match is None:
                seen.append(line)  # stale replies, an ALARM: line, ...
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
        state, _ = self._status("Ctrl-X", stray_ok=True)
        if state == "Alarm":
            self._command("$X")
        return version


class _Failing:
    """Context that marks the board state unknown when a command fails (close() then resets)."""

    def __init__(self, board: HorusBoard) -> None:
        self.board = board

    def __enter__(self) -> None:
        if self.board._closed:
            raise BoardError(f"{self.board.name}: board is closed")

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None:
            self.board._state_unknown = True


def open_board(url: str, *, baudrate: int = 115200, timeout: float = 2.0, clock: Clock | None = None,
               connect: bool = True, **options: float) -> HorusBoard:
    """Open ``url`` with pyserial and return a (connected) :class:`HorusBoard` that owns the port.

    Parameters
    ----------
    url : str
        Device or URL: ``/dev/ttyUSB0``, ``/dev/ttyACM0``, ``COM3``, ``socket://host:port``,
        ``rfc2217://host:port``, ``sim://horus?clock=virtual``.
    baudrate : int
        115200 for USB boards, 19200 for Bluetooth builds.
    timeout : float
        Seconds to wait for each reply.
    clock : Clock, optional
        Clock for polling and deadlines (default: the system clock).
    connect : bool
        Run the handshake (:meth:`HorusBoard.connect`) before returning.
    **options
        Further :class:`HorusBoard` options (``speed``, ``acceleration``, ...).
    """
    try:
        port = serial.serial_for_url(url, baudrate=baudrate, timeout=0.02)
    except (serial.SerialException, ValueError) as exc:
        raise BoardError(f"cannot open board port {url!r} at {baudrate} baud: {exc}") from exc
    board = HorusBoard(port, clock=clock, reply_timeout=timeout, close_port=True, **options)  # type: ignore[arg-type]
    if connect:
        try:
            board.connect()
        except BaseException:
            try:
                board.close()
            except BoardError as close_error:
                log.error("%s", close_error)
            raise
    return board


def _positive(name: str, value: float, *, error: type[Exception] = ValueError) -> float:
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise error(f"{name} must be a finite number > 0, got {value!r}")
    return number


def _laser(index: int) -> int:
    if not isinstance(index, int) or isinstance(index, bool) or index not in LASERS:
        raise BoardArgumentError(f"laser index must be one of {LASERS}, got {index!r}")
    return index
