"""A mock of the horus-fw 0.2 firmware (a GRBL 0.9 fork) that follows its source: bytes in, bytes out.

The board's state (position in whole motor steps, planner, lasers, motor, settings, parser
modes) is evaluated lazily at ``clock.now()`` whenever the host writes or reads, with time from
an injected :class:`~lasersurf.acquisition.clock.Clock` (a virtual clock makes a full turn free).

Sources, read through the search tool (never copied): bqlabs/horus-fw ``gcode.c`` (the 0.2 parser
with G0/G1/G50), ``settings.c``, ``motion_control.c``, ``main.c``, ``config.h``, ``defaults.h``,
``cpu_map.h``, ``system.h``; the files the index holds only in the horus-fw copies of
LibreScanner/horus-fw (``Marlin/``) and grbl/grbl@168d27fc: ``protocol.c``, ``report.c``,
``laser_control.c``, ``serial.c``, ``system.c``, ``planner.c``, ``stepper.c``, ``print.c``,
``nuts_bolts.c``, ``ldr.c``. Each rule below names the file and function it follows; the
byte-exact transcript tests in ``tests/simulators/test_firmware.py`` do the same.

Not modelled (documented choices, not firmware facts): feed hold ``!`` (ignored); the time bytes
take on the wire; EEPROM write time of ``$x=`` settings; ``$I`` (the 0.2 build string is not in
the sources read; answered ``error: Invalid statement``); ``'?'`` answered while the main loop is
inside a ``delay_ms`` (answered at once); junction speeds between queued moves (each move starts
and ends at rest); a planner queue limit; what uninitialised C variables hold (``word_bit`` before
the first word that sets it: no modal-group check); float-to-unsigned conversions of negative
G/M numbers (undefined in C: ``Unsupported command``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from lasersurf.acquisition.clock import Clock
from lasersurf.simulators.mock_device import (
    HISTORY,
    FaultSpecError,
    Faults,
    FirmwareStateError,
    LaserSpans,
    MockDevice,
    TableState,
    default_sensor,
)
from lasersurf.simulators.motion import TrapezoidMove, trapezoid_distance, trapezoid_time

__all__ = ["MockFirmware", "Faults", "FaultSpecError", "FirmwareStateError", "TableState", "default_sensor",
           "trapezoid_time", "trapezoid_distance", "DEFAULT_NAME", "STEPS_PER_REV", "HELLO_TEMPLATE", "LASER_AUTO_OFF"]

DEFAULT_NAME = "Horus 0.2"
HELLO_TEMPLATE = "\r\n{name} ['$' for help]\r\n"  # report.c report_init_message
BAUDRATE = 115200  # config.h BAUD_RATE (19200 with BTENABLED, the Bluetooth build)
STEPS_PER_REV = 3200  # defaults.h DEFAULTS_HORUS: 16/1.8 step/deg
BOOT_SECONDS = 2.0  # an Arduino's bootloader after the DTR reset of a port open (the issue's ~2 s)
LINE_BUFFER_SIZE = 80  # protocol.h
RX_BUFFER_SIZE = 128  # serial.h: the ring holds RX_BUFFER_SIZE - 1 bytes
N_STARTUP_LINE = 2  # config.h
ALARM_DELAY = 0.5  # report.c report_alarm_message: delay_ms(500)
MINIMUM_FEED_RATE = 1.0  # config.h, deg/min
# laser_control.c: timer2 at 16 MHz / 256 / 244 interrupts; every 256 interrupts count one "second"
TIMER2_INTERRUPT = 244 * 256 / 16e6
LASER_SECONDS = 255  # laser_control.c ISR: a laser goes off at its 255th counted second
LASER_AUTO_OFF = LASER_SECONDS * 256 * TIMER2_INTERRUPT  # s: the longest a laser stays on (254.85 s)

_IDLE, _QUEUED, _CYCLE, _ALARM, _CHECK = "Idle", "Queue", "Run", "Alarm", "Check"
_STATUS = {0: "ok", 1: "Expected command letter", 2: "Bad number format", 3: "Invalid statement",
           4: "Value < 0", 5: "Setting disabled", 6: "Value < 3 usec", 7: "EEPROM read fail. Using defaults",
           8: "Not idle", 9: "Alarm lock", 10: "Homing not enabled", 11: "Line overflow",
           20: "Unsupported command", 21: "Modal group violation", 22: "Undefined feed rate"}
_HELP = (  # report.c report_grbl_help
    "$$ (view settings)\r\n$# (view # parameters)\r\n$G (view parser state)\r\n"
    "$I (view build info)\r\n$N (view startup blocks)\r\n$x=value (save setting)\r\n"
    "$Nx=line (save startup block)\r\n$C (check gcode mode)\r\n$X (kill alarm lock)\r\n"
    "~ (cycle start)\r\n! (feed hold)\r\n? (current status)\r\nctrl-x (reset)\r\n"
)


def f32(value: float) -> float:
    """``value`` rounded to an AVR ``float`` (avr-gcc's float and double are both 32-bit)."""
    return float(np.float32(value))


def status_message(code: int) -> bytes:
    """report.c report_status_message: ``ok`` or ``error: <text>`` (``Invalid gcode ID:<n>`` for the rest)."""
    if code == 0:
        return b"ok\r\n"
    text = _STATUS.get(code, f"Invalid gcode ID:{code}")
    return f"error: {text}\r\n".encode("ascii")


def print_float(value: float, decimals: int) -> str:
    """print.c printFloat: float arithmetic, +0.5 rounding, always a decimal point (``"6000."`` for 0 decimals)."""
    n = f32(value)
    sign = ""
    if n < 0:
        sign, n = "-", -n
    d = decimals
    while d >= 2:
        n = f32(n * 100)
        d -= 2
    if d:
        n = f32(n * 10)
    n = f32(n + 0.5)
    digits = str(int(n))
    if decimals == 0:
        return f"{sign}{digits}."
    digits = digits.rjust(decimals + 1, "0")
    return f"{sign}{digits[:-decimals]}.{digits[-decimals:]}"


def read_float(line: bytes, pos: int) -> tuple[float, int] | None:
    """nuts_bolts.c read_float: sign, up to 8 significant digits, one '.'; no exponent. (value, next index)."""
    i = pos

    def at(k: int) -> int:
        return line[k] if k < len(line) else 0

    negative = False
    if at(i) == ord("-"):
        negative, i = True, i + 1
    elif at(i) == ord("+"):
        i += 1
    intval = exp = ndigit = 0
    decimal = False
    while True:
        c = at(i)
        digit = (c - 48) & 0xFF
        if digit <= 9:
            ndigit += 1
            if ndigit <= 8:
                if decimal:
                    exp -= 1
                intval = intval * 10 + digit
            elif not decimal:
                exp += 1
        elif c == ord(".") and not decimal:
            decimal = True
        else:
            break
        i += 1
    if not ndigit:
        return None
    value = f32(intval)
    if value != 0:
        while exp <= -2:
            value = f32(value * f32(0.01))
            exp += 2
        if exp < 0:
            value = f32(value * f32(0.1))
        elif exp > 0:
            while exp > 0:
                value = f32(value * 10)
                exp -= 1
    return (-value if negative else value), i


def _uint8(value: float) -> int:
    """A float stored in a C ``uint8_t`` (values >= 256 wrap; negatives are undefined in C: -1)."""
    if value < 0:
        return -1
    return int(math.trunc(value)) & 0xFF


@dataclass
class Settings:
    """settings.h settings_t with defaults.h DEFAULTS_HORUS (EEPROM: kept across resets)."""

    steps_per_deg: list[float] = field(default_factory=lambda: [f32(16 / 1.8)] * 3)
    max_rate: list[float] = field(default_factory=lambda: [f32(180.0 * 60)] * 3)  # deg/min
    acceleration: list[float] = field(default_factory=lambda: [f32(180.0 * 60 * 60)] * 3)  # deg/min^2
    max_travel: list[float] = field(default_factory=lambda: [f32(-1080.0)] * 3)
    pulse_microseconds: int = 10
    step_invert_mask: int = 0
    dir_invert_mask: int = 0b110
    stepper_idle_lock_time: int = 25  # ms
    status_report_mask: int = 0b11  # MPos and WPos
    junction_deviation: float = f32(0.02)
    arc_tolerance: float = f32(0.002)
    flags: int = 0b10  # BITFLAG_AUTO_START
    homing_dir_mask: int = 0
    homing_feed_rate: float = f32(25.0)
    homing_seek_rate: float = f32(500.0)
    homing_debounce_delay: int = 250
    homing_pulloff: float = f32(1.0)
    startup_lines: list[bytes] = field(default_factory=lambda: [b""] * N_STARTUP_LINE)


_REPORT_INCHES, _AUTO_START, _INVERT_ST_ENABLE, _HARD_LIMIT, _HOMING, _SOFT_LIMIT, _INVERT_LIMIT, _INVERT_PROBE = (
    1 << k for k in range(8))


@dataclass
class _Parser:
    """gcode.h parser_state_t, zeroed by gcode.c gc_init."""

    motion: int = 0  # 0 G0 (MOTION_MODE_SEEK), 1 G1
    laser: int = 0  # 0 LASER_DISABLE, 1 LASER_ENABLE
    motor: int = 0  # 0 MOTOR_DISABLE, 1 MOTOR_ENABLE
    feed_rate: float = 0.0  # deg/min
    tool: int = 0
    x: float = 0.0  # where the parser thinks the table is, deg


@dataclass
class _Line:
    """A line whose execution waits (laser_control.c laser_run -> protocol_buffer_synchronize)."""

    start: float
    number: int
    tool: int
    laser: int | None  # the modal laser state laser_run applies (None in check mode: laser_run returns)
    motor: int
    ldr: bool
    program_flow: int  # 0 running, 1 M0, 2 M2
    sync: bool  # horus-fw: laser_run synchronises; the queue variant does not
    echo: bytes = b""  # a startup line prints itself before its status
    abort_at: float | None = None  # a reset ended the synchronisation at this time


class MockFirmware(MockDevice):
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
    baudrate : int
        The firmware's line speed (115200; 19200 for the Bluetooth build). Transports garble
        the bytes of a host at another rate.
    sync_lines : bool
        True (horus-fw 0.2): every g-code line answers only once all motion has ended. False:
        the variant whose ``laser_run`` does not synchronise (lilscan/horus-fw
        ``laser_control.c``), so a move is answered once queued, as plain GRBL does.
    auto_reset : bool
        The board resets when a host opens the port (an Arduino's DTR line); False for a link
        that does not (Bluetooth, ``stty -hupcl``).
    boot_seconds : float
        Bootloader time after such a reset; bytes sent meanwhile are lost.
    """

    def __init__(self, *, clock: Clock, faults: Faults | None = None, name: str = DEFAULT_NAME,
                 sensor: Callable[[int, TableState], int] = default_sensor, baudrate: int = BAUDRATE,
                 sync_lines: bool = True, auto_reset: bool = True, boot_seconds: float = BOOT_SECONDS) -> None:
        super().__init__(clock=clock, faults=faults, baudrate=baudrate, auto_reset=auto_reset,
                         boot_seconds=boot_seconds)
        self.name = name
        self.sync_lines = bool(sync_lines)
        self.settings = Settings()
        self._sensor = sensor
        self._timer_segments: list[tuple[float, int]] = []  # laser timer: (base time, interrupt count there)
        self._power_on(self.clock.now(), boot=None)  # powered long ago: booted, no hello pending

    def _receive(self, byte: int, now: float) -> None:
        """serial.c ISR(SERIAL_RX): ? ~ ! and ctrl-x are picked off, the rest goes into the ring."""
        if byte in (0x18, ord("?"), ord("~"), ord("!")):
            self._advance(now)  # bytes arrive one after another: a line before them has run
        if byte == 0x18:
            self._reset(now)  # motion_control.c mc_reset
        elif byte == ord("?"):
            self._out.emit(now, self._status_line(now))  # protocol.c protocol_execute_runtime
        elif byte == ord("~"):
            self._cycle_start(now)
        elif byte != ord("!"):  # feed hold: not modelled
            self._enqueue(byte, now, RX_BUFFER_SIZE - 1)

    # ------------------------------------------------------------------ state

    def table_state(self, t: float | None = None) -> TableState:
        """Table and laser state at clock time ``t`` (default now).

        ``t`` may be any time from the last command on (also in the future, e.g. to sample
        motion blur across an exposure); lines still waiting to execute are not anticipated.
        """
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            t = now if t is None else float(t)
            if t < self._history_start:
                raise FirmwareStateError(
                    f"state at t={t:.6f} s is before the retained history (from {self._history_start:.6f} s)")
            steps = self._steps_at(t)
            moving = any(m.start <= t < m.end and m.start_steps != m.end_steps for m in self._moves)
            lasers = frozenset(i + 1 for i in range(4) if self._lasers[i].on_at(t))
            return TableState(time=t, angle_deg=steps * 360.0 / self.steps_per_rev, moving=moving, lasers_on=lasers,
                              motor_enabled=self._motor_at(t))

    @property
    def steps_per_rev(self) -> int:
        """Motor steps per table turn from the ``$100`` setting (3200 by default)."""
        return int(round(360.0 * self.settings.steps_per_deg[0]))

    @property
    def speed(self) -> float:
        """The parser's feed rate, deg/s (0 after a reset: gcode.c gc_init)."""
        return self._gc.feed_rate / 60.0

    @property
    def acceleration(self) -> float:
        """The X acceleration setting ``$120``, deg/s^2."""
        return self.settings.acceleration[0] / 3600.0

    @property
    def state(self) -> str:
        """The GRBL state the status report would show now (``Idle``, ``Run``, ``Alarm``...)."""
        with self._lock:
            now = self.clock.now()
            self._advance(now)
            return self._state_at(now)

    # ------------------------------------------------------------------ boot and reset

    def _power_on(self, t: float, *, boot: float | None) -> None:
        """main.c main: RAM cleared (position 0, lasers off, laser timers zero); EEPROM settings kept.

        ``boot`` None: the board booted long ago (nothing pending); else the hello follows the
        bootloader time and the first initialisation.
        """
        self._rx = deque()
        self._line_buf = bytearray()
        self._comment = False
        self._pending: _Line | None = None
        self._startup: list[bytes] = []
        self._moves: list[TrapezoidMove] = []
        self._waiting_moves: list[tuple[int, float, float]] = []  # M0 hold: (target steps, speed, accel)
        self._steps_base = 0
        self._history_start = t
        self._busy_until = -math.inf  # stepper cycle (moves plus the ISR's idle delay) ends
        self._cycle_from = math.inf  # and began
        self._motor_changes: list[tuple[float, bool]] = [(t, False)]
        self._disable_motor = True
        self._lasers = [LaserSpans() for _ in range(4)]
        self._laser_epoch: list[float | None] = [None] * 4
        self._gc = _Parser()
        self._pl_steps = 0
        self._sys_state = _ALARM if self.settings.flags & _HOMING else _IDLE  # main.c HOMING_INIT_LOCK
        self._auto_start = bool(self.settings.flags & _AUTO_START)
        self._resetting = False
        self._reinit_at: float | None = None
        self._reinit_program_end = False
        if boot is None:
            self._discard_until = -math.inf
            self._main_free = t
            self._laser_init(t)
        else:
            start = t + boot
            self._reinit_at = start + self.idle_delay()  # stepper.c st_reset -> st_go_idle
            self._discard_until = self._reinit_at
            self._main_free = math.inf
            self._timer_segments = []
            self._laser_init(start)
            self._resetting = True

    def _reset(self, t: float) -> None:
        """motion_control.c mc_reset (ctrl-x), then protocol.c protocol_execute_runtime and main.c re-init."""
        if self._resetting:
            return  # EXEC_RESET already set: later resets wait for the re-initialisation
        self._resetting = True
        moving = self._cycle_running(t)
        if moving:  # kill the steppers: the position is frozen where the table is now
            d1 = self.idle_delay(alarm=True)
            self._stop_motion(t)
            if self._disable_motor:
                self._motor(t + d1, self._idle_pin(alarm=True))
            self._busy_until = t + d1
            self._sys_state = _ALARM
            alarm_at = t + d1
            self._out.emit(alarm_at, b"ALARM: Abort during cycle\r\n")
            abort_at = alarm_at + ALARM_DELAY
            if self._pending is not None:  # the synchronising line returns and finishes (report.c: its ok)
                self._pending.abort_at = abort_at
                end = self._line_done(self._pending)
            else:
                end = abort_at
        elif self._pending is not None:
            end = self._line_done(self._pending)
        else:
            end = t
        self._rx.clear()
        self._schedule_reinit(end)

    def _schedule_reinit(self, end: float) -> None:
        self._resetting = True
        self._reinit_at = end + self.idle_delay()  # main.c: st_reset -> st_go_idle delays
        self._discard_until = self._reinit_at
        self._rx.clear()

    def _reinit(self, t: float) -> None:
        """main.c for(;;): parser, lasers, planner and stepper re-initialised; protocol.c hello."""
        start = t - self.idle_delay()
        self._reinit_at = None
        self._resetting = False
        self._discard_until = -math.inf
        self._gc = _Parser()  # gcode.c gc_init: feed rate 0, modes zero
        self._laser_init(start)  # laser_control.c laser_init: pins off (timers kept)
        self._waiting_moves.clear()
        self._disable_motor = True  # stepper.c st_reset
        if self._motor_at(start):
            self._motor(t, self._idle_pin())
        steps = self._steps_at(start)
        self._pl_steps = steps  # planner.c plan_sync_position
        self._gc.x = f32(f32(steps) / self.settings.steps_per_deg[0])  # gcode.c gc_sync_position
        self._auto_start = bool(self.settings.flags & _AUTO_START)
        self._line_buf.clear()
        self._comment = False
        self._out.emit(t, HELLO_TEMPLATE.format(name=self.name).encode("ascii"))
        if self._sys_state == _ALARM:
            self._out.emit(t, b"['$H'|'$X' to unlock]\r\n")  # report.c MESSAGE_ALARM_LOCK
        else:
            self._sys_state = _IDLE
            self._startup = [line for line in self.settings.startup_lines if line]  # system.c execute_startup
        self._main_free = t

    def _laser_init(self, t: float) -> None:
        """laser_control.c laser_init: every laser pin off; timer2 restarts its count (TCNT2 = 0)."""
        for spans in self._lasers:
            spans.switch_off(t)
        count = self._timer_count(t)
        self._timer_segments.append((t, count))
        if len(self._timer_segments) > HISTORY:
            del self._timer_segments[0]

    # ------------------------------------------------------------------ main loop (protocol.c)

    def _next_event_time(self) -> float | None:
        if self._reinit_at is not None and self._pending is None:
            return self._reinit_at
        if self._pending is not None:
            return self._line_done(self._pending)
        if self._resetting:
            return None
        if self._startup:
            return self._main_free
        if self._rx:
            return max(self._main_free, self._rx[0][0])
        return None

    def _advance(self, now: float) -> None:
        """Run the main loop up to ``now``: lines one after another, each as long as it blocks."""
        while self.connected:
            if self._reinit_at is not None and self._pending is None:
                if self._reinit_at > now:
                    break
                self._reinit(self._reinit_at)
                continue
            if self._pending is not None:
                done = self._line_done(self._pending)
                if done > now:
                    break
                self._finish_line(self._pending, done)
                continue
            if self._resetting:
                break
            if self._startup:
                if self._main_free > now:
                    break
                line = self._startup.pop(0)
                self._execute_gcode(line, self._main_free, number=0, echo=line)
                continue
            if not self._rx:
                break
            t = max(self._main_free, self._rx[0][0])
            if t > now:
                break
            _, byte = self._rx.popleft()
            self._main_free = t
            self._take_char(byte, t)
        self._fold_history(now)

    def _take_char(self, c: int, t: float) -> None:
        """protocol.c protocol_main_loop: spaces, control characters, ( comments ) and '/' dropped, upper case."""
        if c in (10, 13):
            line = bytes(self._line_buf)
            self._line_buf.clear()
            self._comment = False
            self._execute_line(line, t)
        elif self._comment:
            if c == ord(")"):
                self._comment = False
        elif c <= 0x20 or c == ord("/"):
            pass
        elif c == ord("("):
            self._comment = True
        elif len(self._line_buf) >= LINE_BUFFER_SIZE - 1:
            self._out.emit(t, status_message(11))  # the character that overflows is dropped too
            self._line_buf.clear()
            self._comment = False
        elif ord("a") <= c <= ord("z"):
            self._line_buf.append(c - 32)
        else:
            self._line_buf.append(c)

    def _execute_line(self, line: bytes, t: float) -> None:
        """protocol.c protocol_execute_line: empty lines get no answer (STATUS_NONE)."""
        if not line:
            return
        self.lines_received += 1
        number = self.lines_received
        if number == self.faults.disconnect:
            self.connected = False
            self._out.clear()
            self._rx.clear()
            return
        if number == self.faults.reset:  # a spontaneous reboot (watchdog, brown-out): no bootloader wait
            self._power_on(t, boot=0.0)
            return
        if line[0] == ord("$"):
            text, code = self._system_line(line, t, number)
            if code is not None:  # None: a $N block answers when it has run
                self._out.reply(t, number, text + status_message(code))
        elif self._sys_state == _ALARM:
            self._out.reply(t, number, status_message(9))
        else:
            self._execute_gcode(line, t, number=number)

    # ------------------------------------------------------------------ g-code (gcode.c gc_execute_line)

    def _execute_gcode(self, line: bytes, t: float, *, number: int, echo: bytes = b"") -> None:
        parsed = self._parse(line)
        if isinstance(parsed, int):
            self._out.reply(t, number, echo + status_message(parsed))
            return
        words, modal_motion, modal_laser, modal_motor, ldr, flow, reset_position, axis_command = parsed
        gc = self._gc
        feed = words.get("F")
        f = feed if feed is not None else f32(gc.feed_rate / 60)  # [3] push the last feed rate (deg/s)
        has_x = "X" in words
        # STEP 4: execute in the firmware's order
        gc.feed_rate = f32(f * 60)  # [3] always copied, deg/min
        gc.tool = words.get("T_int", 0)  # [5]
        if reset_position:  # [19] G50: sys.position, planner and parser zeroed
            self._zero_position(t)
        gc.motion = modal_motion  # [20]
        if axis_command and has_x:
            target = words["X"]
            if self._sys_state != _CHECK:  # motion_control.c mc_line: check mode queues nothing
                rate = self.settings.max_rate[0] if modal_motion == 0 else gc.feed_rate
                self._queue_move(target, rate, t)
            gc.x = target
        gc.laser = modal_laser  # [22]
        check = self._sys_state == _CHECK
        pending = _Line(start=t, number=number, tool=words.get("T_int", 0), laser=None if check else modal_laser,
                        motor=modal_motor, ldr=ldr, program_flow=flow, sync=self.sync_lines and not check, echo=echo)
        self._pending = pending
        self._main_free = math.inf

    def _parse(self, line: bytes):  # noqa: C901 - one function, as gc_execute_line's STEP 2
        """STEP 2 and 3 of gc_execute_line: the words of a line, or the error status code."""
        gc = self._gc
        words: dict[str, float | int] = {}
        value_words: set[str] = set()
        command_words: set[int] = set()
        word_bit: int | None = None  # uninitialised in C until a word sets it
        motion, laser, motor, ldr, flow = gc.motion, gc.laser, gc.motor, False, 0
        reset_position = False
        axis_command = False
        pos = 0
        while pos < len(line):
            letter = line[pos]
            if not ord("A") <= letter <= ord("Z"):
                return 1
            parsed = read_float(line, pos + 1)
            if parsed is None:
                return 2
            value, pos = parsed
            int_value = _uint8(value)
            mantissa = -1 if int_value < 0 else int(math.floor(f32(100 * f32(value - int_value)) + 0.5)) & 0xFF
            if letter == ord("G"):
                if int_value in (0, 1):
                    if axis_command:
                        return 24
                    axis_command = True
                    motion = int_value
                    word_bit = 1  # MODAL_GROUP_G1
                elif int_value == 50:
                    reset_position = True  # leaves word_bit as it was
                else:
                    return 20
                if mantissa > 0:
                    return 23
                if word_bit is not None:
                    if word_bit in command_words:
                        return 21
                    command_words.add(word_bit)
            elif letter == ord("M"):
                if mantissa > 0:
                    return 23
                if int_value in (0, 2):
                    word_bit = 8  # MODAL_GROUP_M4
                    flow = 1 if int_value == 0 else 2
                elif int_value == 17:
                    motor = 1
                elif int_value == 18:
                    motor = 0
                elif int_value == 50:
                    ldr = True
                elif int_value == 70:
                    laser = 0
                elif int_value == 71:
                    laser = 1
                else:
                    return 20
                if word_bit is not None:
                    if word_bit in command_words:
                        return 21
                    command_words.add(word_bit)
            else:
                name = chr(letter)
                if name == "F":
                    word_bit, words["F"] = 0, value
                elif name == "T":
                    word_bit, words["T_int"] = 9, int_value & 0xFF
                elif name == "X":
                    word_bit, words["X"] = 10, value
                else:
                    return 20  # cpu_map.h CPU_MAP_ATMEGA328P_HORUS: no Y or Z axis
                if name in value_words:
                    return 25
                if name in ("F", "T") and value < 0.0:
                    return 4
                value_words.add(name)
        if "X" in words and not axis_command:
            axis_command = True  # [0] axis words imply the current motion mode
        if axis_command and "X" not in words and motion == 0:
            axis_command = False  # [20] G0 without axis words: nothing to do
        if axis_command and motion == 1:
            feed = words.get("F", f32(gc.feed_rate / 60))
            if feed == 0.0:
                return 22
            if "X" not in words:
                axis_command = False
        return words, motion, laser, motor, ldr, flow, reset_position, axis_command

    def _line_done(self, line: _Line) -> float:
        """When the waiting line finishes: after the motion (laser_run) and the motor's idle delay ([23])."""
        if line.abort_at is not None:
            synced = line.abort_at
        elif line.sync or line.program_flow:
            if self._waiting_moves:
                return math.inf  # M0 holds the cycle until '~'
            synced = max(line.start, self._busy_until)
        else:
            synced = line.start
        return synced + (self.idle_delay() if line.motor == 0 else 0.0)

    def _finish_line(self, line: _Line, done: float) -> None:
        """[21] program flow, [22] laser_run -> laser_set, [23] motor, [23] M50 print, then the status."""
        self._pending = None
        synced = done - (self.idle_delay() if line.motor == 0 else 0.0)
        self._gc.motor = line.motor
        if line.program_flow:
            self._auto_start = False  # M0 and M2: no auto cycle start until '~' (or a reset)
        if line.laser is not None:
            self._laser_set(line.tool - 1, line.laser, synced)
        if line.motor == 1:
            self._disable_motor = False  # stepper.c st_disable_on_idle(false), st_wake_up
            self._motor(synced, True)
        else:
            self._disable_motor = True  # st_disable_on_idle(true), st_go_idle
            if not self._cycle_running(synced):
                self._motor(done, self._idle_pin())
        text = b""
        if line.ldr:  # ldr.c print_ldr
            channel = line.tool
            text = f"{int(self._sensor(channel, self._state_snapshot(done)))}\r\n".encode("ascii")
        self._out.reply(done, line.number, line.echo + text + status_message(0))
        self._main_free = done
        if line.program_flow == 2 and not self._resetting:  # M2: mc_reset after the block
            self._schedule_reinit(done)

    def _state_snapshot(self, t: float) -> TableState:
        lasers = frozenset(i + 1 for i in range(4) if self._lasers[i].on_at(t))
        return TableState(time=t, angle_deg=self._steps_at(t) * 360.0 / self.steps_per_rev,
                          moving=self._cycle_running(t), lasers_on=lasers, motor_enabled=self._motor_at(t))

    # ------------------------------------------------------------------ system lines (system.c)

    def _system_line(self, line: bytes, t: float, number: int) -> tuple[bytes, int | None]:  # noqa: C901
        """system.c system_execute_line: ``$`` help, ``$$``, ``$#``, ``$G``, ``$N``, ``$C``, ``$X``, ``$H``, ``$x=v``."""
        s = self.settings
        key = line[1:2]
        if key == b"":
            return _HELP.encode("ascii"), 0
        if key == b"$":
            if len(line) > 2:
                return b"", 3
            if self._sys_state == _CYCLE or self._cycle_running(t):
                return b"", 8
            return self._settings_report(), 0
        if key == b"G":
            if len(line) > 2:
                return b"", 3
            return self._modes_report(), 0
        if key == b"C":
            if len(line) > 2:
                return b"", 3
            if self._sys_state == _CHECK:  # leaving check mode resets the board
                self._sys_state = _IDLE
                self._schedule_reinit(t)
                return b"[Disabled]\r\n", 0
            if self._sys_state != _IDLE or self._cycle_running(t):
                return b"", 8
            self._sys_state = _CHECK
            return b"[Enabled]\r\n", 0
        if key == b"X":
            if len(line) > 2:
                return b"", 3
            if self._sys_state == _ALARM:
                self._sys_state = _IDLE
                return b"[Caution: Unlocked]\r\n", 0
            return b"", 0
        if self._sys_state not in (_IDLE, _ALARM) or self._cycle_running(t):
            return b"", 8
        if key == b"#":
            if len(line) > 2:
                return b"", 3
            return self._parameters_report(), 0
        if key == b"H":
            return b"", 5  # homing disabled ($22=0)
        if key == b"I":
            return b"", 3  # not modelled: the 0.2 build string is not in the sources read
        store_line = False
        pos = 1
        if key == b"N":
            if len(line) == 2:
                text = b"".join(b"$N%d=" % n + s.startup_lines[n] + b"\r\n" for n in range(N_STARTUP_LINE))
                return text, 0
            if self._sys_state != _IDLE:
                return b"", 8
            store_line, pos = True, 2
        parsed = read_float(line, pos)
        if parsed is None:
            return b"", 2
        parameter, pos = parsed
        if pos >= len(line) or line[pos] != ord("="):
            return b"", 3
        pos += 1
        if store_line:  # the block runs through the parser (so it executes); its status is the $N line's
            block = line[pos:]
            parsed_block = self._parse(block)
            if isinstance(parsed_block, int):
                return b"", parsed_block
            index = _uint8(parameter)
            if 0 <= index < N_STARTUP_LINE:
                s.startup_lines[index] = block
            self._execute_gcode(block, t, number=number)
            return b"", None
        parsed = read_float(line, pos)
        if parsed is None:
            return b"", 2
        value, pos = parsed
        if pos != len(line):
            return b"", 3
        return b"", self._store_setting(_uint8(parameter), value)

    def _store_setting(self, parameter: int, value: float) -> int:
        """settings.c settings_store_global_setting."""
        s = self.settings
        if value < 0.0:
            return 4
        if parameter >= 100:
            p, index = parameter - 100, 0
            while index < 4:
                if p < 3:
                    if index == 0:
                        s.steps_per_deg[p] = value
                    elif index == 1:
                        s.max_rate[p] = f32(value * 60)
                    elif index == 2:
                        s.acceleration[p] = f32(f32(value * 60) * 60)
                    else:
                        s.max_travel[p] = -value
                    return 0
                index += 1
                if p < 10 or index == 4:
                    return 3
                p -= 10
            return 3
        integer = _uint8(value)
        if parameter == 0:
            if integer < 3:
                return 6
            s.pulse_microseconds = integer
        elif parameter == 1:
            s.stepper_idle_lock_time = integer
        elif parameter == 2:
            s.step_invert_mask = integer
        elif parameter == 3:
            s.dir_invert_mask = integer
        elif parameter in (4, 5, 6, 13, 14):
            bit = {4: _INVERT_ST_ENABLE, 5: _INVERT_LIMIT, 6: _INVERT_PROBE, 13: _REPORT_INCHES, 14: _AUTO_START}
            s.flags = (s.flags | bit[parameter]) if integer else (s.flags & ~bit[parameter])
        elif parameter in (10, 11):
            if parameter == 10:
                s.status_report_mask = integer  # no break in the C switch: $10 sets $11 too
            s.junction_deviation = value
        elif parameter == 12:
            s.arc_tolerance = value
        elif parameter == 20:
            if integer:
                if not s.flags & _HOMING:
                    return 10
                s.flags |= _SOFT_LIMIT
            else:
                s.flags &= ~_SOFT_LIMIT
        elif parameter == 22:
            s.flags = (s.flags | _HOMING) if integer else (s.flags & ~(_HOMING | _SOFT_LIMIT))
        elif parameter == 23:
            s.homing_dir_mask = integer
        elif parameter == 24:
            s.homing_feed_rate = value
        elif parameter == 25:
            s.homing_seek_rate = value
        elif parameter == 26:
            s.homing_debounce_delay = integer
        elif parameter == 27:
            s.homing_pulloff = value
        else:
            return 3
        return 0

    # ------------------------------------------------------------------ reports (report.c)

    def _status_line(self, t: float) -> bytes:
        """report.c report_realtime_status with ``$10``: MPos, WPos, Buf, RX."""
        if self._resetting:
            return b""  # EXEC_RESET is handled before the status report: the query is lost
        s = self.settings
        text = "<" + self._state_at(t)
        steps = [self._steps_at(t), 0, 0]
        position = [f32(f32(steps[i]) / s.steps_per_deg[i]) for i in range(3)]
        if s.status_report_mask & 1:
            text += ",MPos:" + ",".join(print_float(p, 3) for p in position)
        if s.status_report_mask & 2:
            text += ",WPos:" + ",".join(print_float(p, 3) for p in position)  # G54 and G92 offsets are zero
        if s.status_report_mask & 4:
            text += f",Buf:{sum(1 for m in self._moves if m.end > t) + len(self._waiting_moves)}"
        if s.status_report_mask & 8:
            text += f",RX:{len(self._rx)}"
        return (text + ">\r\n").encode("ascii")

    def _settings_report(self) -> bytes:
        """report.c report_grbl_settings (the homing lines are commented out in horus-fw)."""
        s = self.settings

        def bits(n: int) -> str:
            return format(n & 0xFF, "08b")

        text = (f"$0={s.pulse_microseconds} (step pulse, usec)\r\n"
                f"$1={s.stepper_idle_lock_time} (step idle delay, msec)\r\n"
                f"$2={s.step_invert_mask} (step port invert mask:{bits(s.step_invert_mask)})\r\n"
                f"$3={s.dir_invert_mask} (dir port invert mask:{bits(s.dir_invert_mask)})\r\n"
                f"$4={int(bool(s.flags & _INVERT_ST_ENABLE))} (step enable invert, bool)\r\n"
                f"$5={int(bool(s.flags & _INVERT_LIMIT))} (limit pins invert, bool)\r\n"
                f"$6={int(bool(s.flags & _INVERT_PROBE))} (probe pin invert, bool)\r\n"
                f"$10={s.status_report_mask} (status report mask:{bits(s.status_report_mask)})\r\n"
                f"$11={print_float(s.junction_deviation, 3)} (junction deviation, deg)\r\n"
                f"$12={print_float(s.arc_tolerance, 3)} (arc tolerance, deg)\r\n"
                f"$13={int(bool(s.flags & _REPORT_INCHES))} (report inches, bool)\r\n"
                f"$14={int(bool(s.flags & _AUTO_START))} (auto start, bool)\r\n"
                f"$20={int(bool(s.flags & _SOFT_LIMIT))} (soft limits, bool)\r\n"
                f"$21={int(bool(s.flags & _HARD_LIMIT))} (hard limits, bool)\r\n"
                f"$22={int(bool(s.flags & _HOMING))} (homing pull-off, mm)\r\n")
        names = (", step/deg", " max rate, deg/sec", " accel, deg/sec^2", " max travel, deg")
        for k, name in enumerate(names):
            for axis in range(3):
                value = (s.steps_per_deg[axis], f32(s.max_rate[axis] / 60), f32(s.acceleration[axis] / 3600),
                         -s.max_travel[axis])[k]
                text += f"${100 + 10 * k + axis}={print_float(value, 3)} ({'xyz'[axis]}{name})\r\n"
        return text.encode("ascii")

    def _modes_report(self) -> bytes:
        """report.c report_gcode_modes: motion, G54, tool, feed rate in deg/min with 0 decimals."""
        gc = self._gc
        return f"[G{gc.motion} G54 T{gc.tool} F{print_float(gc.feed_rate, 0)}]\r\n".encode("ascii")

    def _parameters_report(self) -> bytes:
        """report.c report_ngc_parameters: G54..G59, G28, G30 (all zero), G92, TLO, PRB."""
        zero = ",".join([print_float(0.0, 3)] * 3)
        names = [str(54 + k) for k in range(6)] + ["28", "30"]
        text = "".join(f"[G{n}:{zero}]\r\n" for n in names)
        text += f"[G92:{zero}]\r\n[TLO:{print_float(0.0, 3)}]\r\n[PRB:{zero}]\r\n"
        return text.encode("ascii")

    # ------------------------------------------------------------------ motion (planner.c, stepper.c)

    def idle_delay(self, *, alarm: bool = False) -> float:
        """stepper.c st_go_idle: delay_ms($1) unless $1 is 255 (always with an alarm pending)."""
        lock = self.settings.stepper_idle_lock_time
        return lock / 1000.0 if (lock != 0xFF or alarm) else 0.0

    def _idle_pin(self, *, alarm: bool = False) -> bool:
        """The driver enable pin st_go_idle leaves (with disable_motor): off unless $1 is 255."""
        return not (self.settings.stepper_idle_lock_time != 0xFF or alarm)

    def _queue_move(self, target_deg: float, rate: float, t: float) -> None:
        """planner.c plan_buffer_line: whole steps, rate limited to $110, at least MINIMUM_FEED_RATE."""
        s = self.settings
        target = f32(target_deg * s.steps_per_deg[0])
        target_steps = int(math.floor(target + 0.5)) if target >= 0 else -int(math.floor(-target + 0.5))
        rate = min(max(rate, MINIMUM_FEED_RATE), s.max_rate[0])
        speed, accel = rate / 60.0, s.acceleration[0] / 3600.0
        if not self._auto_start:
            self._waiting_moves.append((target_steps, speed, accel))  # M0: waits for '~'
            self._pl_steps = target_steps
            self._sys_state = _QUEUED if self._sys_state == _IDLE else self._sys_state
            return
        self._start_move(target_steps, speed, accel, t)

    def _start_move(self, target_steps: int, speed: float, accel: float, t: float) -> None:
        start_steps = self._pl_steps
        self._pl_steps = target_steps
        start = max(t, self._moves[-1].end if self._moves else -math.inf)
        if start >= self._busy_until:
            self._cycle_from = start  # a new cycle (else the planner still had blocks: it goes on)
        self._motor_changes = [c for c in self._motor_changes if c[0] <= start]  # the idle-off did not happen
        if target_steps != start_steps:
            self.moves_received += 1
            move = TrapezoidMove(start=start, start_steps=start_steps, end_steps=target_steps,
                                 steps_per_deg=self.settings.steps_per_deg[0], speed=speed, acceleration=accel,
                                 stuck=self.moves_received == self.faults.stuck)
            self._moves.append(move)
            end = move.end
        else:
            end = start  # a zero-length block is dropped, but mc_line set STATE_QUEUED: a cycle still runs
        self._motor(start, True)  # stepper.c st_wake_up at the cycle start
        self._busy_until = end + self.idle_delay()  # the ISR's st_go_idle, then EXEC_CYCLE_STOP
        if self._disable_motor and math.isfinite(self._busy_until):
            self._motor(self._busy_until, self._idle_pin())

    def _cycle_start(self, t: float) -> None:
        """protocol.c EXEC_CYCLE_START ('~'): a queued (M0-held) cycle starts."""
        if self._sys_state == _QUEUED:
            self._sys_state = _IDLE
        if self._waiting_moves:
            waiting, self._waiting_moves = self._waiting_moves, []
            self._pl_steps = self._moves[-1].end_steps if self._moves else self._steps_base
            for target, speed, accel in waiting:
                self._start_move(target, speed, accel, t)
        self._auto_start = bool(self.settings.flags & _AUTO_START)

    def _zero_position(self, t: float) -> None:
        """gcode.c G50: sys.position cleared, plan_reset, positions synced."""
        self._stop_motion(t)
        self._moves = []
        self._steps_base = 0
        self._history_start = t
        self._pl_steps = 0
        self._gc.x = 0.0

    def _stop_motion(self, t: float) -> None:
        kept = [m for m in self._moves if m.end <= t]
        running = [m for m in self._moves if m.start <= t < m.end]
        kept += [m.stopped_at(t) for m in running]
        self._moves = kept
        self._pl_steps = self._steps_at(t)
        self._waiting_moves.clear()

    def _cycle_running(self, t: float) -> bool:
        return self._cycle_from <= t < self._busy_until

    def _state_at(self, t: float) -> str:
        if self._sys_state in (_ALARM, _CHECK):
            return self._sys_state
        if self._cycle_running(t):
            return _CYCLE
        if self._waiting_moves:
            return _QUEUED
        return _IDLE

    def _steps_at(self, t: float) -> int:
        steps = self._steps_base
        for move in self._moves:
            if t < move.start:
                break
            steps = move.steps_at(t)
        return steps

    def _motor(self, t: float, enabled: bool) -> None:
        self._motor_changes.append((t, enabled))
        self._motor_changes.sort(key=lambda change: change[0])
        if len(self._motor_changes) > HISTORY:
            del self._motor_changes[0]

    def _motor_at(self, t: float) -> bool:
        state = False
        for when, enabled in self._motor_changes:
            if when > t:
                break
            state = enabled
        return state

    def _fold_history(self, now: float) -> None:
        while len(self._moves) > HISTORY and self._moves[0].end <= now:
            done = self._moves.pop(0)
            self._steps_base = done.end_steps
            self._history_start = done.end

    # ------------------------------------------------------------------ lasers (laser_control.c)

    def _laser_set(self, index: int, value: int, t: float) -> None:
        """laser_control.c laser_set: ids 0..3 (``T1``..``T4``); others do nothing."""
        if not 0 <= index < 4:
            return
        epoch = self._laser_epoch[index]
        if value == 1:
            if epoch is None or t >= self._laser_auto_off(epoch):
                epoch = self._laser_epoch[index] = t  # laser[id] = 1: the timer counts from here
            self._lasers[index].switch_on(t, until=self._laser_auto_off(epoch))
        else:
            self._lasers[index].switch_off(t)
            self._laser_epoch[index] = None  # laser[id] = 0, laser_timer[id] = 0

    def _timer_count(self, t: float) -> int:
        """Timer2 interrupts counted (mod 256) at ``t``."""
        if not self._timer_segments:
            return 0
        base, count = self._timer_segments[-1]
        for seg_base, seg_count in reversed(self._timer_segments):
            if seg_base <= t:
                base, count = seg_base, seg_count
                break
        return (count + int(math.floor((t - base) / TIMER2_INTERRUPT))) % 256

    def _laser_auto_off(self, epoch: float) -> float:
        """Time of the 255th counted second after ``epoch`` (ISR(TIMER2_COMPA_vect))."""
        remaining = LASER_SECONDS
        segments = self._timer_segments or [(epoch, 0)]
        for k, (base, count) in enumerate(segments):
            end = segments[k + 1][0] if k + 1 < len(segments) else math.inf
            if end <= epoch:
                continue
            first = (256 - count) % 256 or 256  # interrupts after base until the counter wraps
            period = 256 * TIMER2_INTERRUPT
            tick = base + first * TIMER2_INTERRUPT
            if tick <= epoch:
                tick += math.floor((epoch - tick) / period + 1) * period
            while tick < end:
                remaining -= 1
                if remaining == 0:
                    return tick
                if math.isinf(end):
                    return tick + remaining * period
                tick += period
        return math.inf
