"""The horus-fw driver against the mock board: moves end only once the table is there, and each
injected fault gives its specific error and leaves the lasers off."""

from __future__ import annotations

import pytest

from lasersurf import simulators  # noqa: F401  (registers sim://)
from lasersurf.acquisition.board import (
    BoardDisconnectedError,
    BoardError,
    BoardResetError,
    BoardTimeoutError,
    HorusBoard,
    MotorStuckError,
    OldFirmwareError,
    UnexpectedReplyError,
    WrongFirmwareError,
    move_time,
    open_board,
)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.board import mock_port
from lasersurf.simulators.firmware import STEPS_PER_REV, Faults

STEP = 360.0 / STEPS_PER_REV


def session(faults: Faults | None = None, **options: object) -> tuple[HorusBoard, VirtualClock]:
    clock = VirtualClock()
    port = mock_port(clock=clock, faults=faults, **options)  # opening it resets the board (an Arduino)
    return HorusBoard(port, clock=clock), clock


def test_full_turn_each_move_reported_only_after_the_table_arrived() -> None:
    board, clock = session()
    firmware = board.port.firmware
    with board:
        board.motor_on()
        board.laser_on(1)
        for k in range(1, 9):
            sent_at = clock.now()
            board.move_by(45)
            state = firmware.table_state()
            assert clock.now() >= sent_at + move_time(45, 180, 180)
            assert state.angle_deg == pytest.approx(45 * k) and not state.moving
            assert state.lasers_on == {1} and state.motor_enabled
    state = firmware.table_state()
    assert state.angle_deg == 360.0 and state.lasers_on == frozenset() and not state.motor_enabled


def test_speed_and_acceleration_reach_the_board() -> None:
    board, clock = session()
    with board:
        board.set_speed(30)
        board.set_acceleration(60)
        sent_at = clock.now()
        board.move_to(90)
        # horus-fw answers after the move plus two idle delays of 25 ms (stepper.c st_go_idle)
        assert clock.now() - sent_at >= move_time(90, 30, 60) + 0.05 - 1e-6
        assert clock.now() - sent_at <= move_time(90, 30, 60) + 0.05 + board.poll_interval


def test_fractional_angles_land_on_whole_steps() -> None:
    board, _ = session()
    with board:
        board.move_to(0.1)
        assert board.port.firmware.table_state().angle_deg == pytest.approx(STEP)
        board.move_to(-10)
        assert board.port.firmware.table_state().angle_deg == pytest.approx(round(-10 / STEP) * STEP)


def test_light_sensor_through_the_mock() -> None:
    board, _ = session()
    with board:
        dark = board.light_sensor()
        board.laser_on(3)
        assert board.light_sensor() > dark


def test_open_board_from_url_owns_and_closes_the_port() -> None:
    board = open_board("sim://horus?clock=virtual", timeout=1.0)
    assert board.version == "0.2" and board.clock is board.port.firmware.clock
    board.laser_on(2)
    board.move_to(30)
    board.close()
    assert not board.port.is_open
    assert board.port.firmware.table_state().lasers_on == frozenset()


@pytest.mark.parametrize(("name", "error"), [("Horus%200.1", OldFirmwareError), ("Grbl%200.9j", WrongFirmwareError)])
def test_open_board_rejects_other_firmware(name: str, error: type[Exception]) -> None:
    with pytest.raises(error):
        open_board(f"sim://horus?clock=virtual&firmware={name}")


def test_open_board_wrong_baud_rate_reads_garbage_and_names_the_option() -> None:
    with pytest.raises(WrongFirmwareError, match=r"wrong baud rate: horus-fw runs at 115200.*check --baud"):
        open_board("sim://horus?clock=virtual", baudrate=19200)


def test_open_board_bluetooth_build_at_its_baud_rate() -> None:
    board = open_board("sim://horus?clock=virtual&baud=19200", baudrate=19200)
    assert board.version == "0.2"
    board.close()


def test_open_board_bad_url() -> None:
    with pytest.raises(BoardError, match="cannot open board port"):
        open_board("sim://horus?clock=sundial")


def test_small_latency_is_tolerated() -> None:
    board, clock = session(Faults(latency=0.05))
    with board:
        board.laser_on(1)
        board.move_to(90)
        assert board.port.firmware.table_state().angle_deg == 90.0


# connect sends 3 lines ($$, G1F, G50: the board has $120=180 already); the scenario then sends
# M17 (4), M71T1 (5), G1X90 (6), M71T2 (7), G1X180 (8): faults hit line 7 while laser 1 is on.
def scenario(board: HorusBoard) -> None:
    with board:
        board.motor_on()
        board.laser_on(1)
        board.move_to(90)
        board.laser_on(2)
        board.move_to(180)


@pytest.mark.parametrize(("faults", "reset", "error", "message"), [
    (Faults(latency=1.0), True, BoardTimeoutError, r"sim://horus: no hello within 3 s after Ctrl-X"),
    (Faults(latency=2.5), False, BoardTimeoutError, r"sim://horus: no reply to .*Ctrl-X"),
    (Faults(drop=7), True, BoardTimeoutError, r"sim://horus: no reply to 'M71T2'"),
    (Faults(garbage=7, seed=1), True, UnexpectedReplyError, r"'M71T2'"),
    (Faults(reset=7), True, BoardResetError, r"reset itself .*'M71T2'"),
    (Faults(stuck=1), True, MotorStuckError, r"not there .*'G1X90'"),
])
def test_each_fault_gives_its_error_and_leaves_lasers_off(faults: Faults, reset: bool, error: type[Exception],
                                                          message: str) -> None:
    board, clock = session(faults, auto_reset=reset)
    with pytest.raises(error, match=message):
        scenario(board)
    state = board.port.firmware.table_state()
    assert state.lasers_on == frozenset() and not state.motor_enabled
    assert board.port.firmware.connected


def test_stuck_motor_close_unlocks_the_alarm_and_switches_off() -> None:
    board, clock = session(Faults(stuck=1))
    with pytest.raises(MotorStuckError):
        scenario(board)
    assert board.port.write(b"?") == 1 and board.port.readline().startswith(b"<Idle,")


def test_disconnect_gives_its_error_and_the_firmware_timer_switches_lasers_off(
        caplog: pytest.LogCaptureFixture) -> None:
    board, clock = session(Faults(disconnect=7))
    with pytest.raises(BoardDisconnectedError, match=r"link lost .*'M71T2'"):
        scenario(board)
    assert "could not confirm lasers and motor off" in caplog.text  # close() could not reach it
    firmware = board.port.firmware
    assert firmware.table_state().lasers_on == {1}
    assert firmware.table_state(clock.now() + 255).lasers_on == frozenset()


def test_a_full_turn_at_30_deg_per_s_is_no_timeout_on_the_faithful_mock() -> None:
    # horus-fw answers G1X360 only after the 12.2 s move: the deadline comes from the motion model
    board, clock = session()
    with board:
        board.motor_on()
        board.set_speed(30)
        sent_at = clock.now()
        board.move_to(360)
        assert clock.now() - sent_at >= move_time(360, 30, 180)
        assert board.port.firmware.table_state().angle_deg == 360.0


def test_plain_grbl_answering_on_queue_works_too() -> None:
    board, clock = session(sync_lines=False)  # the ok comes as soon as the move is queued
    with board:
        board.motor_on()
        sent_at = clock.now()
        board.move_to(180)
        assert clock.now() - sent_at >= move_time(180, 180, 180)
        assert board.port.firmware.table_state().angle_deg == 180.0
