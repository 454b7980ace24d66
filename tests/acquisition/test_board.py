"""Byte-exact tests of the horus-fw driver against a scripted serial port (no simulator)."""

from __future__ import annotations

import logging
import math

import pytest
import serial
from serial.serialutil import SerialBase

from lasersurf.acquisition.board import (
    Board,
    BoardAlarmError,
    BoardArgumentError,
    BoardDisconnectedError,
    BoardError,
    BoardResetError,
    BoardTimeoutError,
    FirmwareError,
    HorusBoard,
    MotorStuckError,
    OldFirmwareError,
    UnexpectedReplyError,
    WrongFirmwareError,
    format_number,
    move_time,
)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.acquisition.errors import AcquisitionError

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"
OK = b"ok\r\n"


def status(state: str, x: float) -> bytes:
    pos = f"{x:.3f},0.000,0.000"
    return f"<{state},MPos:{pos},WPos:{pos}>\r\n".encode()


CONNECT = [
    (b"\x18\r\n", HELLO),
    (b"?", status("Idle", 0)),
    (b"G1F180\n", OK),
    (b"$120=180\n", OK),
    (b"G50\n", OK),
]
CLOSE = [(b"M70T1\n", OK), (b"M70T2\n", OK), (b"M70T3\n", OK), (b"M70T4\n", OK), (b"M18\n", OK)]


class ScriptedPort(SerialBase):
    """A serial port that expects exact bytes and answers with scripted bytes.

    Each (sent, reply) pair: once the host has written exactly ``sent``, ``reply`` becomes
    readable. Bytes that differ from the script fail the test at once. ``disconnect_at`` makes
    the port raise like an unplugged device when the pair with that index is due.
    """

    def __init__(self, script: list[tuple[bytes, bytes]], *, disconnect_at: int | None = None) -> None:
        self.script = list(script)
        self.done = 0
        self.sent = bytearray()
        self.rx = bytearray()
        self.disconnect_at = disconnect_at
        super().__init__(timeout=0)
        self.port = "script://board"
        self.is_open = True

    def _gone(self) -> bool:
        return self.disconnect_at is not None and self.done >= self.disconnect_at

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def write(self, data: bytes) -> int:
        if self._gone():
            raise serial.SerialException("write failed: [Errno 5] Input/output error")
        self.sent += data
        while self.sent:
            assert self.done < len(self.script), f"unscripted bytes sent: {bytes(self.sent)!r}"
            expected, reply = self.script[self.done]
            if len(self.sent) < len(expected):
                assert expected.startswith(bytes(self.sent)), f"sent {bytes(self.sent)!r}, script expects {expected!r}"
                break
            assert bytes(self.sent[: len(expected)]) == expected, (
                f"sent {bytes(self.sent)!r}, script expects {expected!r}")
            del self.sent[: len(expected)]
            self.rx += reply
            self.done += 1
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if self._gone() and not self.rx:
            raise serial.SerialException("device reports readiness to read but returned no data")
        data = bytes(self.rx[:size])
        del self.rx[:size]
        return data

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def reset_output_buffer(self) -> None:
        pass

    def assert_done(self) -> None:
        assert self.done == len(self.script), f"script not finished: next expected {self.script[self.done][0]!r}"
        assert not self.sent, f"unmatched bytes sent: {bytes(self.sent)!r}"


def make(script: list[tuple[bytes, bytes]], **kwargs: object) -> tuple[HorusBoard, ScriptedPort, VirtualClock]:
    clock = VirtualClock()
    port = ScriptedPort(script, **kwargs)  # type: ignore[arg-type]
    return HorusBoard(port, clock=clock, reply_timeout=1.0, hello_timeout=2.0), port, clock


def connected(script: list[tuple[bytes, bytes]], **kwargs: object) -> tuple[HorusBoard, ScriptedPort, VirtualClock]:
    board, port, clock = make(CONNECT + script, **kwargs)
    board.connect()
    return board, port, clock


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


def test_driver_satisfies_board_protocol() -> None:
    board, _, _ = make([])
    assert isinstance(board, Board)


def test_errors_share_the_acquisition_root() -> None:
    for error in (BoardTimeoutError, MotorStuckError, FirmwareError, WrongFirmwareError, OldFirmwareError,
                  UnexpectedReplyError, BoardResetError, BoardDisconnectedError, BoardAlarmError):
        assert issubclass(error, BoardError) and issubclass(error, AcquisitionError)
    assert issubclass(BoardArgumentError, ValueError)


# ---------------------------------------------------------------- hello


def test_hello_recognised_then_speed_acceleration_origin() -> None:
    board, port, _ = make(CONNECT)
    board.connect()
    port.assert_done()
    assert board.version == "0.2" and board.angle_deg == 0.0


def test_hello_skips_stale_lines_before_it() -> None:
    board, port, _ = make([(b"\x18\r\n", b"ok\r\n<Run,MPos:1.000,0,0>\r\n" + HELLO)] + CONNECT[1:])
    board.connect()
    port.assert_done()


def test_connect_applies_configured_speed_and_acceleration() -> None:
    clock = VirtualClock()
    port = ScriptedPort([(b"\x18\r\n", HELLO), (b"?", status("Idle", 0)), (b"G1F45.5\n", OK),
                         (b"$120=90\n", OK), (b"G50\n", OK)])
    HorusBoard(port, clock=clock, speed=45.5, acceleration=90).connect()
    port.assert_done()


def test_hello_old_firmware_rejected() -> None:
    board, port, _ = make([(b"\x18\r\n", b"\r\nHorus 0.1 ['$' for help]\r\n")])
    with pytest.raises(OldFirmwareError, match=r"old firmware .*Horus 0\.1.*flash horus-fw 0\.2"):
        board.connect()
    port.assert_done()


@pytest.mark.parametrize("hello", [b"\r\nGrbl 0.9j ['$' for help]\r\n", b"\r\nHorus 0.3 ['$' for help]\r\n"])
def test_hello_wrong_firmware_rejected(hello: bytes) -> None:
    board, port, _ = make([(b"\x18\r\n", hello)])
    with pytest.raises(WrongFirmwareError) as info:
        board.connect()
    assert not isinstance(info.value, OldFirmwareError)
    assert "expected" in str(info.value) and hello.strip().decode() in str(info.value)
    port.assert_done()


def test_hello_from_another_device_is_wrong_firmware() -> None:
    board, _, _ = make([(b"\x18\r\n", b"Marlin 2.1 ready\r\n")])
    with pytest.raises(WrongFirmwareError, match="no horus-fw hello.*Marlin"):
        board.connect()


def test_hello_silence_is_a_timeout_naming_the_port() -> None:
    board, port, clock = make([(b"\x18\r\n", b"")])
    with pytest.raises(BoardTimeoutError, match=r"script://board: no hello within 2 s after Ctrl-X"):
        board.connect()
    assert clock.now() >= 2.0


def test_hello_with_alarm_lock_is_unlocked() -> None:
    board, port, _ = make([
        (b"\x18\r\n", b"ALARM: Abort during cycle\r\n" + HELLO + b"['$H'|'$X' to unlock]\r\n"),
        (b"?", status("Alarm", 12.5)),
        (b"$X\n", b"[Caution: Unlocked]\r\nok\r\n"),
    ] + CONNECT[2:])
    board.connect()
    port.assert_done()


def test_a_wrong_firmware_is_not_sent_shutdown_commands() -> None:
    board, port, _ = make([(b"\x18\r\n", b"\r\nGrbl 0.9j ['$' for help]\r\n")])
    with pytest.raises(WrongFirmwareError):
        board.connect()
    board.close()  # nothing more scripted: any byte sent would fail the test
    port.assert_done()


# ---------------------------------------------------------------- every command


@pytest.mark.parametrize(("call", "sent"), [
    (lambda b: b.set_speed(90), b"G1F90\n"),
    (lambda b: b.set_acceleration(45.25), b"$120=45.25\n"),
    (lambda b: b.motor_on(), b"M17\n"),
    (lambda b: b.motor_off(), b"M18\n"),
    (lambda b: b.laser_on(1), b"M71T1\n"),
    (lambda b: b.laser_on(4), b"M71T4\n"),
    (lambda b: b.laser_off(2), b"M70T2\n"),
    (lambda b: b.laser_off(3), b"M70T3\n"),
])
def test_command_bytes(call, sent: bytes) -> None:
    board, port, _ = connected([(sent, OK)])
    call(board)
    port.assert_done()


def test_speed_and_acceleration_are_remembered_for_move_deadlines() -> None:
    board, port, _ = connected([(b"G1F10\n", OK), (b"$120=5\n", OK)])
    board.set_speed(10)
    board.set_acceleration(5)
    assert (board.speed, board.acceleration) == (10.0, 5.0)
    port.assert_done()


def test_light_sensor_reads_the_integer_line_before_ok() -> None:
    board, port, _ = connected([(b"M50T0\n", b"512\r\nok\r\n"), (b"M50T3\n", b"7\r\nok\r\n")])
    assert board.light_sensor() == 512
    assert board.light_sensor(3) == 7
    port.assert_done()


def test_move_polls_status_until_idle_at_target() -> None:
    board, port, clock = connected([
        (b"G1X90\n", OK),
        (b"?", status("Run", 0.0)),
        (b"?", status("Run", 45.0)),
        (b"?", status("Idle", 90.0)),
        (b"G1X89.8875\n", OK),
        (b"?", status("Idle", 89.888)),
    ])
    board.move_to(90)
    assert clock.now() == pytest.approx(2 * board.poll_interval)
    board.move_by(-0.1125)
    assert board.angle_deg == pytest.approx(89.8875)
    port.assert_done()


def test_move_to_negative_running_total() -> None:
    board, port, _ = connected([(b"G1X-720\n", OK), (b"?", status("Queue", 0)), (b"?", status("Idle", -720))])
    board.move_to(-720)
    port.assert_done()


def test_close_switches_every_laser_and_the_motor_off() -> None:
    board, port, _ = connected(CLOSE)
    board.close()
    board.close()  # idempotent: nothing more sent
    port.assert_done()
    with pytest.raises(BoardError, match="closed"):
        board.motor_on()


def test_context_manager_connects_and_closes() -> None:
    port = ScriptedPort(CONNECT + [(b"M71T2\n", OK)] + CLOSE)
    with HorusBoard(port, clock=VirtualClock()) as board:
        board.laser_on(2)
    port.assert_done()
    assert port.is_open  # the caller opened it, the caller closes it


# ---------------------------------------------------------------- error paths


def test_error_reply_raises_firmware_error_with_text_and_command() -> None:
    board, _, _ = connected([(b"G1F90\n", b"error: Unsupported command\r\n")])
    with pytest.raises(FirmwareError, match=r"'error: Unsupported command' to 'G1F90'"):
        board.set_speed(90)
    assert board.speed == 180.0


def test_silence_raises_timeout_naming_port_and_command() -> None:
    board, _, clock = connected([(b"M17\n", b"")])
    with pytest.raises(BoardTimeoutError, match=r"script://board: no reply to 'M17'"):
        board.motor_on()
    assert clock.now() >= 1.0


def test_partial_line_is_reported_in_the_timeout() -> None:
    board, _, _ = connected([(b"M17\n", b"o")])
    with pytest.raises(BoardTimeoutError, match=r"got b'o' without a line end"):
        board.motor_on()


@pytest.mark.parametrize("reply", [b"okay\r\n", b"<Idle,MPos:0.000,0.000,0.000>\r\n", b"42\r\nok\r\n"])
def test_unexpected_reply(reply: bytes) -> None:
    board, _, _ = connected([(b"M17\n", reply)])
    with pytest.raises(UnexpectedReplyError, match="expected 'ok' to 'M17'"):
        board.motor_on()


def test_garbage_bytes_raise_unexpected_reply() -> None:
    board, _, _ = connected([(b"M71T1\n", b"\xfe\x91\x13ok\r\n")])
    with pytest.raises(UnexpectedReplyError, match=r"unreadable bytes .*'M71T1'"):
        board.laser_on(1)


def test_hello_mid_scan_raises_reset_error() -> None:
    board, _, _ = connected([(b"M71T1\n", HELLO)])
    with pytest.raises(BoardResetError, match=r"reset itself .*'M71T1'"):
        board.laser_on(1)


def test_alarm_line_raises_alarm_error() -> None:
    board, _, _ = connected([(b"M17\n", b"ALARM: Hard/soft limit\r\n")])
    with pytest.raises(BoardAlarmError, match="Hard/soft limit"):
        board.motor_on()


def test_alarm_status_during_move() -> None:
    board, _, _ = connected([(b"G1X10\n", OK), (b"?", status("Alarm", 3.0))])
    with pytest.raises(BoardAlarmError, match="G1X10"):
        board.move_to(10)


def test_status_reset_during_move() -> None:
    board, _, _ = connected([(b"G1X10\n", OK), (b"?", HELLO)])
    with pytest.raises(BoardResetError):
        board.move_to(10)


def test_move_idle_elsewhere_is_an_error() -> None:
    board, _, _ = connected([(b"G1X90\n", OK), (b"?", status("Idle", 45.0))])
    with pytest.raises(UnexpectedReplyError, match=r"Idle at 45\.000 deg .*expected 90\.0000 deg"):
        board.move_to(90)


def test_move_never_idle_is_a_stuck_motor_after_the_computed_deadline() -> None:
    polls = 200
    board, _, clock = connected([(b"G1X90\n", OK)] + [(b"?", status("Run", 1.0))] * polls)
    with pytest.raises(MotorStuckError, match=r"not Idle .* after 'G1X90' \(a 1\.41 s move at 180 deg/s"):
        board.move_to(90)
    deadline = 1.5 * move_time(90, 180, 180) + board.move_margin
    assert deadline <= clock.now() <= deadline + board.poll_interval + 1e-9


def test_unknown_status_state() -> None:
    board, _, _ = connected([(b"G1X1\n", OK), (b"?", b"<Door,MPos:0.000,0,0>\r\n")])
    with pytest.raises(UnexpectedReplyError, match="Door"):
        board.move_to(1)


def test_light_sensor_without_number() -> None:
    board, _, _ = connected([(b"M50T0\n", b"ok\r\n")])
    with pytest.raises(UnexpectedReplyError, match="one integer line"):
        board.light_sensor()


def test_disconnect_raises_and_close_reports_lasers_unconfirmed() -> None:
    board, port, _ = connected([(b"M71T1\n", OK), (b"G1X90\n", OK)], disconnect_at=len(CONNECT) + 1)
    board.laser_on(1)
    with pytest.raises(BoardDisconnectedError, match=r"link lost sending 'G1X90'"):
        board.move_to(90)
    with pytest.raises(BoardError, match=r"could not confirm lasers and motor off .*255 s"):
        board.close()


@pytest.mark.parametrize("call", [
    lambda b: b.laser_on(0), lambda b: b.laser_on(5), lambda b: b.laser_off(True),
    lambda b: b.set_speed(0), lambda b: b.set_speed(float("nan")), lambda b: b.set_acceleration(-1),
    lambda b: b.move_to(float("inf")), lambda b: b.light_sensor(8),
])
def test_bad_arguments_send_nothing(call) -> None:
    board, port, _ = connected([])
    with pytest.raises(BoardArgumentError):
        call(board)
    port.assert_done()


def test_close_after_an_error_resets_the_board_first() -> None:
    board, port, _ = connected([
        (b"M71T1\n", b""),  # reply lost: the board's state is now unknown
        (b"\x18\r\n", b"ok\r\n" + HELLO),
        (b"?", status("Idle", 0)),
    ] + CLOSE)
    with pytest.raises(BoardTimeoutError):
        board.laser_on(1)
    board.close()
    port.assert_done()


def test_close_after_an_aborted_move_unlocks_the_alarm() -> None:
    board, port, _ = connected([
        (b"G1X90\n", OK), (b"?", status("Alarm", 10.0)),
        (b"\x18\r\n", HELLO + b"['$H'|'$X' to unlock]\r\n"),
        (b"?", status("Alarm", 10.0)),
        (b"$X\n", b"[Caution: Unlocked]\r\nok\r\n"),
    ] + CLOSE)
    with pytest.raises(BoardAlarmError):
        board.move_to(90)
    board.close()
    port.assert_done()


def test_close_reports_a_laser_that_did_not_confirm() -> None:
    board, _, _ = connected([(b"M70T1\n", b"error: Alarm lock\r\n")] + CLOSE[1:])
    with pytest.raises(BoardError, match=r"M70T1: .*Alarm lock"):
        board.close()


def test_context_manager_keeps_the_original_error_when_close_fails(caplog: pytest.LogCaptureFixture) -> None:
    port = ScriptedPort(CONNECT + [(b"M17\n", b"error: Unsupported command\r\n")], disconnect_at=len(CONNECT) + 1)
    with caplog.at_level(logging.ERROR, logger="lasersurf.acquisition.board"):
        with pytest.raises(FirmwareError):
            with HorusBoard(port, clock=VirtualClock()) as board:
                board.motor_on()
    assert "could not confirm lasers and motor off" in caplog.text


def test_context_manager_raises_close_failure_when_nothing_else_failed() -> None:
    port = ScriptedPort(CONNECT + [(b"M70T1\n", b"")] + CLOSE[1:])
    with pytest.raises(BoardError, match="could not confirm"):
        with HorusBoard(port, clock=VirtualClock(), reply_timeout=0.5):
            pass


# ---------------------------------------------------------------- real board (opt-in)


@pytest.mark.hardware
def test_real_board_handshake_move_and_lasers(request: pytest.FixtureRequest) -> None:
    """Needs ``--port`` (a device such as /dev/ttyUSB0, or any pyserial URL)."""
    from lasersurf import simulators  # noqa: F401  (lets --port take a sim:// URL for a rehearsal)
    from lasersurf.acquisition.board import open_board

    url = request.config.getoption("--port")
    with open_board(url) as board:
        assert board.version == "0.2"
        board.motor_on()
        board.laser_on(1)
        board.move_by(90)
        board.move_by(-90)
        assert board.angle_deg == 0.0
        assert 0 <= board.light_sensor() <= 1023
