"""The mock horus-fw firmware, bytes in and bytes out, on a virtual clock."""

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

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"
STEP = 360.0 / STEPS_PER_REV


def board(**faults: object) -> MockFirmware:
    return MockFirmware(clock=VirtualClock(), faults=Faults(**faults))  # type: ignore[arg-type]


def tx(fw: MockFirmware, data: bytes) -> bytes:
    fw.write(data)
    return fw.read()


def status(state: str, x: float) -> bytes:
    pos = f"{x:.3f},0.000,0.000"
    return f"<{state},MPos:{pos},WPos:{pos}>\r\n".encode()


def test_silent_until_ctrl_x_then_hello_and_rest_of_chunk_lost_in_reset() -> None:
    fw = board()
    assert fw.read() == b""
    assert tx(fw, b"\x18M17\r\n") == HELLO
    assert tx(fw, b"M17\n") == b"ok\r\n"


@pytest.mark.parametrize(("sent", "reply"), [
    (b"M17\n", b"ok\r\n"), (b"M17\r", b"ok\r\n"), (b"M17\r\n", b"ok\r\nok\r\n"), (b"\n", b"ok\r\n"),
    (b"m71 t1\n", b"ok\r\n"), (b"M18 (motor off)\n", b"ok\r\n"), (b"G1F90\n", b"ok\r\n"),
    (b"G1F-1\n", b"error: Value < 0\r\n"), (b"M71T-1\n", b"error: Value < 0\r\n"),
    (b"G1F0\n", b"error: Undefined feed rate\r\n"), (b"G2\n", b"error: Unsupported command\r\n"),
    (b"M3\n", b"error: Unsupported command\r\n"), (b"G1Y5\n", b"error: Unsupported command\r\n"),
    (b"G1X\n", b"error: Bad number format\r\n"), (b"1\n", b"error: Expected command letter\r\n"),
    (b"G1X1X2\n", b"error: Invalid gcode ID:25\r\n"), (b"G1.5X1\n", b"error: Invalid gcode ID:23\r\n"),
    (b"G1G1X1\n", b"error: Modal group violation\r\n"), (b"G1X" + b"1" * 90 + b"\n", b"error: Line overflow\r\n"),
    (b"$5=1\n", b"error: Invalid statement\r\n"), (b"$abc\n", b"error: Invalid statement\r\n"),
    (b"$120=-5\n", b"error: Value < 0\r\n"), (b"$120=x\n", b"error: Bad number format\r\n"),
    (b"$120=360\n", b"ok\r\n"), (b"$X\n", b"ok\r\n"),
])
def test_every_line_is_answered_like_grbl(sent: bytes, reply: bytes) -> None:
    assert tx(board(), sent) == reply


def test_help() -> None:
    out = tx(board(), b"$\n")
    assert out.startswith(b"$$ (view settings)\r\n") and out.endswith(b"ctrl-x (reset)\r\nok\r\n")


def test_status_needs_no_line_end_and_reports_position_in_degrees() -> None:
    fw = board()
    assert tx(fw, b"?") == status("Idle", 0)
    assert tx(fw, b"G1X-0.1125\n?") == b"ok\r\n" + status("Run", 0)
    fw.clock.advance(1)
    assert tx(fw, b"?") == status("Idle", -0.1125)


def test_trapezoid_profile_quantised_to_whole_steps() -> None:
    fw = board()
    assert tx(fw, b"G1X360\n") == b"ok\r\n"  # ok when queued, not when done
    clock = fw.clock
    for t, expected in [(0.11, 0.5 * 180 * 0.11**2), (0.5, 22.5), (1.5, 180.0), (2.5, 337.5), (3.0, 360.0)]:
        clock.advance(t - clock.now())
        state = fw.table_state()
        assert state.angle_deg == pytest.approx(math.floor(expected / STEP + 1e-9) * STEP)
        assert state.moving == (t < 3.0)
    assert fw.table_state().angle_deg == 360.0 and fw.table_state(10.0).angle_deg == 360.0


def test_targets_are_rounded_to_whole_steps() -> None:
    fw = board()
    tx(fw, b"G1X0.1\n")
    fw.clock.advance(1)
    assert fw.table_state().angle_deg == pytest.approx(STEP)
    assert tx(fw, b"?") == status("Idle", STEP)


def test_speed_and_acceleration_shape_the_move() -> None:
    fw = board()
    assert tx(fw, b"$120=90\nG1F30\nG1X90\n") == b"ok\r\nok\r\nok\r\n"
    duration = trapezoid_time(90, 30, 90)
    assert duration == pytest.approx(2 * 30 / 90 + (90 - 30 * 30 / 90) / 30)
    fw.clock.advance(duration - 1e-6)
    assert fw.table_state().moving
    fw.clock.advance(2e-6)
    assert not fw.table_state().moving and fw.table_state().angle_deg == 90.0


def test_moves_queue_back_to_back() -> None:
    fw = board()
    assert tx(fw, b"G1X90\nG1X0\n") == b"ok\r\nok\r\n"
    one = trapezoid_time(90, 180, 180)
    assert fw.table_state(one).angle_deg == 90.0
    assert fw.table_state(one + 0.5 * one).moving
    fw.clock.advance(2 * one)
    assert fw.table_state().angle_deg == 0.0 and not fw.table_state().moving


def test_zero_length_move_stays_idle() -> None:
    fw = board()
    assert tx(fw, b"G1X0.01\n?") == b"ok\r\n" + status("Idle", 0)


def test_laser_waits_until_motion_ends_and_later_lines_wait_behind_it() -> None:
    fw = board()
    assert tx(fw, b"G1X90\n") == b"ok\r\n"
    end = trapezoid_time(90, 180, 180)
    assert tx(fw, b"M71T1\nM17\n") == b""
    assert fw.next_output_time() == pytest.approx(end)
    assert tx(fw, b"?") == status("Run", 0)  # real-time status overtakes the blocked line
    assert fw.table_state(end - 1e-3).lasers_on == frozenset()
    fw.clock.advance(end)
    assert fw.read() == b"ok\r\nok\r\n"
    state = fw.table_state()
    assert state.lasers_on == {1} and state.motor_enabled and state.angle_deg == 90.0


def test_lasers_switch_off_255_s_after_switch_on() -> None:
    fw = board()
    assert tx(fw, b"M71T1\nM71T4\n") == b"ok\r\nok\r\n"
    fw.clock.advance(100)
    assert tx(fw, b"M71T1\nM70T4\nM71T2\n") == b"ok\r\nok\r\nok\r\n"  # T1 again does not restart its timer
    assert fw.table_state().lasers_on == {1, 2}
    assert fw.table_state(254.9).lasers_on == {1, 2}
    assert fw.table_state(255.0).lasers_on == {2}
    assert fw.table_state(355.0).lasers_on == frozenset()
    assert tx(fw, b"M71T5\nM71\n") == b"ok\r\nok\r\n"  # no such laser: the board ignores it


def test_light_sensor_prints_a_reading_before_ok() -> None:
    fw = board()
    dark = tx(fw, b"M50T0\n")
    tx(fw, b"M71T1\nM71T2\n")
    lit = tx(fw, b"M50T0\n")
    assert dark == b"60\r\nok\r\n" and lit == b"540\r\nok\r\n"


def test_custom_sensor_sees_the_table_state() -> None:
    fw = MockFirmware(clock=VirtualClock(), sensor=lambda ch, st: ch * 100 + len(st.lasers_on))
    assert tx(fw, b"M71T3\nM50T2\n") == b"ok\r\n201\r\nok\r\n"


def test_g50_waits_for_motion_then_zeroes() -> None:
    fw = board()
    assert tx(fw, b"G1X45\nG50\n") == b"ok\r\n"
    fw.clock.advance(2)
    assert fw.read() == b"ok\r\n"
    assert tx(fw, b"?") == status("Idle", 0)
    assert fw.table_state().angle_deg == 0.0


def test_settings_refused_while_moving() -> None:
    fw = board()
    assert tx(fw, b"G1X90\n$120=10\n") == b"ok\r\nerror: Not idle\r\n"


def test_ctrl_x_during_motion_aborts_into_alarm_until_unlocked() -> None:
    fw = board()
    tx(fw, b"M71T1\nG1X360\n")
    fw.clock.advance(0.5)
    out = tx(fw, b"\x18")
    assert out == b"ALARM: Abort during cycle\r\n" + HELLO + b"['$H'|'$X' to unlock]\r\n"
    assert tx(fw, b"?") == status("Alarm", 22.5)
    assert tx(fw, b"M71T1\n") == b"error: Alarm lock\r\n"
    assert tx(fw, b"$X\n") == b"[Caution: Unlocked]\r\nok\r\n"
    fw.clock.advance(5)
    state = fw.table_state()
    assert state.angle_deg == 22.5 and not state.moving and state.lasers_on == frozenset()
    assert tx(fw, b"?") == status("Idle", 22.5)


def test_ctrl_x_while_idle_keeps_position_and_defaults_feed() -> None:
    fw = board()
    tx(fw, b"G1F10\nG1X1\n")
    fw.clock.advance(5)
    assert tx(fw, b"\x18") == HELLO
    assert fw.speed == 180.0 and fw.table_state().angle_deg == pytest.approx(1.0125)


def test_table_state_before_history_is_refused() -> None:
    fw = board()
    fw.clock.advance(10)
    tx(fw, b"G50\n")
    with pytest.raises(FirmwareStateError):
        fw.table_state(5.0)
    assert issubclass(FirmwareStateError, SimulatorError)


def test_trapezoid_distance_is_continuous_and_ends_at_distance() -> None:
    for d in (0.5, 90.0, 720.0):
        total = trapezoid_time(d, 180, 180)
        ts = [total * k / 1000 for k in range(1001)]
        s = [trapezoid_distance(t, d, 180, 180) for t in ts]
        assert s[0] == 0 and s[-1] == pytest.approx(d)
        assert all(b >= a for a, b in zip(s, s[1:]))
        assert max(b - a for a, b in zip(s, s[1:])) <= 180 * total / 1000 + 1e-9  # never above the speed


# ---------------------------------------------------------------- faults


def test_latency_delays_every_reply() -> None:
    fw = board(latency=0.25)
    assert tx(fw, b"M17\n?") == b""
    assert fw.next_output_time() == pytest.approx(0.25)
    fw.clock.advance(0.25)
    assert fw.read() == b"ok\r\n" + status("Idle", 0)


def test_drop_loses_one_reply_but_runs_the_line() -> None:
    fw = board(drop=2)
    assert tx(fw, b"M17\nM71T1\nM18\n") == b"ok\r\nok\r\n"
    assert fw.table_state().lasers_on == {1}


def test_garbage_is_seeded_noise_before_the_reply() -> None:
    outs = [tx(board(garbage=1, seed=7), b"M17\n") for _ in range(2)]
    assert outs[0] == outs[1] != tx(board(garbage=1, seed=8), b"M17\n")
    assert outs[0].endswith(b"ok\r\n") and len(outs[0]) > 4
    assert b"\n" not in outs[0][:-2] and b"\r" not in outs[0][:-2]


def test_disconnect_silences_the_board() -> None:
    fw = board(disconnect=2)
    assert tx(fw, b"M71T1\n") == b"ok\r\n"
    assert tx(fw, b"M70T1\n?") == b""
    assert not fw.connected and fw.next_output_time() is None
    assert fw.table_state().lasers_on == {1}
    assert fw.table_state(255.0).lasers_on == frozenset()  # the firmware's own timer still works


def test_spontaneous_reset_reboots_instead_of_answering() -> None:
    fw = board(reset=3)
    tx(fw, b"M71T1\nG1X90\n")
    fw.clock.advance(2)
    assert tx(fw, b"M17\n") == HELLO
    state = fw.table_state()
    assert state.angle_deg == 0.0 and state.lasers_on == frozenset() and not state.motor_enabled
    assert tx(fw, b"?") == status("Idle", 0)


def test_stuck_motor_never_reaches_idle() -> None:
    fw = board(stuck=2)
    tx(fw, b"G1X9\n")
    fw.clock.advance(5)
    assert tx(fw, b"G1X18\n?") == b"ok\r\n" + status("Run", 9)
    fw.clock.advance(1000)
    assert tx(fw, b"?") == status("Run", 9)
    assert tx(fw, b"M71T1\n") == b""  # waits for a motion that never ends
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
