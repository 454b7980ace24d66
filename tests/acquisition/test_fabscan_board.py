"""Byte-exact tests of the FabScan driver with ``expected_protocol``, and the driver on the mock.

The board's side is what FabScanPi-Firmware v.20190211 sends (tests/simulators/test_fabscan_firmware.py
says where in its source): the echo of every byte, the output, the prompt ``>\\r\\n``.
"""

from __future__ import annotations

import pytest

from lasersurf import simulators  # noqa: F401  (registers sim://)
from lasersurf.acquisition.board import (
    Board,
    BoardArgumentError,
    BoardError,
    BoardProbe,
    BoardStatus,
    MotorStuckError,
    UnexpectedReplyError,
    UnsupportedError,
    WrongFirmwareError,
    open_board,
)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.acquisition.expected_protocol import DTR_PULSE, ScriptedPort, expected_protocol
from lasersurf.acquisition.fabscan_board import FabScanBoard
from lasersurf.simulators.board import mock_port

P = b">\r\n"
CONNECT = [(b"\n", b"\n" + P), (b"M200\n", b"M200\nv.20190211\r\n" + P)]
CLOSE = [(b"M22\n", b"M22\n" + P), (b"M20\n", b"M20\n" + P), (b"M18\n", b"M18\n" + P)]


def connected(script: list, **options: object):
    return expected_protocol(FabScanBoard, CONNECT + script, **options)


def test_driver_satisfies_the_board_protocol() -> None:
    board = FabScanBoard(ScriptedPort([]))
    assert isinstance(board, Board) and board.dialect == "fabscan" and board.lasers == (1, 2)
    assert board.steps_per_rev == 3200 and board.max_speed == 225.0


def test_connect_waits_for_the_prompt_of_a_booting_board_then_checks_the_version() -> None:
    # the first empty lines are lost in the bootloader; the driver sends one every 0.5 s until a prompt
    script = [(b"\n", b""), (b"\n", b""), (b"\n", b""), (b"\n", b""), (b"\n", b"\n" + P)] + CONNECT[1:]
    with expected_protocol(FabScanBoard, script) as board:
        board.connect()
        assert board.version == "v.20190211" and board.clock.now() >= 2.0


def test_another_device_is_wrong_firmware() -> None:
    with expected_protocol(FabScanBoard, [(b"\n", b"\n" + P), (b"M200\n", b"M200\n" + P)]) as board:
        with pytest.raises(WrongFirmwareError, match=r"expected a FabScan firmware version .*M200"):
            board.connect()


def test_silence_names_the_baud_rate() -> None:
    with expected_protocol(FabScanBoard, [(b"\n", b"")] * 3, hello_timeout=1.2) as board:
        with pytest.raises(BoardError, match=r"no prompt '>' within 1\.2 s .*57600 baud.*--baud"):
            board.connect()


@pytest.mark.parametrize(("call", "sent"), [
    (lambda b: b.motor_on(), b"M17"),
    (lambda b: b.motor_off(), b"M18"),
    (lambda b: b.laser_on(1), b"M21"),
    (lambda b: b.laser_off(1), b"M22"),
    (lambda b: b.laser_on(2), b"M19"),
    (lambda b: b.laser_off(2), b"M20"),
])
def test_command_bytes(call, sent: bytes) -> None:
    with connected([(sent + b"\n", sent + b"\n" + P)]) as board:
        board.connect()
        call(board)


def test_moves_are_relative_steps_at_the_set_rate_and_wait_for_the_prompt() -> None:
    # 90 deg/s at 3200 steps per turn: 800 steps/s, an interval of 1250 us; 360 deg = 3200 steps
    with connected([
        (b"M17\n", b"M17\n" + P),
        (b"G01 T3200 F800\n", b"G01 T3200 F800\n" + P, 3199 * 0.00125),
        (b"G01 T-1600 F800\n", b"G01 T-1600 F800\n" + P, 1.9),
    ]) as board:
        board.connect()
        board.motor_on()
        t0 = board.clock.now()
        board.move_to(360)
        assert board.clock.now() - t0 >= 3.99
        board.move_by(-180)
        assert board.angle_deg == 180.0


def test_long_moves_go_in_16_bit_pieces() -> None:
    with connected([
        (b"M17\n", b"M17\n" + P),
        (b"G01 T32767 F2000\n", b"G01 T32767 F2000\n" + P, 16.4),
        (b"G01 T31233 F2000\n", b"G01 T31233 F2000\n" + P, 15.7),
    ], speed=225.0) as board:
        board.connect()
        board.motor_on()
        board.move_to(7200)  # 64000 steps


def test_a_move_with_the_motor_released_is_refused_naming_the_fix() -> None:
    with connected([]) as board:
        board.connect()
        with pytest.raises(BoardArgumentError, match=r"motor is released.*call motor_on\(\)"):
            board.move_to(90)


def test_a_move_that_never_prompts_is_a_stuck_motor() -> None:
    with connected([(b"M17\n", b"M17\n" + P), (b"G01 T800 F800\n", b"G01 T800 F800\n")]) as board:
        board.connect()
        board.motor_on()
        with pytest.raises(MotorStuckError, match=r"no prompt .* after 'G01 T800 F800'"):
            board.move_to(90)


def test_echo_must_be_exact() -> None:
    with connected([(b"M17\n", b"M1\xb77\n" + P)]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match=r"unreadable bytes"):
            board.motor_on()
    with connected([(b"M17\n", b"M71\n" + P)]) as board:
        board.connect()
        with pytest.raises(UnexpectedReplyError, match=r"echoed 'M71' for 'M17'.*57600"):
            board.motor_on()


def test_what_the_firmware_cannot_do_is_refused() -> None:
    with connected([]) as board:
        board.connect()
        with pytest.raises(UnsupportedError, match="no light sensor"):
            board.light_sensor()
        with pytest.raises(UnsupportedError, match="constant rate"):
            board.set_acceleration(100)
        with pytest.raises(BoardArgumentError, match=r"1\.\.2000 steps/s \(0\.1125\.\.225 deg/s"):
            board.set_speed(300)
        with pytest.raises(BoardArgumentError, match="laser index"):
            board.laser_on(3)


def test_status_probe_zero() -> None:
    with connected([(b"\n", b"\n" + P)]) as board:
        board.connect()
        assert board.status() == BoardStatus(state="Idle", position_deg=None)
        board.zero()
        assert board.angle_deg == 0.0
    with expected_protocol(FabScanBoard, [(b"\n", b"\n" + P)]) as board:
        assert board.probe() == BoardProbe(state="unknown", position_deg=None, hello_seen=False)


def test_close_switches_off_and_resets_by_dtr_after_a_failure() -> None:
    with connected([(b"M21\n", b"")] + [(DTR_PULSE, b""), (b"\n", b"\n" + P)] + CLOSE, reply_timeout=0.5) as board:
        board.connect()
        with pytest.raises(BoardError):
            board.laser_on(1)
        board.close()
    with connected(CLOSE) as board:
        board.connect()
        board.close()
        board.close()


# ---------------------------------------------------------------- on the mock


def test_driver_on_the_mock_turns_lasers_and_table() -> None:
    clock = VirtualClock()
    board = FabScanBoard(mock_port(clock=clock, dialect="fabscan"), clock=clock)
    firmware = board.port.firmware
    with board:
        board.motor_on()
        board.laser_on(2)
        for k in range(1, 5):
            board.move_by(90)
            state = firmware.table_state()
            assert state.angle_deg == 90.0 * k and not state.moving and state.lasers_on == {2}
    assert firmware.table_state().lasers_on == frozenset() and not firmware.table_state().motor_enabled


@pytest.mark.parametrize("url", ["sim://horus?clock=virtual", "sim://fabscan?clock=virtual"])
def test_open_board_auto_chooses_by_what_answers(url: str) -> None:
    board = open_board(url, board="auto")
    assert board.dialect == url[6:url.index("?")]
    board.close()


def test_open_board_auto_finds_nothing_on_a_wrong_device() -> None:
    with pytest.raises(WrongFirmwareError, match=r"neither horus-fw nor the FabScan firmware answered .*--baud"):
        open_board("sim://horus?clock=virtual&baud=38400", board="auto", hello_timeout=1.0)
