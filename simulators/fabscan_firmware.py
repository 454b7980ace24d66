"""A mock of the FabScan firmware (FabScanPi-Firmware v.20190211) that follows its source.

Sources, read through the search tool (never copied): mariolukas/FabScanPi-Firmware at commit
2f81c2d6 (``Version.h`` v.20190211): ``FabScanArduinoFirmware.ino`` (setup, loop),
``Interpreter.cpp`` (processCommand, parsenumber, help, version, board, where, ready),
``MotorDriver.cpp`` (do_move, step, step_blocking, turn), ``configuration.h`` (57600 baud,
MAX_BUF 64), ``boards.h``; ``LaserDriver.cpp`` and ``AccelStepper.cpp`` at the stored versions
(4dd256e1). How a host talks to it: mariolukas/FabScanPi-Server ``FSSerial.py`` (``M200;`` for
the version, ``G0x T<steps> F<speed>`` moves, ``M21``/``M19`` lasers, 57600 baud).

The protocol, as the source has it:

- No hello at power-on (``setup``: ``version()`` and ``ready()`` are commented out).
- ``loop``: every byte read is echoed back at once (``\\r`` and ``\\n`` too); up to 63 bytes
  of a line are kept; ``\\n`` or ``\\r`` ends it; after the command the prompt ``>\\r\\n``.
- Words are found only at the start of space-separated tokens (``parsenumber``, with
  ``atoi``: 16-bit ``int``); one G and one M command per line, G first.
- ``G0``/``G1``/``G4 T<steps> F<steps/s>``: relative move at a constant rate
  (AccelStepper ``runSpeedToPosition``), speed clamped to 2000 steps/s; without ``F`` the
  step interval is 0 and the firmware never returns (it hangs until reset). The loop blocks
  while the table turns: no echo, no prompt until the move is done.
- ``G2 T<steps>``: AccelStepper ``runToNewPosition`` with 500 steps/s^2 up to 2000 steps/s.
- ``G6``/``G7``: turn continuously at 1000 steps/s while the loop runs / stop.
- ``M17``/``M18`` driver enable/release (a released driver ignores step pulses: the table
  does not turn), ``M19``/``M20`` left laser on/off, ``M21``/``M22`` right laser on/off,
  ``M4`` both lasers off and LEDs, ``M5`` LEDs (100 ms), ``M100`` help, ``M114`` position
  (never updated: ``T0.00``), ``M200`` version, ``M201`` board number, ``N``/``*`` line
  numbers and checksums, ``M110`` line number. Anything else: silently ignored.

Lasers: index 1 is the right laser (``M21``/``M22``, FabScanPi-Server's laser 0), index 2 the
left one (``M19``/``M20``). Not modelled: the ``L`` word (a laser stepper the FabScanPi HAT
does not have; ignored), LED colours, the time bytes take on the wire, the few microseconds
each AccelStepper poll adds to a step interval.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.mock_device import (
    HISTORY,
    Faults,
    FirmwareStateError,
    LaserSpans,
    MockDevice,
    TableState,
    default_sensor,
)
from lasersurf.simulators.motion import ConstantRateMove, ScheduledMove, accelstepper_run_to

__all__ = ["MockFabScanFirmware", "FABSCAN_VERSION", "FABSCAN_BAUDRATE", "FABSCAN_STEPS_PER_REV", "PROMPT"]

FABSCAN_VERSION = "v.20190211"  # Version.h BUILD_VERSION
FABSCAN_BAUDRATE = 57600  # configuration.h BAUD_RATE
FABSCAN_STEPS_PER_REV = 3200  # 200-step motor at 1/16 (configuration.h STEPS_PER_TURN of earlier versions)
MOTHERBOARD = 1  # boards.h BOARD_FABSCANPI, configuration.h default
MAX_BUF = 64  # configuration.h
RX_BUFFER = 64  # Arduino HardwareSerial: the ring holds 63 bytes
MAX_SPEED = 2000.0  # MotorDriver.cpp initialize_motor_driver: turntable.setMaxSpeed(2000)
INITIAL_SPEED = 700.0  # turntable.setSpeed(700)
BLOCKING_ACCELERATION = 500.0  # step_blocking: setAcceleration(500)
TURN_RATE = 1000.0  # turn(): setSpeed(1000)
LED_DELAY = 0.1  # Interpreter.cpp set_leds: delay(100)
BOOT_SECONDS = 2.0
PROMPT = b">\r\n"  # Interpreter.cpp ready(): Serial.println(">")
_HELP = (
    f"FabScan G-CODDE Interpreter Version: {FABSCAN_VERSION}\r\nCommands:\r\n"
    "G00 [T(steps)]; - linear move\r\nG01 [T(steps)] [L(steps)] [F(feedrate)]; - move\r\n"
    "M17; - enable motors\r\nM18; - disable motors\r\nM19; - turn left laser on\r\n"
    "M20; - turn left laser off\r\nM21; - turn right laser on\r\nM22; - turn right laser off\r\n"
    "M100; - this help message\r\nM114; - report position and feedrate\r\n"
)


def atoi16(text: bytes) -> int:
    """avr-libc ``atoi`` into a 16-bit ``int``: leading white space, a sign, digits; wraps."""
    i = 0
    while i < len(text) and text[i] in b" \t\n\v\f\r":
        i += 1
    sign = 1
    if i < len(text) and text[i] in b"+-":
        sign = -1 if text[i] == ord("-") else 1
        i += 1
    value = 0
    while i < len(text) and 48 <= text[i] <= 57:
        value = value * 10 + text[i] - 48
        i += 1
    value = (sign * value) & 0xFFFF
    return value - 0x10000 if value >= 0x8000 else value


def parsenumber(buffer: bytes, code: str, default: int) -> int:
    """Interpreter.cpp parsenumber: ``code`` at the start of a space-separated token, then atoi."""
    for token in buffer.split(b" "):
        if token[:1] == code.encode("ascii"):
            return atoi16(token[1:])
    return default


def arduino_float(value: float, digits: int = 2) -> str:
    """Arduino Print::printFloat (``Serial.println(float)``): rounding by 0.5e-digits."""
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf"
    sign = "-" if value < 0 else ""
    value = abs(value) + 0.5 / 10**digits
    integer = int(value)
    remainder = value - integer
    text = f"{sign}{integer}"
    if digits:
        text += "."
        for _ in range(digits):
            remainder *= 10
            digit = int(remainder)
            text += str(digit)
            remainder -= digit
    return text


class MockFabScanFirmware(MockDevice):
    """The FabScan firmware as a state machine: :meth:`write` bytes in, :meth:`read` bytes out.

    Parameters
    ----------
    clock : Clock
        Source of time.
    faults : Faults, optional
        Fault injection (``stuck``: the move's steps are sent but the table does not turn).
    name : str
        Version string ``M200`` prints.
    baudrate : int
        The firmware's line speed (57600).
    auto_reset : bool
        The board resets when a host opens the port (an Arduino's DTR line).
    boot_seconds : float
        Bootloader time after such a reset; bytes sent meanwhile are lost.
    steps_per_rev : int
        Motor steps per table revolution (the mock's angle: steps * 360 / steps_per_rev).
    sensor : callable, optional
        Unused (the FabScan firmware has no light sensor); kept so the rig can build either mock.
    """

    def __init__(self, *, clock: Clock, faults: Faults | None = None, name: str = FABSCAN_VERSION,
                 baudrate: int = FABSCAN_BAUDRATE, auto_reset: bool = True, boot_seconds: float = BOOT_SECONDS,
                 steps_per_rev: int = FABSCAN_STEPS_PER_REV,
                 sensor: Callable[[int, TableState], int] = default_sensor) -> None:
        super().__init__(clock=clock, faults=faults, baudrate=baudrate, auto_reset=auto_reset,
                         boot_seconds=boot_seconds)
        self.name = name
        self.steps_per_rev = int(steps_per_rev)
        self._power_on(self.clock.now(), boot=None)

    def _receive(self, byte: int, now: float) -> None:
        """Arduino HardwareSerial: the receive ring keeps 63 bytes."""
        self._enqueue(byte, now, RX_BUFFER - 1)

    def _next_event_time(self) -> float | None:
        if self._rx and math.isfinite(self._busy_until):
            return max(self._busy_until, self._rx[0][0])
        return None

    # ------------------------------------------------------------------ state

    def table_state(self, t: float | None = None) -> TableState:
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            t = now if t is None else float(t)
            if t < self._history_start:
                raise FirmwareStateError(
                    f"state at t={t:.6f} s is before the retained history (from {self._history_start:.6f} s)")
            steps = self._steps_at(t)
            moving = any(m.start <= t < m.end and m.steps_at(m.end) != m.start_steps for m in self._moves)
            lasers = frozenset(i + 1 for i in range(2) if self._lasers[i].on_at(t))
            return TableState(time=t, angle_deg=steps * 360.0 / self.steps_per_rev, moving=moving,
                              lasers_on=lasers, motor_enabled=self._enabled_at(t))

    # ------------------------------------------------------------------ internals

    def _power_on(self, t: float, *, boot: float | None) -> None:
        """setup(): lasers off, drivers released, no message."""
        self._rx = deque()
        self._buffer = bytearray()
        self._moves: list[ConstantRateMove | ScheduledMove] = []
        self._steps_base = 0
        self._history_start = t
        self._lasers = [LaserSpans(), LaserSpans()]  # right (M21/M22), left (M19/M20)
        self._enable_changes: list[tuple[float, bool]] = [(t, False)]
        self._line_number = 0
        self._turning_since: float | None = None  # G6: turning from this time (while the loop runs)
        self._turntable_pos = 0  # AccelStepper turntable's own count (only turn() moves it)
        self._turntable_speed = INITIAL_SPEED
        start = t if boot is None else t + boot
        self._discard_until = start if boot is not None else -math.inf
        self._busy_until = start  # the loop runs from here

    def _advance(self, now: float) -> None:
        while self.connected and self._rx:
            t = max(self._busy_until, self._rx[0][0])
            if t > now:
                break
            _, c = self._rx.popleft()
            self._busy_until = t
            self._take_char(c, t)
        self._fold_history(now)

    def _take_char(self, c: int, t: float) -> None:
        """loop(): echo, keep up to MAX_BUF - 1 bytes, a line ends at \\n or \\r."""
        self._out.emit(t, bytes([c]))
        if len(self._buffer) < MAX_BUF - 1:
            self._buffer.append(c)
        if c in (10, 13):
            line = bytes(self._buffer)
            self._buffer.clear()
            self._execute(line, t)

    def _execute(self, line: bytes, t: float) -> None:
        counted = bool(line.strip(b"\r\n"))
        number = 0
        if counted:
            self.lines_received += 1
            number = self.lines_received
            if number == self.faults.disconnect:
                self.connected = False
                self._out.clear()
                self._rx.clear()
                return
            if number == self.faults.reset:
                self._power_on(t, boot=0.0)
                return
        text, done = self._process(line, t)
        self._out.reply(done, number, text + PROMPT)
        self._busy_until = done

    def _process(self, buffer: bytes, t: float) -> tuple[bytes, float]:  # noqa: C901 - processCommand
        """Interpreter.cpp processCommand: returns (output, time the loop runs again)."""
        if buffer[:1] == b";":
            return b"", t
        cmd = parsenumber(buffer, "N", -1)
        if cmd != -1 and buffer[:1] == b"N":
            if cmd != self._line_number:
                return f"BADLINENUM {self._line_number}\r\n".encode("ascii"), t
            star = buffer.find(b"*")
            if star < 0:
                return b"", t
            checksum = 0
            for byte in buffer[:star]:
                checksum ^= byte
            signed = checksum - 256 if checksum >= 128 else checksum  # a C char
            try:
                against = int(float(buffer[star + 1:].split()[0])) if buffer[star + 1:].split() else 0
            except ValueError:
                against = 0
            if signed != against:
                return f"BADCHECKSUM {self._line_number}\r\n".encode("ascii"), t
            self._line_number += 1
        out = b""
        g = parsenumber(buffer, "G", -1)
        if g in (0, 1, 2, 4):
            steps, rate = parsenumber(buffer, "T", 0), parsenumber(buffer, "F", 0)
            if steps != 0:
                t = self._move(steps, float(rate), t, blocking=g == 2)
        elif g == 6:
            if self._turning_since is None:
                self._turning_since = t
                self._turntable_speed = TURN_RATE
        elif g == 7:
            self._stop_turning(t)
        m = parsenumber(buffer, "M", -1)
        if m == 4:
            self._laser(0, False, t)
            self._laser(1, False, t)
            t += LED_DELAY
        elif m == 5:
            t += LED_DELAY
        elif m == 17:
            self._enable(t, True)
        elif m == 18:
            self._enable(t, False)
        elif m in (19, 20):
            self._laser(1, m == 19, t)
        elif m in (21, 22):
            self._laser(0, m == 21, t)
        elif m == 100:
            out += _HELP.encode("ascii")
        elif m == 110:
            self._line_number = parsenumber(buffer, "N", self._line_number)
        elif m == 114:
            out += (f"T{arduino_float(0.0)}\r\nL{arduino_float(0.0)}\r\nF{arduino_float(10000.0)}\r\nREL\r\n"
                    .encode("ascii"))
        elif m == 200:
            out += f"{self.name}\r\n".encode("ascii")
        elif m == 201:
            out += f"{MOTHERBOARD}\r\n".encode("ascii")
        return out, t

    def _move(self, steps: int, rate: float, t: float, *, blocking: bool) -> float:
        """MotorDriver.cpp do_move -> step() or step_blocking(); returns when the loop runs again."""
        was_turning = self._turning_since is not None
        self._stop_turning(t)
        self.moves_received += 1
        stuck = self.moves_received == self.faults.stuck or not self._enabled_at(t)  # released: no torque
        start_steps = self._steps_at(t)
        f = np.float32
        if blocking:  # a copy of the turntable stepper: setSpeed(F), setAcceleration(500), runToNewPosition(T)
            speed = self._turntable_speed
            if rate != speed:
                speed = float(np.clip(rate, -MAX_SPEED, MAX_SPEED))
            c0 = float(f(0.676) * f(math.sqrt(2.0 / BLOCKING_ACCELERATION)) * f(1e6))
            to_stop = int(f(f(speed) * f(speed)) / f(2.0 * BLOCKING_ACCELERATION))
            if to_stop <= 1:  # computeNewSpeed at the copy's target: stopped
                state: dict[str, Any] = dict(speed=0.0, n=0, c0=c0, cn=c0, direction=1)
            else:
                state = dict(speed=-float(f(1e6) / f(c0)), n=1, c0=c0, cn=c0, direction=-1)
            try:  # the target is absolute on the turntable object's own count
                times, positions = accelstepper_run_to(self._turntable_pos, steps, max_speed=MAX_SPEED,
                                                       acceleration=BLOCKING_ACCELERATION, **state)
            except ValueError:
                return math.inf
            relative = positions - self._turntable_pos
            move: ConstantRateMove | ScheduledMove = ScheduledMove(
                start=t, start_steps=start_steps, times=times, positions=start_steps + (0 * relative if stuck else relative))
            done = move.end
        else:  # step(): a copy; move(T); setSpeed(F); runSpeedToPosition until there
            speed = float(np.clip(rate, -MAX_SPEED, MAX_SPEED))
            if speed == 0.0:
                return math.inf  # step interval 0: runSpeedToPosition never steps, the loop never ends
            interval = int(f(1e6) / f(abs(speed))) / 1e6  # unsigned long microseconds
            move = ConstantRateMove(start=t, start_steps=start_steps,
                                    end_steps=start_steps if stuck else start_steps + steps, interval=interval)
            done = t + (abs(steps) - 1) * interval
        self._moves.append(move)
        if was_turning:
            self._turning_since = done  # turn() runs again once the loop does
        return done

    def _stop_turning(self, t: float) -> None:
        """G7 (or a command that blocks the loop): the steps turn() took so far become a move."""
        if self._turning_since is None:
            return
        since, self._turning_since = self._turning_since, None
        count = int(math.floor((t - since) * TURN_RATE)) + 1 if t >= since else 0
        start_steps = self._steps_at(since)
        end_steps = start_steps + count if self._enabled_at(since) else start_steps
        self._moves.append(ConstantRateMove(start=since, start_steps=start_steps, end_steps=end_steps,
                                            interval=1.0 / TURN_RATE))
        self._turntable_pos += count

    def _steps_at(self, t: float) -> int:
        steps = self._steps_base
        for move in self._moves:
            if t < move.start:
                break
            steps = move.steps_at(t)
        since = self._turning_since
        if since is not None and t >= since and self._enabled_at(since):
            steps += int(math.floor((t - since) * TURN_RATE)) + 1
        return steps

    def _enable(self, t: float, on: bool) -> None:
        self._enable_changes.append((t, on))
        if len(self._enable_changes) > HISTORY:
            del self._enable_changes[0]

    def _enabled_at(self, t: float) -> bool:
        state = False
        for when, on in self._enable_changes:
            if when > t:
                break
            state = on
        return state

    def _laser(self, index: int, on: bool, t: float) -> None:
        if on:
            self._lasers[index].switch_on(t)
        else:
            self._lasers[index].switch_off(t)

    def _fold_history(self, now: float) -> None:
        while len(self._moves) > HISTORY and self._moves[0].end <= now:
            done = self._moves.pop(0)
            self._steps_base = done.steps_at(done.end)
            self._history_start = done.end
