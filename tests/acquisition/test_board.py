"""Byte-exact tests of the horus-fw driver with the package's ``expected_protocol`` (no simulator).

The board's side of each transcript is what horus-fw 0.2 sends (see tests/simulators/test_firmware.py
for where each reply comes from in its source); the third element of a pair delays the reply on the
scripted port's virtual clock.
"""

from __future__ import annotations

import logging
import math

import pytest

from lasersurf.acquisition.board import (
    Board,
    BoardAlarmError,
    BoardArgumentError,
    BoardDisconnectedError,
    BoardError,
    BoardProbe,
    BoardResetError,
    BoardStatus,
    BoardTimeoutError,
    FirmwareError,
    HorusBoard,
    MotorStuckError,
    OldFirmwareError,
    UnexpectedReplyError,
    WrongFirmwareError,
    format_number,
    move_time,
    parse_status,
)
from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.acquisition.expected_protocol import ProtocolMismatch, ScriptedPort, expected_protocol

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"
OK = b"ok\r\n"
LOCK = 0.025


def status(state: str, x: float) -> bytes:
    pos = f"{x:.3f},0.000,0.000"
    return f"<{state},MPos:{pos},WPos:{pos}>\r\n".encode()


def settings(*, steps_per_deg: str = "8.889", rate: str = "180.000", accel: str = "180.000") -> bytes:
    """report.c report_grbl_settings, the lines the driver reads ($100, $110, $120) and a few others."""
    return (b"$0=10 (step pulse, usec)\r\n$1=25 (step idle delay, msec)\r\n"
            b"$100=" + steps_per_deg.encode() + b" (x, step/deg)\r\n$101=8.889 (y, step/deg)\r\n"
            b"$110=" + rate.encode() + b" (x max rate, deg/sec)\r\n"
            b"$120=" + accel.encode() + b" (x accel, deg/sec^2)\r\n$130=1080.000 (x max travel, deg)\r\n" + OK)


CONNECT = [
    (b"\x18", HELLO, LOCK),
    (b"?", status("Idle", 0)),
    (b"$$\n", settings()),
    (b"G1F180\n", OK, LOCK),  # the feed rate is 0 after a reset (gcode.c gc_init)
    (b"G50\n", OK, LOCK),  # $120 is not written: the board has 180 already
]
CLOSE = [(b"M70T1\n", OK), (b"M70T2\n", OK), (b"M70T3\n", OK), (b"M70T4\n", OK), (b"M18\n", OK, LOCK)]


def connected(script: list, **options: object):
    """expected_protocol on a board that first runs the handshake of CONNECT."""
    options.setdefault("reply_timeout", 1.0)
    options.setdefault("hello_timeout", 3.0)
    return expected_protocol(HorusBoard, CONNECT + script, **options)


# ---------------------------------------------------------------- helpers


def test_format_number_is_plain_decimal() -> None:
    assert [format_number(v) for v in (90, 0.1125, -45.5, 1e-6, -1e-6, 360.00004, 1234567.0)] == [
        "90", "0.1125", "-45.5", "0", "0", "360", "1234567"]


def test_move_time_trapezoid_and_triangle() -> None:
    # 360 deg at 180 deg/s, 180 deg/s^2: 1 s ramp up (90 deg), 1 s cruise (180 deg), 1 s ramp down
    assert move_time(360, 180, 180) == pytest.approx(3.0)
    # 90 deg never reaches 180 deg/s: triangle, 2 * sqrt(90 / 180)
    assert move_time(90, 180, 180) == pytest.approx(2 * math.sqrt(0.5))
    assert move_time(0, 180, 180) == 0.0


def test_parse_status_takes_the_machine_position() -> None:
    assert parse_status("<Idle,MPos:12.500,0.000,0.000,WPos:1.000,0.000,0.000>") == ("Idle", 12.5)
    assert parse_status("<Run,WPos:-3.000,0.000,0.000>") == ("Run", -3.0)
    assert parse_status("<Alarm>") == ("Alarm", None)
    assert parse_status("ok") is None and parse_status("<Idle,MPos:x>") is None


def test_driver_satisfies_board_protocol() -> None:
    board = HorusBoard(ScriptedPort([]))
    assert isinstance(board, Board) and board.dialect == "horus" and board.lasers == (1, 2, 3, 4)


def test_errors_share_the_acquisition_root() -> None:
    for error in (BoardTimeoutError, MotorStuckError, FirmwareError, WrongFirmwareError, OldFirmwareError,
                  UnexpectedReplyError, BoardResetError, BoardDisconnectedError, BoardAlarmError):
        assert issubclass(error, BoardError) and issubclass(error, AcquisitionError)
    assert issubclass(BoardArgumentError, ValueError)


def test_the_helper_fails_on_other_bytes_and_on_unused_pairs() -> None:
    with pytest.raises(ProtocolMismatch, match=r"sent b'M18\\n', script expects b'M17\\n'"):
        with expected_protocol(HorusBoard, [(b"M17\n", OK)]) as board:
            board.motor_off()
    with pytest.raises(ProtocolMismatch, match="script not finished"):
        with expected_protocol(HorusBoard, [(b"M17\n", OK), (b"M18\n", OK)]) as board:
            board.motor_on()


# ---------------------------------------------------------------- handshake


def test_handshake_reads_the_settings_then_speed_and_origin() -> None:
    with connected([]) as board:
        board.connect()
        assert board.version == "0.2" and board.angle_deg == 0.0
        assert board.steps_per_rev == 3200 and board.max_rate == 180.0


def test_hello_of_an_auto_reset_board_comes_2_s_after_the_port_opened() -> None:
    # the Ctrl-X is lost in the bootloader; the hello of the boot is the one the driver takes
    with expected_protocol(HorusBoard, [(b"\x18", HELLO, 2.0 + LOCK)] + CONNECT[1:]) as board:
        board.connect()
        assert board.clock.now() >= 2.0


def test_a_second_hello_after_the_first_is_skipped() -> None:
    # the boot's hello came, then the Ctrl-X reached the booted board: it resets again (the query is lost)
    script = [(b"\x18", HELLO + HELLO), (b"?", status("Idle", 0)), (b"?", status("Idle", 0))] + CONNECT[2:]
    with expected_protocol(HorusBoard, script) as board:
        board.connect()


def test_hello_skips_stale_lines_before_it() -> None:
    script = [(b"\x18", b"ok\r\n<Run,MPos:1.000,0,0>\r\nALARM: Abort during cycle\r\n" + HELLO)] + CONNECT[1:]
    with expected_protocol(HorusBoard, script) as board:
        board.connect()


def test_connect_applies_configured_speed_and_a_new_acceleration() -> None:
    script = [(b"\x18", HELLO), (b"?", status("Idle", 0)), (b"$$\n", settings()), (b"G1F45.5\n", OK),
              (b"$120=90\n", OK), (b"G50\n", OK)]
    with expected_protocol(HorusBoard, script, speed=45.5, acceleration=90) as board:
        board.connect()


def test_steps_per_revolution_come_from_the_board() -> None:
    script = [(b"\x18", HELLO), (b"?", status("Idle", 0)), (b"$$\n", settings(steps_per_deg="17.778")),
              (b"G1F180\n", OK), (b"G50\n", OK)]
    with expected_protocol(HorusBoard, script) as board:
        board.connect()
        assert board.steps_per_rev == 6400


def test_configured_steps_per_revolution_must_match_the_board() -> None:
    script = [(b"\x18", HELLO), (b"?", status("Idle", 0)), (b"$$\n", settings())]
    with expected_protocol(HorusBoard, script, steps_per_rev=6400) as board:
        with pytest.raises(WrongFirmwareError, match=r"turns 3200 steps per revolution .*not the 6400 configured"):
            board.connect()


def test_speed_above_the_boards_maximum_rate_is_refused() -> None:
    script = [(b"\x18", HELLO), (b"?", status("Idle", 0)), (b"$$\n", settings(rate="90.000"))]
    with expected_protocol(HorusBoard, script) as board:
        with pytest.raises(BoardArgumentError, match=r"above the board's maximum rate \$110=90 deg/s"):
            board.connect()


def test_hello_old_firmware_rejected() -> None:
    with expected_protocol(HorusBoard, [(b"\x18", b"\r\nHorus 0.1 ['$' for help]\r\n")]) as board:
        with pytest.raises(OldFirmwareError, match=r"old firmware .*Horus 0\.1.*flash horus-fw 0\.2"):
            board.connect()


@pytest.mark.parametrize("hello", [b"\r\nGrbl 0.9j ['$' for help]\r\n", b"\r\nHorus 0.3 ['$' for help]\r\n"])
def test_hello_wrong_firmware_rejected(hello: bytes) -> None:
    with expected_protocol(HorusBoard, [(b"\x18", hello)]) as board:
        with pytest.raises(WrongFirmwareError) as info:
            board.connect()
    assert not isinstance(info.value, OldFirmwareError)
    assert "expected" in str(info.value) and hello.strip().decode() in str(info.value)


def test_hello_from_another_device_is_wrong_firmware_naming_the_baud_rate() -> None:
    with expected_protocol(HorusBoard, [(b"\x18", b"Marlin 2.1 ready\r\n")], hello_timeout=2.0) as board:
        with pytest.raises(WrongFirmwareError, match=r"no horus-fw hello.*Marlin.*check --baud"):
            board.connect()


def test_hello_silence_is_a_timeout_naming_the_port_and_the_bluetooth_rate() -> None:
    with expected_protocol(HorusBoard, [(b"\x18", b"")], hello_timeout=2.0) as board:
        with pytest.raises(BoardTimeoutError, match=r"script://board: no hello within 2 s after Ctrl-X .*--baud 19200"):
            board.connect()
        assert board.clock.now() >= 2.0


def test_hello_with_alarm_lock_is_unlocked() -> None:
    script = [(b"\x18", b"ALARM: Abort during cycle\r\n" + HELLO + b"['$H'|'$X' to unlock]\r\n"),
              (b"?", status("Alarm", 12.5)), (b"$X\n", b"[Caution: Unlocked]\r\nok\r\n")] + CONNECT[2:]
    with expected_protocol(HorusBoard, script) as board:
        board.connect()


def test_a_wrong_firmware_is_not_sent_shutdown_commands() -> None:
    with expected_protocol(HorusBoard, [(b"\x18", b"\r\nGrbl 0.9j ['$' for help]\r\n")]) as board:
        with pytest.raises(WrongFirmwareError):
            board.connect()
        board.close()  # nothing more scripted: any byte sent would fail the test


# ---------------------------------------------------------------- commands


@pytest.mark.parametrize(("call", "sent"), [
    (lambda b: b.set_speed(90), b"G1F90\n"),
    (lambda b: b.set_acceleration(45.25), b"$120=45.25\n"),
    (lambda b: b.motor_on(), b"M17\n"),
    (lambda b: b.motor_off(), b"M18\n"),
    (lambda b: b.laser_on(1), b"M71T1\n"),
    (lambda b: b.laser_on(4), b"M71T4\n"),
    (lambda b: b.laser_off(2), b"M70T2\n"),
    (lambda b: b.laser_off(3), b"M70T3\n"),
    (lambda b: b.zero(), b"G50\n"),
])
def test_command_bytes(call, sent: bytes) -> None:
    with connected([(sent, OK, LOCK)]) as board:
        board.connect()
        call(board)


def test_speed_and_acceleration_are_remembered_for_move_deadlines() -> None:
    with connected([(b"G1F10\n", OK), (b"$120=5\n", OK)]) as board:
        board.connect()
        board.set_speed(10)
        board.set_acceleration(5)
        assert (board.speed, board.acceleration) == (10.0, 5.0)
        with pytest.raises(BoardArgumentError, match="maximum rate"):
            board.set_speed(200)  # above $110: nothing sent


def test_light_sensor_reads_the_integer_line_before_ok() -> None:
    with connected([(b"M50T0\n", b"512\r\nok\r\n"), (b"M50T7\n", b"7\r\nok\r\n")]) as board:
        board.connect()
        assert board.light_sensor() == 512
        assert board.light_sensor(7) == 7


def test_light_sensor_keeps_the_laser_of_its_channel_as_it_is() -> None:
    # gcode.c: M50T1 re-applies the modal M70/M71 to laser 1; after M71T2 that would switch laser 1 on,
    # so the driver puts the modal state laser T has in front (M70 or M71) when it differs
    with connected([(b"M71T2\n", OK), (b"M70M50T1\n", b"300\r\nok\r\n"), (b"M71M50T2\n", b"301\r\nok\r\n"),
                    (b"M50T2\n", b"302\r\nok\r\n"), (b"M71T1\n", OK), (b"M70T2\n", OK),
                    (b"M71M50T1\n", b"303\r\nok\r\n")]) as board:
        board.connect()
        board.laser_on(2)
        assert board.light_sensor(1) == 300  # laser 1 is off: M70 first
        assert board.light_sensor(2) == 301  # modal M70 now, laser 2 is on: M71 first
        assert board.light_sensor(2) == 302  # modal M71 already
        board.laser_on(1)
        board.laser_off(2)
        assert board.light_sensor(1) == 303  # modal M70 after laser_off(2), laser 1 on: M71 first


def test_move_ok_after_motion_as_horus_fw_answers() -> None:
    # horus-fw: the ok comes when the move is done; the driver polls ? meanwhile
    duration = move_time(90, 180, 180) + 2 * LOCK
    with connected([
        (b"G1X90\n", OK, duration),
        (b"?", status("Run", 0.0)),
        (b"?", status("Run", 45.0)),
        (b"?", status("Run", 89.0)),
        (b"?", status("Idle", 90.0)),
    ], poll_interval=0.5) as board:
        board.connect()
        t0 = board.clock.now()
        board.move_to(90)
        assert duration <= board.clock.now() - t0 <= duration + 0.02


def test_move_ok_on_queue_as_plain_grbl_answers() -> None:
    with connected([
        (b"G1X90\n", OK),
        (b"?", status("Queue", 0.0)),
        (b"?", status("Run", 45.0)),
        (b"?", status("Idle", 90.0)),
        (b"G1X89.8875\n", OK),
        (b"?", status("Idle", 89.888)),
    ], poll_interval=0.5) as board:
        board.connect()
        board.move_to(90)
        board.move_by(-0.1125)
        assert board.angle_deg == pytest.approx(89.8875)


def test_a_360_deg_move_at_30_deg_per_s_is_no_timeout() -> None:
    duration = move_time(360, 30, 180) + 2 * LOCK  # 12.2 s: far beyond the 1 s reply timeout
    polls = [(b"?", status("Run", 10.0 * k)) for k in range(13)]
    with connected([(b"G1F30\n", OK)] + [(b"G1X360\n", OK, duration)] + polls + [(b"?", status("Idle", 360))],
                   poll_interval=1.0) as board:
        board.connect()
        board.set_speed(30)
        board.move_to(360)


def test_move_to_negative_running_total() -> None:
    with connected([(b"G1X-720\n", OK, 4.1), (b"?", status("Run", 0)), (b"?", status("Idle", -720))],
                   poll_interval=5.0) as board:
        board.connect()
        board.move_to(-720)


def test_move_never_done_is_a_stuck_motor_after_the_computed_deadline() -> None:
    polls = [(b"?", status("Run", 1.0))] * 40
    with pytest.raises(ProtocolMismatch):  # the script is not used up: fine, the error is what counts
        with connected([(b"G1X90\n", b"")] + polls, poll_interval=0.1) as board:
            board.connect()
            t0 = board.clock.now()
            with pytest.raises(MotorStuckError, match=r"not there .* after 'G1X90' \(a 1\.41 s move at 180 deg/s.*"
                                                      r"no ok\); last status Run at 1\.000 deg"):
                board.move_to(90)
            allowed = 1.25 * move_time(90, 180, 180) + board.move_margin
            assert allowed <= board.clock.now() - t0 <= allowed + 0.01


def test_lost_reply_with_the_table_there_is_a_timeout_not_a_stuck_motor() -> None:
    polls = [(b"?", status("Idle", 90.0))] * 40
    with pytest.raises(ProtocolMismatch):
        with connected([(b"G1X90\n", b"")] + polls, poll_interval=0.1) as board:
            board.connect()
            with pytest.raises(BoardTimeoutError, match="although the table is Idle at the target") as info:
                board.move_to(90)
            assert not isinstance(info.value, MotorStuckError)


def test_move_idle_elsewhere_is_an_error() -> None:
    with connected([(b"G1X90\n", OK), (b"?", status("Idle", 45.0))]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match=r"Idle at 45\.000 deg .*expected 90\.0000 deg"):
            board.move_to(90)


@pytest.mark.parametrize(("reply", "error", "message"), [
    (status("Alarm", 3.0), BoardAlarmError, "G1X10"),
    (HELLO, BoardResetError, "reset itself"),
    (b"<Door,MPos:0.000,0,0>\r\n", UnexpectedReplyError, "Door"),
    (b"error: Undefined feed rate\r\n", FirmwareError, "Undefined feed rate"),
])
def test_move_errors(reply: bytes, error: type[Exception], message: str) -> None:
    with connected([(b"G1X10\n", reply), (b"?", b"")]) as board:  # the driver asks ? at once
        board.connect()
        with pytest.raises(error, match=message):
            board.move_to(10)


def test_status_probe_and_zero() -> None:
    script = [(b"?", status("Run", 10.0)), (b"?", status("Idle", 12.5))]
    with expected_protocol(HorusBoard, script, poll_interval=0.1) as board:
        assert board.probe() == BoardProbe(state="Idle", position_deg=12.5, hello_seen=False)
    with connected([(b"?", status("Idle", 0.0)), (b"G50\n", OK)]) as board:
        board.connect()
        assert board.status() == BoardStatus(state="Idle", position_deg=0.0)
        board.zero()


def test_probe_notes_a_hello_and_asks_again() -> None:
    # an Arduino that reset as the port opened: the first ? is lost in the bootloader, the hello follows
    script = [(b"?", HELLO, 2.0), (b"?", status("Idle", 0.0))]
    with expected_protocol(HorusBoard, script) as board:
        assert board.probe() == BoardProbe(state="Idle", position_deg=0.0, hello_seen=True)


def test_probe_of_a_silent_port_names_the_baud_rates() -> None:
    with expected_protocol(HorusBoard, [(b"?", b"")], hello_timeout=1.0) as board:
        with pytest.raises(BoardTimeoutError, match=r"no status reply to '\?' within 1 s .*--baud 19200"):
            board.probe()


# ---------------------------------------------------------------- shutdown and failures


def test_close_switches_every_laser_and_the_motor_off() -> None:
    with connected(CLOSE) as board:
        board.connect()
        board.close()
        board.close()  # idempotent: nothing more sent
        with pytest.raises(BoardError, match="closed"):
            board.motor_on()


def test_context_manager_connects_and_closes() -> None:
    with expected_protocol(HorusBoard, CONNECT + [(b"M71T2\n", OK)] + CLOSE) as driver:
        with driver as board:
            board.laser_on(2)
        assert board.port.is_open  # the caller opened it, the caller closes it


def test_error_reply_raises_firmware_error_with_text_and_command() -> None:
    with connected([(b"G1F90\n", b"error: Unsupported command\r\n")]) as board:
        board.connect()
        with pytest.raises(FirmwareError, match=r"'error: Unsupported command' to 'G1F90'"):
            board.set_speed(90)
        assert board.speed == 180.0


def test_silence_raises_timeout_naming_port_and_command() -> None:
    with connected([(b"M17\n", b"")]) as board:
        board.connect()
        with pytest.raises(BoardTimeoutError, match=r"script://board: no reply to 'M17'"):
            board.motor_on()


def test_partial_line_is_reported_in_the_timeout() -> None:
    with connected([(b"M17\n", b"o")]) as board:
        board.connect()
        with pytest.raises(BoardTimeoutError, match=r"got b'o' without a line end"):
            board.motor_on()


@pytest.mark.parametrize("reply", [b"okay\r\n", b"<Idle,MPos:0.000,0.000,0.000>\r\n", b"42\r\nok\r\n"])
def test_unexpected_reply(reply: bytes) -> None:
    with connected([(b"M17\n", reply)]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match="expected 'ok' to 'M17'"):
            board.motor_on()


def test_garbage_bytes_raise_unexpected_reply_naming_the_baud_rate() -> None:
    with connected([(b"M71T1\n", b"\xfe\x91\x13ok\r\n")]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match=r"unreadable bytes .*'M71T1' .*--baud"):
            board.laser_on(1)


def test_hello_mid_scan_raises_reset_error() -> None:
    with connected([(b"M71T1\n", HELLO)]) as board:
        board.connect()
        with pytest.raises(BoardResetError, match=r"reset itself .*'M71T1'"):
            board.laser_on(1)


def test_alarm_line_raises_alarm_error() -> None:
    with connected([(b"M17\n", b"ALARM: Hard/soft limit\r\n")]) as board:
        board.connect()
        with pytest.raises(BoardAlarmError, match="Hard/soft limit"):
            board.motor_on()


def test_light_sensor_without_number() -> None:
    with connected([(b"M50T0\n", b"ok\r\n")]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match="one integer line"):
            board.light_sensor()


def test_disconnect_raises_and_close_reports_lasers_unconfirmed() -> None:
    with connected([(b"M71T1\n", OK), (b"G1X90\n", OK)], disconnect_at=len(CONNECT) + 1) as board:
        board.connect()
        board.laser_on(1)
        with pytest.raises(BoardDisconnectedError, match=r"link lost sending 'G1X90'"):
            board.move_to(90)
        with pytest.raises(BoardError, match=r"could not confirm lasers and motor off .*255 s"):
            board.close()
        board.port.done = len(board.port.pairs)  # the G1X90 pair was never reached


@pytest.mark.parametrize("call", [
    lambda b: b.laser_on(0), lambda b: b.laser_on(5), lambda b: b.laser_off(True),
    lambda b: b.set_speed(0), lambda b: b.set_speed(float("nan")), lambda b: b.set_acceleration(-1),
    lambda b: b.move_to(float("inf")), lambda b: b.light_sensor(8),
])
def test_bad_arguments_send_nothing(call) -> None:
    with connected([]) as board:
        board.connect()
        with pytest.raises(BoardArgumentError):
            call(board)


def test_close_after_an_error_resets_the_board_first() -> None:
    with connected([
        (b"M71T1\n", b""),  # reply lost: the board's state is now unknown
        (b"\x18", b"ok\r\n" + HELLO),
        (b"?", status("Idle", 0)),
    ] + CLOSE) as board:
        board.connect()
        with pytest.raises(BoardTimeoutError):
            board.laser_on(1)
        board.close()


def test_close_after_an_aborted_move_unlocks_the_alarm() -> None:
    # mc_reset during motion: ALARM, then the waiting G1's ok, then the hello (motion_control.c, report.c)
    with connected([
        (b"G1X90\n", b""), (b"?", status("Alarm", 10.0)),
        (b"\x18", b"ok\r\n" + HELLO + b"['$H'|'$X' to unlock]\r\n"),
        (b"?", status("Alarm", 10.0)),
        (b"$X\n", b"[Caution: Unlocked]\r\nok\r\n"),
    ] + CLOSE) as board:
        board.connect()
        with pytest.raises(BoardAlarmError):
            board.move_to(90)
        board.close()


def test_close_reports_a_laser_that_did_not_confirm() -> None:
    with connected([(b"M70T1\n", b"error: Alarm lock\r\n")] + CLOSE[1:]) as board:
        board.connect()
        with pytest.raises(BoardError, match=r"M70T1: .*Alarm lock"):
            board.close()


def test_context_manager_keeps_the_original_error_when_close_fails(caplog: pytest.LogCaptureFixture) -> None:
    script = CONNECT + [(b"M17\n", b"error: Unsupported command\r\n")]
    with expected_protocol(HorusBoard, script, disconnect_at=len(CONNECT) + 1) as driver:
        with caplog.at_level(logging.ERROR, logger="lasersurf.acquisition.board"):
            with pytest.raises(FirmwareError):
                with driver as board:
                    board.motor_on()
    assert "could not confirm lasers and motor off" in caplog.text


def test_context_manager_raises_close_failure_when_nothing_else_failed() -> None:
    with expected_protocol(HorusBoard, CONNECT + [(b"M70T1\n", b"")] + CLOSE[1:], reply_timeout=0.5) as driver:
        with pytest.raises(BoardError, match="could not confirm"):
            with driver:
                pass


# ---------------------------------------------------------------- real board (opt-in)


@pytest.mark.hardware
def test_real_board_handshake_move_and_lasers(request: pytest.FixtureRequest) -> None:
    """Needs ``--port`` (a device such as /dev/ttyUSB0, or any pyserial URL)."""
    from lasersurf import simulators  # noqa: F401  (lets --port take a sim:// URL for a rehearsal)
    from lasersurf.acquisition.board import open_board

    url = request.config.getoption("--port")
    with open_board(url, board="auto") as board:
        board.motor_on()
        board.laser_on(1)
        board.move_by(90)
        board.move_by(-90)
        assert board.angle_deg == 0.0
        if board.dialect == "horus":
            assert board.version == "0.2" and 0 <= board.light_sensor() <= 1023


def test_commands_from_two_threads_run_one_at_a_time() -> None:
    # a second thread asking for the status while a move waits for its ok gets its turn after the move
    import threading

    duration = move_time(90, 180, 180)
    with connected([(b"G1X90\n", OK, duration), (b"?", status("Run", 1.0)), (b"?", status("Idle", 90.0)),
                    (b"?", status("Idle", 90.0))], poll_interval=5.0) as board:
        board.connect()
        seen = []
        mover = threading.Thread(target=board.move_to, args=(90,))
        mover.start()
        while board.port.done <= len(CONNECT):  # until the mover has sent G1X90 (it holds the lock then)
            pass
        seen.append(board.status())  # waits for the move: its ? would otherwise take the move's replies
        mover.join()
        assert seen == [BoardStatus(state="Idle", position_deg=90.0)]
