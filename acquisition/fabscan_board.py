"""Driver of a FabScan board (FabScanPi-Firmware v.20190211) on an opened pyserial port.

The protocol, from the firmware's source (``FabScanArduinoFirmware.ino`` loop,
``Interpreter.cpp`` processCommand, ``MotorDriver.cpp`` step) and how FabScanPi-Server talks
to it (``FSSerial.py``): 57600 baud; the board echoes every byte it reads; a line ends at
``\\n``; after each command it prompts ``>\\r\\n``. The driver checks the echo byte for byte (line
noise and a wrong baud rate show there at once), then takes the lines before the prompt as the
command's output.

- No hello: an Arduino that reset because the port was opened ignores bytes for ~2 s; the
  driver sends an empty line until a prompt comes, then asks ``M200`` for the version.
- Moves are relative, in motor steps, at a constant rate: ``G01 T<steps> F<steps/s>``
  (at most 2000 steps/s; ``T`` is a 16-bit int, so long moves go in pieces). The prompt comes
  when the move is done; its deadline is the step count over the rate plus a margin. The
  firmware keeps no position: the driver counts (``angle_deg``), so a resume needs the table
  put back at the origin by hand. A released driver (``M18``) ignores step pulses, so moves
  need ``motor_on()`` (``M17``) first.
- Lasers: 1 is the right laser (``M21``/``M22``, FabScanPi-Server's laser 0), 2 the left one
  (``M19``/``M20``). No light sensor, no acceleration setting.
- A board that hangs (the firmware has no reset command) is reset by pulsing DTR, as the
  Arduino's auto-reset does.
"""

from __future__ import annotations

import logging
import math
import re

import serial

from lasersurf.acquisition.board import (
    MOVE_SLACK,
    BoardArgumentError,
    BoardError,
    BoardProbe,
    BoardStatus,
    BoardTimeoutError,
    LineBoard,
    MotorStuckError,
    UnexpectedReplyError,
    UnsupportedError,
    WrongFirmwareError,
    laser_index,
    positive,
)
from lasersurf.acquisition.clock import Clock

log = logging.getLogger(__name__)

FABSCAN_BAUDRATE = 57600
FABSCAN_STEPS_PER_REV = 3200
MAX_RATE = 2000  # steps/s: MotorDriver.cpp setMaxSpeed(2000), AccelStepper::setSpeed constrains to it
MAX_STEPS = 32767  # Interpreter.cpp parsenumber -> atoi: a 16-bit int on the AVR
PROMPT = ">"
READY_PROBE = 0.5  # s between empty lines while waiting for a booting board
_VERSION = re.compile(r"^v\.\d{8}$")
_LASER_CODES = {1: (21, 22), 2: (19, 20)}  # index -> (on, off)


class FabScanBoard(LineBoard):
    """Driver of a FabScan firmware board.

    Parameters
    ----------
    port : serial.SerialBase
        Opened port at 57600 baud.
    clock : Clock, optional
        Time for deadlines (default: the port's clock, else the system clock).
    reply_timeout : float
        Seconds to wait for the prompt of a command that does not move the table.
    hello_timeout : float
        Seconds to wait for the first prompt (a board that reset as the port opened boots ~2 s).
    speed : float
        Table speed, deg/s (at most 2000 steps/s).
    steps_per_rev : int
        Motor steps per table revolution (200-step motor at 1/16: 3200).
    move_margin : float
        Seconds allowed beyond ``(1 + MOVE_SLACK)`` x the move time before a move counts as stuck.
    received : bytes
        Bytes already read from the port (by :func:`~lasersurf.acquisition.board.identify_board`).
    close_port : bool
        Close ``port`` in :meth:`close`.
    """

    dialect = "fabscan"
    lasers = (1, 2)
    acceleration = None  # constant-rate moves: the firmware has no acceleration for them

    def __init__(self, port: serial.SerialBase, *, clock: Clock | None = None, reply_timeout: float = 2.0,
                 hello_timeout: float = 4.0, speed: float = 90.0, steps_per_rev: int = FABSCAN_STEPS_PER_REV,
                 move_margin: float = 2.0, received: bytes = b"", close_port: bool = False) -> None:
        super().__init__(port, clock=clock, reply_timeout=reply_timeout, received=received, close_port=close_port)
        self.hello_timeout = positive("hello_timeout", hello_timeout)
        self.move_margin = positive("move_margin", move_margin)
        self.steps_per_rev = int(positive("steps_per_rev", steps_per_rev))
        self.speed = self._check_speed(speed)
        self.version: str | None = None
        self._angle = 0.0
        self._steps = 0  # the driver's own count: the firmware keeps none
        self._connected = False
        self._ready = False  # a prompt was seen: commands may be sent
        self._motor = False

    @property
    def angle_deg(self) -> float:
        return self._angle

    @property
    def max_speed(self) -> float:
        """The fastest table speed the firmware runs, deg/s."""
        return MAX_RATE * 360.0 / self.steps_per_rev

    # ------------------------------------------------------------------ public commands

    def connect(self) -> None:
        """Wait until the board prompts (after its boot), check ``M200``'s version, zero the count."""
        with self._failing():
            self._wait_ready()
            data = self._command("M200", data_lines=1)
            version = data[0] if data else ""
            if not _VERSION.match(version):
                raise WrongFirmwareError(f"{self.name}: expected a FabScan firmware version like 'v.20190211' "
                                         f"in reply to 'M200', got {data!r}")
            self.version = version
            self._angle, self._steps = 0.0, 0
            self._connected = True

    def probe(self) -> BoardProbe:
        """The board is there (it prompts), but the FabScan firmware cannot say where the table stands."""
        with self._failing():
            self._wait_ready()
        return BoardProbe(state="unknown", position_deg=None, hello_seen=False)

    def status(self) -> BoardStatus:
        """The board answers an empty line (its loop runs: no move in progress); no position report."""
        with self._failing():
            self._command("")
        return BoardStatus(state="Idle", position_deg=None)

    def zero(self) -> None:
        """The current position becomes 0 deg (the driver's count: the firmware keeps none)."""
        self._angle, self._steps = 0.0, 0

    def set_speed(self, deg_per_s: float) -> None:
        self.speed = self._check_speed(deg_per_s)

    def set_acceleration(self, deg_per_s2: float) -> None:
        raise UnsupportedError(f"{self.name}: the FabScan firmware moves at a constant rate (G01): "
                               "there is no acceleration to set; set the speed instead")

    def motor_on(self) -> None:
        with self._failing():
            self._command("M17")
            self._motor = True

    def motor_off(self) -> None:
        with self._failing():
            self._command("M18")
            self._motor = False

    def laser_on(self, index: int) -> None:
        with self._failing():
            self._command(f"M{_LASER_CODES[laser_index(index, self.lasers)][0]}")

    def laser_off(self, index: int) -> None:
        with self._failing():
            self._command(f"M{_LASER_CODES[laser_index(index, self.lasers)][1]}")

    def light_sensor(self, channel: int = 0) -> int:
        raise UnsupportedError(f"{self.name}: the FabScan firmware has no light sensor")

    def move_by(self, delta_deg: float) -> None:
        self.move_to(self._angle + float(delta_deg))

    def move_to(self, angle_deg: float) -> None:
        """Turn to ``angle_deg`` (running total) in constant-rate ``G01`` moves; returns when the board prompts.

        Raises
        ------
        BoardArgumentError
            The angle is not finite, or the motor is released (call :meth:`motor_on` first).
        MotorStuckError
            No prompt within ``(1 + MOVE_SLACK)`` x the move time plus ``move_margin``.
        """
        target = float(angle_deg)
        if not math.isfinite(target):
            raise BoardArgumentError(f"angle must be a finite number of degrees, got {angle_deg!r}")
        if not self._motor:
            raise BoardArgumentError(f"{self.name}: the motor is released, so the table would not turn: "
                                     "call motor_on() (M17) before moving")
        target_steps = round(target * self.steps_per_rev / 360.0)
        rate = self._rate()
        interval = int(1e6 / rate) / 1e6  # the firmware's step interval, whole microseconds
        with self._failing():
            while target_steps != self._steps:
                delta = max(-MAX_STEPS, min(MAX_STEPS, target_steps - self._steps))
                expected = (abs(delta) - 1) * interval
                command = f"G01 T{delta} F{rate}"
                try:
                    self._command(command, timeout=(1.0 + MOVE_SLACK) * expected + self.move_margin)
                except BoardTimeoutError as exc:
                    raise MotorStuckError(f"{self.name}: no prompt {(1.0 + MOVE_SLACK) * expected + self.move_margin:.2f}"
                                          f" s after {command!r} (a {expected:.2f} s move at {rate} steps/s): {exc}") from None
                self._steps += delta
            self._angle = target

    def close(self) -> None:
        """Switch both lasers and the motor off (resetting the board by DTR first after a failure)."""
        self._shut_down([f"M{_LASER_CODES[i][1]}" for i in self.lasers] + ["M18"], ready=self._ready,
                        recover=self._recover, hint="unplug the board to be sure the lasers are off")

    # ------------------------------------------------------------------ protocol internals

    def _check_speed(self, deg_per_s: float) -> float:
        value = positive("speed", deg_per_s, error=BoardArgumentError)
        rate = value * self.steps_per_rev / 360.0
        if rate > MAX_RATE + 1e-9 or round(rate) < 1:
            raise BoardArgumentError(f"speed {value:g} deg/s is {rate:.4g} steps/s; the FabScan firmware runs 1.."
                                     f"{MAX_RATE} steps/s ({360.0 / self.steps_per_rev:g}..{self.max_speed:g} deg/s "
                                     f"at {self.steps_per_rev} steps per revolution)")
        return value

    def _rate(self) -> int:
        return max(1, min(MAX_RATE, round(self.speed * self.steps_per_rev / 360.0)))

    def _command(self, command: str, *, timeout: float | None = None, data_lines: int = 0) -> list[str]:
        """Send one line; check its echo; return the lines before the prompt."""
        self._write(command.encode("ascii") + b"\n", command)
        deadline = self.clock.now() + (self.reply_timeout if timeout is None else timeout)
        data: list[str] = []
        echoed = not command
        while True:
            line = self._read_line(deadline, command)
            assert line is not None
            if not echoed:
                if line != command:
                    raise UnexpectedReplyError(f"{self.name}: the board echoed {line!r} for {command!r} "
                                               "(line noise, or a wrong baud rate: the FabScan firmware runs at "
                                               f"{FABSCAN_BAUDRATE}, check --baud)")
                echoed = True
                continue
            if line == PROMPT:
                return data
            if len(data) < data_lines:
                data.append(line)
                continue
            raise UnexpectedReplyError(f"{self.name}: expected the prompt '>' after {command!r}, got {line!r}")

    def _wait_ready(self) -> None:
        """Send empty lines until the board prompts (it may be booting), then drop what else comes."""
        deadline = self.clock.now() + self.hello_timeout
        next_probe = self.clock.now()
        while True:
            now = self.clock.now()
            if now >= next_probe:
                self._write(b"\n", "(empty line)")
                next_probe = now + READY_PROBE
            try:
                line = self._read_line(deadline, "(empty line)", until=min(next_probe, deadline))
            except BoardTimeoutError:
                raise BoardTimeoutError(
                    f"{self.name}: no prompt '>' within {self.hello_timeout:g} s (is a FabScan board on this port, "
                    f"at {FABSCAN_BAUDRATE} baud? check --port and --baud)") from None
            except UnexpectedReplyError as exc:
                raise WrongFirmwareError(f"{exc}; is a FabScan board on this port?") from None
            if line == PROMPT:
                break
        quiet_until = self.clock.now() + 0.05
        while self.clock.now() < quiet_until:  # a probe answered late, the echo of another: drop them
            if self._fill("(empty line)"):
                quiet_until = self.clock.now() + 0.05
            else:
                self.clock.sleep(min(0.005, max(0.0, quiet_until - self.clock.now())))
        self._rx.clear()
        self._ready = True

    def _recover(self) -> None:
        self._pulse_dtr()
        self._wait_ready()

    def _pulse_dtr(self) -> None:
        """DTR low then high: the Arduino's auto-reset (the firmware has no reset command)."""
        try:
            self.port.dtr = False
            self.clock.sleep(0.05)
            self.port.dtr = True
        except (serial.SerialException, OSError) as exc:
            self._disconnected = True
            raise BoardError(f"{self.name}: could not reset the board by DTR: {exc}") from exc
        self._motor = False
