"""The mock horus-fw 0.2 firmware, bytes in and bytes out, on a virtual clock.

Each test is a byte-exact transcript of one rule, written from the firmware's source (the
comment names the file and function): bqlabs/horus-fw ``gcode.c`` ``settings.c``
``motion_control.c`` ``main.c``; protocol.c, report.c, laser_control.c, serial.c, system.c,
stepper.c, planner.c, print.c, nuts_bolts.c from the horus-fw copies the search index holds
(LibreScanner/horus-fw ``Marlin/``, grbl/grbl@168d27fc). Timings: ``$1`` = 25 ms is the idle
delay ``stepper.c st_go_idle`` waits (once in the stepper ISR when a move ends, once in
``gc_execute_line`` [23] while the motor's modal state is M18 - as it is after every reset).
"""

from __future__ import annotations

import math

import pytest

from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.errors import SimulatorError
from lasersurf.simulators.firmware import (
    STEPS_PER_REV,
    Faults,
    FaultSpecError,
    FirmwareStateError,
    MockFirmware,
    trapezoid_distance,
    trapezoid_time,
)

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"  # report.c report_init_message
OK = b"ok\r\n"
LOCK = 0.025  # defaults.h DEFAULT_STEPPER_IDLE_LOCK_TIME 25 ms
STEP = 360.0 / STEPS_PER_REV
SECOND = 256 * 244 * 256 / 16e6  # laser_control.c: timer2 16 MHz/256/244, a "second" every 256 interrupts


def board(**options: object) -> MockFirmware:
    """A board powered long ago (no hello pending), as main.c leaves it: feed 0, M18 modal, M70 modal."""
    return MockFirmware(clock=VirtualClock(), **options)  # type: ignore[arg-type]


def tx(fw: MockFirmware, data: bytes, after: float = 0.0) -> bytes:
    """Send ``data`` now, let ``after`` seconds pass, return what the board sent meanwhile."""
    fw.write(data)
    fw.clock.advance(after)
    return fw.read()


def status(state: str, x: str = "0.000", *, work: bool = True) -> bytes:
    """report.c report_realtime_status with $10=3: MPos and WPos of the three axes, 3 decimals."""
    text = f"<{state},MPos:{x},0.000,0.000" + (f",WPos:{x},0.000,0.000" if work else "") + ">\r\n"
    return text.encode()


# ---------------------------------------------------------------- protocol.c: lines


def test_empty_line_gets_no_reply_so_cr_lf_gets_one() -> None:
    # protocol.c protocol_execute_line: line[0] == 0 -> report_status_message(STATUS_NONE), which prints nothing
    fw = board()
    assert tx(fw, b"\n", 1) == b""
    assert tx(fw, b"\r\n", 1) == b""
    assert tx(fw, b"M17\r\n", 1) == OK  # one reply for a \r\n host (Horus sends \r\n)
    assert tx(fw, b"M17\r", 1) == OK and tx(fw, b"M17\n", 1) == OK


def test_spaces_comments_block_delete_and_lower_case_are_filtered() -> None:
    # protocol.c protocol_main_loop: c <= ' ' dropped, '/' ignored, '(' to ')' dropped, a-z upper-cased
    fw = board()
    assert tx(fw, b"m71 t/1 (laser one)\n", 1) == OK
    assert fw.table_state().lasers_on == {1}
    assert tx(fw, b"(only a comment)\n", 1) == b""  # an empty line after filtering: no reply


def test_line_overflow_reports_at_once_and_the_rest_is_a_new_line() -> None:
    # protocol.c protocol_main_loop: at char_counter >= LINE_BUFFER_SIZE-1 (79) the next character gives
    # STATUS_OVERFLOW and resets the buffer; that character is dropped, the rest of the line is a new line
    fw = board()
    line = b"G1X" + b"1" * 90 + b"\n"  # 79 kept, the 80th dropped, 13 '1's remain: "1111111111111"
    assert tx(fw, line, 1) == b"error: Line overflow\r\nerror: Expected command letter\r\n"


def test_rx_ring_keeps_127_bytes_while_a_line_blocks() -> None:
    # serial.c ISR(SERIAL_RX): a byte is stored unless next_head == tail (RX_BUFFER_SIZE 128 -> 127 bytes);
    # the main loop reads nothing while G1X360 waits for its motion (laser_run -> protocol_buffer_synchronize)
    fw = board()
    tx(fw, b"G1F180\n", 1)
    tx(fw, b"G1X360\n")
    fw.write(b"M17\n" * 40)  # 160 bytes: 31 lines and "M17" fit, the rest is lost
    fw.clock.advance(10)
    assert fw.read() == OK * 32  # the move's ok, then 31 M17s
    assert fw.rx_overflows == 33
    assert tx(fw, b"\n", 1) == OK  # the kept "M17" ends with this newline


# ---------------------------------------------------------------- gcode.c: parsing and errors


@pytest.mark.parametrize(("sent", "reply"), [
    # gcode.c gc_execute_line STEP 2 (word import) and report.c report_status_message texts
    (b"G2\n", b"error: Unsupported command\r\n"),  # G: only 0, 1, 50
    (b"M3\n", b"error: Unsupported command\r\n"),  # M: only 0, 2, 17, 18, 50, 70, 71
    (b"G1Y5\n", b"error: Unsupported command\r\n"),  # cpu_map.h CPU_MAP_ATMEGA328P_HORUS: no Y_STEP_BIT
    (b"N10M17\n", b"error: Unsupported command\r\n"),  # N is not among F, T, X
    (b"G1X\n", b"error: Bad number format\r\n"),  # nuts_bolts.c read_float: no digit
    (b"1\n", b"error: Expected command letter\r\n"),
    (b"G1X1X2\n", b"error: Invalid gcode ID:25\r\n"),  # STATUS_GCODE_WORD_REPEATED
    (b"G1.5X1\n", b"error: Invalid gcode ID:23\r\n"),  # mantissa > 0: STATUS_GCODE_COMMAND_VALUE_NOT_INTEGER
    (b"M17.5\n", b"error: Invalid gcode ID:23\r\n"),
    (b"G0G1X1\n", b"error: Invalid gcode ID:24\r\n"),  # axis_command already set: AXIS_COMMAND_CONFLICT
    (b"M0M2\n", b"error: Modal group violation\r\n"),  # both MODAL_GROUP_M4
    (b"G1F-1\n", b"error: Value < 0\r\n"),  # negative F, N, P, T, S
    (b"M71T-1\n", b"error: Value < 0\r\n"),
    (b"G1F0\n", b"error: Undefined feed rate\r\n"),  # [20] G1 with feed 0
])
def test_bad_lines_are_refused_with_the_firmware_text(sent: bytes, reply: bytes) -> None:
    fw = board()
    assert tx(fw, sent, 1) == reply
    assert fw.table_state().lasers_on == frozenset() and fw.table_state().angle_deg == 0.0


def test_word_bit_of_the_previous_word_decides_modal_violations() -> None:
    # gcode.c: M17/M18 set no word_bit, so the check uses the last one set (here WORD_X = 10): the first
    # M sets bit 10 of command_words, the second finds it set
    fw = board()
    assert tx(fw, b"G1F90X10M17M18\n", 1) == b"error: Modal group violation\r\n"
    assert fw.table_state().angle_deg == 0.0


def test_feed_rate_is_zero_after_a_reset() -> None:
    # gcode.c gc_init: memset(&gc_state, 0): G1 without F is refused until a G1F (or F) line
    fw = board()
    assert tx(fw, b"G1X10\n", 1) == b"error: Undefined feed rate\r\n"
    assert tx(fw, b"G1F90\n", 1) == OK
    assert tx(fw, b"G1X10\n", 1) == OK
    tx(fw, b"\x18", 1)  # motion_control.c mc_reset; main.c re-init calls gc_init again
    assert tx(fw, b"G1X20\n", 1) == b"error: Undefined feed rate\r\n"


def test_an_axis_word_alone_moves_in_the_modal_motion_mode_g0_after_a_reset() -> None:
    # gcode.c [0]: axis words imply the current motion mode; gc_init leaves MOTION_MODE_SEEK (G0), which
    # needs no feed rate and moves at the maximum rate ($110 = 180 deg/s: planner.c plan_buffer_line)
    fw = board()
    assert tx(fw, b"X90\n") == b""
    duration = trapezoid_time(90, 180, 180)
    fw.clock.advance(duration + 2 * LOCK - 1e-6)
    assert fw.read() == b""
    assert tx(fw, b"", 2e-6) == OK
    assert fw.table_state().angle_deg == 90.0


# ---------------------------------------------------------------- laser_control.c laser_run: every line waits


def test_every_line_answers_only_after_all_motion_has_ended() -> None:
    # gcode.c [22] calls laser_run for every line; laser_run calls protocol_buffer_synchronize, which returns
    # once the stepper ISR ended the cycle (st_go_idle delay, then EXEC_CYCLE_STOP); then [23] st_go_idle
    # delays again (M18 modal) before the ok
    fw = board()
    assert tx(fw, b"G1F180\n", 1) == OK
    t0 = fw.clock.now()
    assert tx(fw, b"G1X90\n", 0.5) == b""
    # real-time ? is answered while the line waits: 0.5 s into the ramp, 0.5 * 180 * 0.5^2 = 22.5 deg = 200 steps
    assert tx(fw, b"?") == status("Run", "22.500")
    end = t0 + trapezoid_time(90, 180, 180)
    fw.clock.advance(end + 2 * LOCK - 1e-6 - fw.clock.now())
    assert fw.read() == b""
    fw.clock.advance(2e-6)
    assert fw.read() == OK
    assert tx(fw, b"?") == status("Idle", "90.000")


def test_with_the_motor_on_one_idle_delay_less() -> None:
    # gcode.c [23]: MOTOR_ENABLE -> st_wake_up (no delay); the ISR's st_go_idle at the move's end still waits
    fw = board()
    tx(fw, b"M17\n", 1)
    tx(fw, b"G1F180\n", 1)
    t0 = fw.clock.now()
    fw.write(b"G1X90\n")
    fw.clock.advance(t0 + trapezoid_time(90, 180, 180) + LOCK + 1e-6 - fw.clock.now())
    assert fw.read() == OK


def test_a_360_deg_move_at_30_deg_per_s_answers_after_12_s() -> None:
    # the target: ok after the move's duration (1 s ramps of 5 deg at 180 deg/s^2, 350 deg at 30 deg/s)
    fw = board()
    tx(fw, b"G1F30\n", 1)
    t0 = fw.clock.now()
    fw.write(b"G1X360\n")
    duration = trapezoid_time(360, 30, 180)
    assert duration == pytest.approx(2 * 30 / 180 + (360 - 30 * 30 / 180) / 30)
    fw.clock.advance(t0 + duration + 2 * LOCK - 1e-6 - fw.clock.now())
    assert fw.read() == b"" and fw.table_state().angle_deg == 360.0
    fw.clock.advance(2e-6)
    assert fw.read() == OK


def test_feed_above_the_maximum_rate_moves_at_the_maximum_rate() -> None:
    # planner.c plan_buffer_line: feed_rate = min(feed_rate, settings.max_rate) ($110 = 180 deg/s)
    fw = board()
    tx(fw, b"G1F360\n", 1)
    t0 = fw.clock.now()
    fw.write(b"G1X360\n")
    fw.clock.advance(t0 + trapezoid_time(360, 180, 180) + 2 * LOCK + 1e-6 - fw.clock.now())
    assert fw.read() == OK


def test_zero_length_move_still_runs_a_cycle() -> None:
    # motion_control.c mc_line sets STATE_QUEUED even when plan_buffer_line dropped the zero-length block,
    # so the sync waits for the ISR to find no segment (st_go_idle delay) before the ok
    fw = board()
    tx(fw, b"G1F90\n", 1)
    assert tx(fw, b"G1X0.01\n", 2 * LOCK - 1e-6) == b""  # 0.01 deg rounds to 0 steps
    assert tx(fw, b"", 2e-6) == OK
    assert tx(fw, b"?") == status("Idle")


def test_t_word_reapplies_the_modal_laser_state() -> None:
    # gcode.c [22]: laser_run(gc_block.values.t, gc_block.modal.laser) for every line, and modal.laser is
    # copied from the last M70/M71: M71T2 then M50T1 switches laser 1 on too; M70T1 then M50T2 switches 2 off
    fw = board()
    assert tx(fw, b"M71T2\n", 1) == OK
    assert tx(fw, b"M50T1\n", 1) == b"543\r\nok\r\n"  # the reading is taken after laser_run: 60+240*2+3*1
    assert fw.table_state().lasers_on == {1, 2}
    assert tx(fw, b"M70T1\n", 1) == OK
    assert tx(fw, b"M50T2\n", 1) == b"66\r\nok\r\n"
    assert fw.table_state().lasers_on == frozenset()
    assert tx(fw, b"M71T1\n", 1) == OK
    assert tx(fw, b"G1F90\n", 1) == OK and fw.table_state().lasers_on == {1}  # no T word: nothing changes


def test_lasers_one_to_four_only() -> None:
    # laser_control.c laser_set(id - 1): ids 0..3; T0 and T5 set no bit
    fw = board()
    assert tx(fw, b"M71T5\nM71T0\nM71\n", 1) == OK * 3
    assert fw.table_state().lasers_on == frozenset()


def test_light_sensor_prints_its_reading_before_ok() -> None:
    # ldr.c print_ldr: itoa(ldr_read(tool)) + "\r\n", after [22] and [23]
    fw = MockFirmware(clock=VirtualClock(), sensor=lambda channel, state: channel * 100 + len(state.lasers_on))
    assert tx(fw, b"M71T3\nM50T2\n", 1) == OK + b"202\r\nok\r\n"  # T2 re-applied M71: lasers 2 and 3 on
    assert tx(fw, b"M50\n", 1) == b"2\r\nok\r\n"  # no T word: channel 0, no laser touched


def test_lasers_switch_off_at_their_255th_second() -> None:
    # laser_control.c ISR(TIMER2_COMPA_vect): laser_timer[i] counts "seconds" (256 timer2 interrupts) while
    # laser[i] is set, and at 255 calls laser_set(i, DISABLE); a second M71 does not reset the count
    fw = board()  # timer2 started at t = 0 (laser_init)
    fw.clock.advance(10.0)
    tx(fw, b"M71T1\n", 90.0)
    tx(fw, b"M71T1\n", 1.0)  # laser 1 again at t = 100: the count goes on
    first_tick = 11 * SECOND  # the first whole "second" after t = 10
    off = first_tick + 254 * SECOND  # 264.847 s
    assert fw.table_state(off - 1e-6).lasers_on == {1}
    assert fw.table_state(off + 1e-6).lasers_on == frozenset()
    fw.clock.advance(off + 1 - fw.clock.now())
    assert tx(fw, b"M71T1\n", 1) == OK  # the timer was cleared by the switch-off: a fresh 255 s
    assert fw.table_state(fw.clock.now() + 250).lasers_on == {1}


def test_a_laser_switched_off_and_on_starts_a_fresh_count() -> None:
    # laser_set(DISABLE) clears laser_timer[id]
    fw = board()
    tx(fw, b"M71T2\n", 100)
    tx(fw, b"M70T2\nM71T2\n", 1)
    assert fw.table_state(300.0).lasers_on == {2}


def test_a_reset_switches_the_pins_off_but_not_the_laser_timer() -> None:
    # main.c re-init calls laser_init (all laser pins off, TCNT2 = 0) but laser[] and laser_timer[] keep
    # their values: a laser switched on again after a reset goes off when its old count reaches 255
    fw = board()
    fw.clock.advance(10.0)
    tx(fw, b"M71T1\n", 90.0)  # on at t = 10
    tx(fw, b"\x18", 1.0)  # reset at t = 100: pin off
    assert fw.table_state().lasers_on == frozenset()
    tx(fw, b"M71T1\n", 1.0)  # on again at t = 101
    # ticks 11..100 came before the reset (90); TCNT2 restarted at 100 + LOCK... with the interrupt count
    # kept, so the next "second" is 242 interrupts after it: 165 more ticks
    interrupt = 244 * 256 / 16e6
    base = 100.0  # laser_init runs as the reset is handled, before st_reset's idle delay
    count = math.floor(base / interrupt) % 256
    tick = base + (256 - count) * interrupt
    off = tick + 164 * SECOND
    assert fw.table_state(off - 1e-3).lasers_on == {1}
    assert fw.table_state(off + 1e-3).lasers_on == frozenset()
    assert off < 10 + 255  # not 255 s after the second switch-on


# ---------------------------------------------------------------- G50, positions, status (report.c)


def test_g50_zeroes_the_position() -> None:
    # gcode.c [19] NON_MODAL_RESET_POSITION: clear sys.position, plan_reset, sync parser and planner
    fw = board()
    tx(fw, b"G1F180\nG1X45\n", 5)
    assert tx(fw, b"?") == status("Idle", "45.000")
    assert tx(fw, b"G50\n", 1) == OK
    assert tx(fw, b"?") == status("Idle")
    assert fw.table_state().angle_deg == 0.0


def test_status_prints_whole_steps_with_printfloat() -> None:
    # planner.c: target_steps = lround(target * steps_per_deg) (0.1125 * 8.888889 -> 1 step);
    # report.c: sys.position / steps_per_deg; print.c printFloat(n, 3): n*100*10 + 0.5, truncated ->
    # 1 / 8.888889f = 0.11249999f, *100 = 11.25f, *10 = 112.5, +0.5 -> "0.113"
    fw = board()
    tx(fw, b"G1F90\nG1X0.1125\n", 1)
    assert tx(fw, b"?") == status("Idle", "0.113")
    tx(fw, b"G1X-0.1\n", 1)  # -0.8889 steps -> lround -> -1
    assert tx(fw, b"?") == status("Idle", "-0.113")
    assert fw.table_state().angle_deg == pytest.approx(-STEP)


def test_status_report_mask_and_its_fall_through_into_junction_deviation() -> None:
    # settings.c settings_store_global_setting: case 10 has no break, so $10 also sets $11
    fw = board()
    assert tx(fw, b"$10=1\n", 1) == OK
    assert tx(fw, b"?") == status("Idle", work=False)
    settings = tx(fw, b"$$\n", 1)
    assert b"$10=1 (status report mask:00000001)\r\n$11=1.000 (junction deviation, deg)\r\n" in settings
    assert tx(fw, b"$10=15\n", 1) == OK
    assert tx(fw, b"?") == b"<Idle,MPos:0.000,0.000,0.000,WPos:0.000,0.000,0.000,Buf:0,RX:0>\r\n"


def test_settings_report() -> None:
    # report.c report_grbl_settings with defaults.h DEFAULTS_HORUS (the homing lines are commented out,
    # so $22 is followed by the pull-off text); axis values printed with printFloat(., 3)
    fw = board()
    expected = (
        b"$0=10 (step pulse, usec)\r\n$1=25 (step idle delay, msec)\r\n"
        b"$2=0 (step port invert mask:00000000)\r\n$3=6 (dir port invert mask:00000110)\r\n"
        b"$4=0 (step enable invert, bool)\r\n$5=0 (limit pins invert, bool)\r\n$6=0 (probe pin invert, bool)\r\n"
        b"$10=3 (status report mask:00000011)\r\n$11=0.020 (junction deviation, deg)\r\n"
        b"$12=0.002 (arc tolerance, deg)\r\n$13=0 (report inches, bool)\r\n$14=1 (auto start, bool)\r\n"
        b"$20=0 (soft limits, bool)\r\n$21=0 (hard limits, bool)\r\n$22=0 (homing pull-off, mm)\r\n"
        b"$100=8.889 (x, step/deg)\r\n$101=8.889 (y, step/deg)\r\n$102=8.889 (z, step/deg)\r\n"
        b"$110=180.000 (x max rate, deg/sec)\r\n$111=180.000 (y max rate, deg/sec)\r\n"
        b"$112=180.000 (z max rate, deg/sec)\r\n"
        b"$120=180.000 (x accel, deg/sec^2)\r\n$121=180.000 (y accel, deg/sec^2)\r\n"
        b"$122=180.000 (z accel, deg/sec^2)\r\n"
        b"$130=1080.000 (x max travel, deg)\r\n$131=1080.000 (y max travel, deg)\r\n"
        b"$132=1080.000 (z max travel, deg)\r\nok\r\n"
    )
    assert tx(fw, b"$$\n", 1) == expected


@pytest.mark.parametrize(("sent", "reply"), [
    # system.c system_execute_line -> settings.c settings_store_global_setting
    (b"$120=360\n", OK),
    (b"$5=1\n", OK),  # limit pins invert: a valid setting
    (b"$21=1\n", b"error: Invalid statement\r\n"),  # hard limits: commented out of the switch
    (b"$103=1\n", b"error: Invalid statement\r\n"),  # only 3 axes
    (b"$120=-5\n", b"error: Value < 0\r\n"),
    (b"$120=x\n", b"error: Bad number format\r\n"),
    (b"$abc\n", b"error: Bad number format\r\n"),  # read_float of the parameter fails at 'A'
    (b"$120\n", b"error: Invalid statement\r\n"),  # no '='
    (b"$120=5x\n", b"error: Invalid statement\r\n"),  # trailing characters
    (b"$0=2\n", b"error: Value < 3 usec\r\n"),
    (b"$20=1\n", b"error: Homing not enabled\r\n"),
    (b"$H\n", b"error: Setting disabled\r\n"),  # homing disabled ($22=0)
    (b"$$5\n", b"error: Invalid statement\r\n"),
    (b"$X\n", OK),  # not in alarm: no effect
])
def test_system_lines(sent: bytes, reply: bytes) -> None:
    assert tx(board(), sent, 1) == reply


def test_acceleration_setting_shapes_the_next_move() -> None:
    fw = board()
    assert tx(fw, b"$120=90\nG1F30\n", 1) == OK * 2
    t0 = fw.clock.now()
    fw.write(b"G1X90\n")
    fw.clock.advance(t0 + trapezoid_time(90, 30, 90) + 2 * LOCK + 1e-6 - fw.clock.now())
    assert fw.read() == OK


def test_help_and_parser_state_and_parameters() -> None:
    # report.c report_grbl_help; report_gcode_modes ("[G0 G54 T0 F0.]": printFloat with 0 decimals
    # keeps the point; the feed is stored in deg/min); report_ngc_parameters
    fw = board()
    help_text = tx(fw, b"$\n", 1)
    assert help_text.startswith(b"$$ (view settings)\r\n") and help_text.endswith(b"ctrl-x (reset)\r\nok\r\n")
    assert tx(fw, b"$G\n", 1) == b"[G0 G54 T0 F0.]\r\nok\r\n"
    tx(fw, b"G1F30\nM50T3\n", 1)
    assert tx(fw, b"$G\n", 1) == b"[G1 G54 T3 F1800.]\r\nok\r\n"
    zero = b"0.000,0.000,0.000"
    expected = b"".join(b"[G%s:%s]\r\n" % (n, zero) for n in (b"54", b"55", b"56", b"57", b"58", b"59", b"28", b"30"))
    expected += b"[G92:" + zero + b"]\r\n[TLO:0.000]\r\n[PRB:" + zero + b"]\r\nok\r\n"
    assert tx(fw, b"$#\n", 1) == expected


def test_check_mode_parses_without_moving_and_leaving_it_resets() -> None:
    # system.c '$C': STATE_CHECK_MODE; motion_control.c mc_line and laser_run return at once in it;
    # toggling off calls mc_reset: "[Disabled]", ok, then the re-init's hello
    fw = board()
    assert tx(fw, b"$C\n", 1) == b"[Enabled]\r\nok\r\n"
    assert tx(fw, b"G1F90\n", 1) == OK
    assert tx(fw, b"G1X90\nM71T1\n", 2 * LOCK) == OK * 2
    assert tx(fw, b"?") == status("Check")
    assert fw.table_state().lasers_on == frozenset() and fw.table_state().angle_deg == 0.0
    assert tx(fw, b"G2\n", 1) == b"error: Unsupported command\r\n"
    assert tx(fw, b"$C\n", 1) == b"[Disabled]\r\nok\r\n" + HELLO


def test_startup_lines_run_after_every_reset() -> None:
    # system.c '$N': print the startup lines; '$Nx=line' runs the line through gc_execute_line and stores it;
    # protocol.c protocol_main_loop runs them after the hello (system_execute_startup prints the line itself,
    # without a newline, then its status)
    fw = board()
    assert tx(fw, b"$N\n", 1) == b"$N0=\r\n$N1=\r\nok\r\n"
    assert tx(fw, b"$N0=G1F45\n", 1) == OK
    assert tx(fw, b"$N1=G2\n", 1) == b"error: Unsupported command\r\n"
    assert tx(fw, b"$N\n", 1) == b"$N0=G1F45\r\n$N1=\r\nok\r\n"
    assert tx(fw, b"\x18", 1) == HELLO + b"G1F45ok\r\n"
    assert tx(fw, b"$G\n", 1) == b"[G1 G54 T0 F2700.]\r\nok\r\n"


def test_m0_holds_the_next_move_until_cycle_start() -> None:
    # gcode.c [21] M0: protocol_buffer_synchronize, sys.auto_start = false; the next move stays queued
    # (protocol.c protocol_auto_cycle_start does nothing) until '~' (EXEC_CYCLE_START)
    fw = board()
    tx(fw, b"G1F180\n", 1)
    assert tx(fw, b"M0\n", 1) == OK
    assert tx(fw, b"G1X90\n", 5) == b""
    assert tx(fw, b"?") == status("Queue")
    t0 = fw.clock.now()
    fw.write(b"~")
    fw.clock.advance(t0 + trapezoid_time(90, 180, 180) + 2 * LOCK + 1e-6 - fw.clock.now())
    assert fw.read() == OK and fw.table_state().angle_deg == 90.0


def test_m2_answers_then_resets() -> None:
    # gcode.c [21] M2: mc_reset() after the sync; the block still completes (ok), then main.c re-inits
    fw = board()
    tx(fw, b"G1F90\n", 1)
    assert tx(fw, b"M2\n", 1) == OK + HELLO
    assert tx(fw, b"G1X1\n", 1) == b"error: Undefined feed rate\r\n"


# ---------------------------------------------------------------- resets (motion_control.c mc_reset, main.c)


def test_ctrl_x_while_idle_keeps_the_position_and_clears_the_parser() -> None:
    # mc_reset: not in a motion state -> no alarm; main.c re-init: st_reset's st_go_idle delay, then the hello;
    # sys.position is not cleared (only at power-on)
    fw = board()
    tx(fw, b"G1F180\nG1X1\n", 1)
    assert tx(fw, b"\x18", LOCK - 1e-6) == b""
    assert tx(fw, b"", 2e-6) == HELLO
    # 1 deg -> lround(8.888889) = 9 steps; 9 / 8.888889f = 1.0124999f, *100 = 101.24999f, *10 = 1012.49994f,
    # +0.5 = 1012.99994f -> 1012: "1.012"
    assert tx(fw, b"?") == status("Idle", "1.012")
    assert fw.speed == 0.0


def test_bytes_after_ctrl_x_are_lost_until_the_hello() -> None:
    # main.c: serial_reset_read_buffer at the re-init; bytes read while sys.abort is set are skipped
    fw = board()
    assert tx(fw, b"\x18M17\n", 1) == HELLO
    assert not fw.table_state().motor_enabled
    assert tx(fw, b"\x18?", 1) == HELLO  # protocol_execute_runtime handles EXEC_RESET before the status report
    assert tx(fw, b"M17\n", 1) == OK and fw.table_state().motor_enabled


def test_ctrl_x_during_motion_aborts_into_alarm() -> None:
    # mc_reset in STATE_CYCLE: EXEC_ALARM and st_go_idle (steppers killed: the position is frozen);
    # protocol_execute_runtime: "ALARM: Abort during cycle" then report_alarm_message's delay_ms(500);
    # the waiting line returns from laser_run and completes (its ok); re-init: hello, then
    # "['$H'|'$X' to unlock]" as sys.state stays STATE_ALARM; g-code is refused until $X
    fw = board()
    tx(fw, b"M71T1\n", 1)
    tx(fw, b"G1F180\n", 1)
    tx(fw, b"G1X360\n", 0.5)
    assert tx(fw, b"\x18", LOCK + 1e-6) == b"ALARM: Abort during cycle\r\n"
    assert tx(fw, b"", 0.5 + LOCK - 2e-6) == b""  # the ok waits for the alarm delay and the motor's idle delay
    assert tx(fw, b"", 2e-6) == OK
    assert tx(fw, b"", LOCK) == HELLO + b"['$H'|'$X' to unlock]\r\n"
    assert tx(fw, b"?") == status("Alarm", "22.500")  # 0.5 s into the move: 0.5 * 180 * 0.5^2
    assert tx(fw, b"G1F90\n", 1) == b"error: Alarm lock\r\n"
    assert tx(fw, b"$$\n", 1).endswith(b"ok\r\n")  # $ lines are allowed in alarm
    assert tx(fw, b"$X\n", 1) == b"[Caution: Unlocked]\r\nok\r\n"
    state = fw.table_state()
    assert state.angle_deg == 22.5 and not state.moving and state.lasers_on == frozenset()
    assert tx(fw, b"?") == status("Idle", "22.500")


def test_port_open_resets_the_arduino_and_the_hello_comes_after_the_bootloader() -> None:
    # main.c after power-on: no hello until the bootloader (boot_seconds) and the first init are done;
    # bytes sent meanwhile are lost; RAM is cleared (position 0), EEPROM settings kept
    fw = board()
    tx(fw, b"$120=90\nG1F180\nG1X90\n", 5)
    fw.port_opened()
    assert tx(fw, b"M17\n?", 2.0 + LOCK - 1e-6) == b""
    assert tx(fw, b"", 2e-6) == HELLO
    assert tx(fw, b"?") == status("Idle")
    assert not fw.table_state().motor_enabled and fw.acceleration == 90.0


def test_no_auto_reset_keeps_the_board_running() -> None:
    fw = board(auto_reset=False)
    tx(fw, b"G1F180\nG1X90\n", 5)
    fw.port_opened()
    assert tx(fw, b"?") == status("Idle", "90.000")


# ---------------------------------------------------------------- the queue variant (plain GRBL answering)


def test_queue_variant_answers_a_move_when_queued() -> None:
    # lilscan/horus-fw laser_control.c: laser_run without protocol_buffer_synchronize (as plain GRBL, ok
    # once queued); [23] st_go_idle's delay remains while the motor is off (M18 modal)
    fw = board(sync_lines=False)
    tx(fw, b"G1F180\n", 1)
    assert tx(fw, b"G1X90\n", LOCK + 1e-6) == OK
    assert tx(fw, b"?").startswith(b"<Run,")
    fw.clock.advance(2)
    assert tx(fw, b"?") == status("Idle", "90.000")


# ---------------------------------------------------------------- motion model and history


def test_trapezoid_profile_quantised_to_whole_steps() -> None:
    fw = board()
    tx(fw, b"G1F180\n", 1)
    t0 = fw.clock.now()
    fw.write(b"G1X360\n")
    for dt, travelled in [(0.11, 0.5 * 180 * 0.11**2), (0.5, 22.5), (1.5, 180.0), (2.5, 337.5), (3.0, 360.0)]:
        state = fw.table_state(t0 + dt)
        assert state.angle_deg == pytest.approx(math.floor(travelled / STEP + 1e-9) * STEP)
        assert state.moving == (dt < 3.0)


def test_trapezoid_distance_is_continuous_and_ends_at_distance() -> None:
    for d in (0.5, 90.0, 720.0):
        total = trapezoid_time(d, 180, 180)
        ts = [total * k / 1000 for k in range(1001)]
        s = [trapezoid_distance(t, d, 180, 180) for t in ts]
        assert s[0] == 0 and s[-1] == pytest.approx(d)
        assert all(b >= a for a, b in zip(s, s[1:]))
        assert max(b - a for a, b in zip(s, s[1:])) <= 180 * total / 1000 + 1e-9  # never above the speed


def test_table_state_before_history_is_refused() -> None:
    fw = board()
    fw.clock.advance(10)
    tx(fw, b"G50\n", 1)
    with pytest.raises(FirmwareStateError):
        fw.table_state(5.0)
    assert issubclass(FirmwareStateError, SimulatorError)


# ---------------------------------------------------------------- faults


def test_latency_delays_every_reply() -> None:
    fw = board(faults=Faults(latency=0.25))
    assert tx(fw, b"M17\n?") == b""
    fw.clock.advance(0.25)
    assert fw.read() == OK + status("Idle")


def test_drop_loses_one_reply_but_runs_the_line() -> None:
    fw = board(faults=Faults(drop=2))
    assert tx(fw, b"M17\nM71T1\nM18\n", 1) == OK * 2
    assert fw.table_state().lasers_on == {1}


def test_garbage_is_seeded_noise_before_the_reply() -> None:
    outs = [tx(board(faults=Faults(garbage=1, seed=7)), b"M17\n", 1) for _ in range(2)]
    assert outs[0] == outs[1] != tx(board(faults=Faults(garbage=1, seed=8)), b"M17\n", 1)
    assert outs[0].endswith(OK) and len(outs[0]) > 4
    assert b"\n" not in outs[0][:-2] and b"\r" not in outs[0][:-2]


def test_disconnect_silences_the_board() -> None:
    fw = board(faults=Faults(disconnect=2))
    assert tx(fw, b"M71T1\n", 1) == OK
    assert tx(fw, b"M70T1\n?", 1) == b""
    assert not fw.connected and fw.next_output_time() is None
    assert fw.table_state().lasers_on == {1}
    assert fw.table_state(300.0).lasers_on == frozenset()  # the firmware's own timer still works


def test_spontaneous_reset_reboots_instead_of_answering() -> None:
    fw = board(faults=Faults(reset=3))
    tx(fw, b"M71T1\nG1F90\n", 2)
    assert tx(fw, b"M17\n", 1) == HELLO
    state = fw.table_state()
    assert state.angle_deg == 0.0 and state.lasers_on == frozenset() and not state.motor_enabled


def test_stuck_motor_never_ends_its_line() -> None:
    fw = board(faults=Faults(stuck=2))
    tx(fw, b"G1F90\nG1X9\n", 5)
    assert tx(fw, b"G1X18\n", 1000) == b""
    assert tx(fw, b"?") == status("Run", "9.000")
    assert fw.next_output_time() is None


@pytest.mark.parametrize("bad", [{"latency": -1}, {"latency": math.nan}, {"drop": 0}, {"stuck": -2}])
def test_bad_fault_values(bad: dict[str, float]) -> None:
    with pytest.raises(FaultSpecError):
        Faults(**bad)  # type: ignore[arg-type]


def test_faults_from_dict_round_trip_and_unknown_keys() -> None:
    faults = Faults.from_dict({"latency": "0.01", "drop": "5", "seed": "3"})
    assert faults == Faults(latency=0.01, drop=5, seed=3)
    assert Faults.from_dict(faults.to_dict()) == faults
    with pytest.raises(FaultSpecError, match="unknown fault option"):
        Faults.from_dict({"jitter": "1"})
    with pytest.raises(FaultSpecError, match="must be a number"):
        Faults.from_dict({"drop": "five"})
