"""The mock FabScan firmware (FabScanPi-Firmware v.20190211), bytes in and bytes out, on a virtual clock.

Each transcript follows the firmware's source (mariolukas/FabScanPi-Firmware at 2f81c2d6; the
comment names the file and function): the ``.ino``'s loop echoes every byte and prompts after
each line, ``Interpreter.cpp`` processCommand reads space-separated tokens, ``MotorDriver.cpp``
moves at a constant rate.
"""

from __future__ import annotations

import math

import pytest

from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.fabscan_firmware import MockFabScanFirmware, arduino_float, atoi16, parsenumber
from lasersurf.simulators.mock_device import Faults
from lasersurf.simulators.motion import trapezoid_time

PROMPT = b">\r\n"  # Interpreter.cpp ready(): Serial.println(">")


def board(**options: object) -> MockFabScanFirmware:
    return MockFabScanFirmware(clock=VirtualClock(), **options)  # type: ignore[arg-type]


def tx(fw: MockFabScanFirmware, data: bytes, after: float = 0.0) -> bytes:
    fw.write(data)
    fw.clock.advance(after)
    return fw.read()


def test_no_hello_and_bytes_are_lost_while_it_boots() -> None:
    # .ino setup(): version() and ready() are commented out; an Arduino reset by the port opening runs
    # its bootloader first
    fw = board()
    fw.port_opened()
    assert tx(fw, b"M200\n", 1.9) == b""
    fw.clock.advance(0.2)
    assert tx(fw, b"\n") == b"\n" + PROMPT


def test_every_byte_is_echoed_then_the_output_then_the_prompt() -> None:
    # .ino loop(): Serial.print(c) for each byte read; processCommand at '\n'; ready()
    fw = board()
    assert tx(fw, b"M200\n") == b"M200\nv.20190211\r\n" + PROMPT  # Interpreter.cpp version()
    assert tx(fw, b"M201\n") == b"M201\n1\r\n" + PROMPT  # board(): BOARD_FABSCANPI
    assert tx(fw, b"M200;\n") == b"M200;\nv.20190211\r\n" + PROMPT  # atoi stops at ';'
    assert tx(fw, b"M2") == b"M2"  # echoed at once, the line goes on
    assert tx(fw, b"00\n") == b"00\nv.20190211\r\n" + PROMPT


def test_carriage_return_ends_a_line_too() -> None:
    # .ino loop() at 2f81c2d6: the '\r' skip is commented out, and '\r' ends a line
    fw = board()
    assert tx(fw, b"M200\r\n") == b"M200\rv.20190211\r\n" + PROMPT + b"\n" + PROMPT


def test_unknown_commands_are_ignored() -> None:
    # processCommand: the G and M switches have a silent default
    fw = board()
    assert tx(fw, b"G9\n") == b"G9\n" + PROMPT
    assert tx(fw, b"M3\n") == b"M3\n" + PROMPT
    assert tx(fw, b"hello\n") == b"hello\n" + PROMPT


def test_words_count_only_at_the_start_of_a_space_separated_token() -> None:
    # Interpreter.cpp parsenumber: if (*ptr == code) return atoi(ptr + 1); ptr = strchr(ptr, ' ') + 1
    assert parsenumber(b"G01 T100 F1000\n", "T", 0) == 100
    assert parsenumber(b"G01T100\n", "T", 0) == 0
    assert parsenumber(b"XM21\n", "M", -1) == -1
    assert parsenumber(b"M21  M22\n", "M", -1) == 21  # the first token wins
    fw = board()
    assert tx(fw, b"XM21\n") == b"XM21\n" + PROMPT
    assert fw.table_state().lasers_on == frozenset()


def test_atoi_is_a_16_bit_int() -> None:
    # avr-libc atoi into an AVR int: 16 bits, wrapping
    assert [atoi16(b) for b in (b"123", b"-45", b" 7", b"+8x", b"", b"40000", b"65536")] == [123, -45, 7, 8, 0, -25536, 0]


def test_lasers_right_and_left() -> None:
    # Interpreter.cpp: M21/M22 right laser on/off, M19/M20 left; LaserDriver.cpp sets the pins
    fw = board()
    assert tx(fw, b"M21\n") == b"M21\n" + PROMPT
    assert fw.table_state().lasers_on == {1}  # index 1: the right laser (FabScanPi-Server's laser 0)
    assert tx(fw, b"M19\n") == b"M19\n" + PROMPT
    assert fw.table_state().lasers_on == {1, 2}
    assert tx(fw, b"M22\n") == b"M22\n" + PROMPT
    assert fw.table_state().lasers_on == {2}
    assert tx(fw, b"M21\nM4\n", 0.0999) == b"M21\n" + PROMPT + b"M4\n"  # M4: both off, set_leds waits 100 ms
    assert fw.table_state().lasers_on == frozenset()
    assert tx(fw, b"", 0.0002) == PROMPT


def test_help_and_position_report() -> None:
    # Interpreter.cpp help(); where(): px, py are never updated, fr stays 10000 (Serial.println(float): 2 digits)
    fw = board()
    help_text = tx(fw, b"M100\n")
    assert help_text.startswith(b"M100\nFabScan G-CODDE Interpreter Version: v.20190211\r\nCommands:\r\n")
    assert help_text.endswith(b"M114; - report position and feedrate\r\n" + PROMPT)
    tx(fw, b"M17\nG01 T100 F1000\n", 1)
    assert tx(fw, b"M114\n") == b"M114\nT0.00\r\nL0.00\r\nF10000.00\r\nREL\r\n" + PROMPT
    assert arduino_float(1.006) == "1.01" and arduino_float(1.004) == "1.00" and arduino_float(-2.5, 1) == "-2.5"


def test_constant_rate_move_blocks_the_loop_until_done() -> None:
    # MotorDriver.cpp step(): a copy of the turntable stepper; move(T); setSpeed(F); runSpeedToPosition in a
    # loop: one step every 1e6/F us (unsigned long), the first at once; the loop echoes nothing meanwhile
    fw = board()
    tx(fw, b"M17\n")
    t0 = fw.clock.now()
    assert tx(fw, b"G01 T3200 F1000\nM21\n") == b"G01 T3200 F1000\n"
    fw.clock.advance(3199 * 0.001 - 1e-6)  # 3200 steps: 3199 intervals of 1 ms
    assert fw.read() == b"" and fw.table_state().moving
    fw.clock.advance(2e-6)
    assert fw.read() == PROMPT + b"M21\n" + PROMPT
    assert fw.table_state().angle_deg == 360.0 and fw.clock.now() - t0 == pytest.approx(3.199, abs=1e-5)


@pytest.mark.parametrize(("rate", "interval"), [(700, 1428e-6), (2000, 500e-6), (5000, 500e-6), (-1000, 1000e-6)])
def test_step_interval_is_whole_microseconds_and_at_most_2000_steps_per_s(rate: int, interval: float) -> None:
    # AccelStepper::setSpeed: constrain(speed, -maxSpeed, maxSpeed) (2000), _stepInterval = fabs(1e6 / speed)
    fw = board()
    tx(fw, b"M17\n")
    fw.write(b"G01 T101 F%d\n" % rate)
    fw.clock.advance(100 * interval + 1e-7)
    assert fw.read().endswith(PROMPT)


def test_move_without_feed_rate_hangs_the_firmware() -> None:
    # step(): setSpeed(0) leaves _stepInterval 0, so runSpeed never steps and the while loop never ends
    fw = board()
    tx(fw, b"M17\n")
    assert tx(fw, b"G01 T100\n", 100) == b"G01 T100\n"
    assert tx(fw, b"M200\n", 100) == b""  # no echo, no prompt: the loop is stuck
    assert fw.next_output_time() is None


def test_negative_and_wrapped_step_counts() -> None:
    fw = board()
    tx(fw, b"M17\n")
    tx(fw, b"G01 T-1600 F2000\n", 2)
    assert fw.table_state().angle_deg == -180.0
    tx(fw, b"G01 T40000 F2000\n", 20)  # atoi: 40000 -> -25536
    assert fw.table_state().angle_deg == pytest.approx(-180.0 - 25536 * 360 / 3200)


def test_a_released_motor_does_not_turn_but_the_move_takes_its_time() -> None:
    # MotorDriver.cpp: M18 -> turntable_motor_release (ENABLE high): the driver ignores step pulses
    fw = board()
    assert tx(fw, b"G01 T800 F1000\n", 0.8) == b"G01 T800 F1000\n" + PROMPT
    assert fw.table_state().angle_deg == 0.0 and not fw.table_state().motor_enabled


def test_blocking_move_accelerates() -> None:
    # step_blocking(): setAcceleration(500); runToNewPosition(T) with maxSpeed 2000 (AccelStepper's ramp);
    # the ideal trapezoid for 3200 steps at 500 steps/s^2 is a triangle of 2 * sqrt(3200 / 500) = 5.06 s
    fw = board()
    tx(fw, b"M17\n")
    fw.write(b"G02 T3200\n")
    ideal = trapezoid_time(3200, 2000, 500)
    fw.clock.advance(0.9 * ideal)
    assert fw.read() == b"G02 T3200\n" and fw.table_state().moving
    fw.clock.advance(0.11 * ideal)
    assert fw.read() == PROMPT and fw.table_state().angle_deg == 360.0


def test_long_lines_keep_63_bytes() -> None:
    # .ino loop(): if (sofar < MAX_BUF - 1) buffer[sofar++] = c; the command is still processed at '\n'
    fw = board()
    line = b"M21 " + b"x" * 70 + b"\n"
    assert tx(fw, line) == line + PROMPT  # everything is echoed
    assert fw.table_state().lasers_on == {1}


def test_receive_ring_keeps_63_bytes_while_the_loop_blocks() -> None:
    # Arduino HardwareSerial: a 64-byte ring, full at 63
    fw = board()
    tx(fw, b"M17\n")
    fw.write(b"G01 T1000 F1000\n")
    fw.write(b"M21\n" * 20)  # 80 bytes: 15 lines and "M21" kept
    fw.clock.advance(2)
    out = fw.read()
    assert out.count(PROMPT) == 1 + 15 and fw.rx_overflows == 17


def test_line_numbers_and_checksums() -> None:
    # processCommand: N must match line_number; without '*' the line is dropped silently; a good checksum
    # (XOR of the bytes before '*') runs it and counts up
    fw = board()
    assert tx(fw, b"N5 M200\n") == b"N5 M200\nBADLINENUM 0\r\n" + PROMPT
    assert tx(fw, b"N0 M200\n") == b"N0 M200\n" + PROMPT
    body = b"N0 M200"
    checksum = 0
    for byte in body:
        checksum ^= byte
    assert tx(fw, body + b"*%d\n" % checksum) == body + b"*%d\n" % checksum + b"v.20190211\r\n" + PROMPT
    assert tx(fw, b"N1 M200*1\n") == b"N1 M200*1\nBADCHECKSUM 1\r\n" + PROMPT


def test_continuous_turning_while_the_loop_runs() -> None:
    # MotorDriver.cpp turn(): while isTurning, setSpeed(1000) and runSpeed in every loop: 1000 steps/s
    fw = board()
    tx(fw, b"M17\nG06\n")
    fw.clock.advance(1.0)
    assert fw.table_state().angle_deg == pytest.approx(1001 * 360 / 3200)  # the first step at once
    tx(fw, b"G07\n", 1.0)
    assert fw.table_state().angle_deg == pytest.approx(1001 * 360 / 3200)


def test_faults_drop_garbage_disconnect_reset() -> None:
    fw = board(faults=Faults(drop=2))
    assert tx(fw, b"M21\nM22\n") == b"M21\n" + PROMPT + b"M22\n"  # the reply (output and prompt) of line 2 lost
    fw = board(faults=Faults(disconnect=1))
    assert tx(fw, b"M21\n") == b"" and not fw.connected
    fw = board(faults=Faults(reset=1))
    tx(fw, b"M21\n")
    assert fw.table_state().lasers_on == frozenset()
    fw = board(faults=Faults(stuck=1))
    tx(fw, b"M17\nG01 T100 F1000\n", 1)
    assert fw.table_state().angle_deg == 0.0  # the steps went out, the table did not turn
    assert math.isfinite(fw.clock.now())
