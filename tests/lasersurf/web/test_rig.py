"""LiveRig on the simulated scanner: the laser state is re-sent (the firmware's 255 s auto-off), held-frame staleness."""

from __future__ import annotations

from lasersurf.simulators.firmware import LASER_AUTO_OFF
from lasersurf.web.rig import REASSERT_S


def test_a_laser_the_firmware_timed_out_is_switched_on_again(renderer, web) -> None:
    now = [0.0]
    rig = web.live_rig(renderer)
    rig.wall = lambda: now[0]
    try:
        firmware = rig.simulated.firmware
        rig.capture(1)
        assert firmware.table_state().lasers_on == {1}
        rig.clock.advance(LASER_AUTO_OFF + 1.0)  # the board's own timer switched it off
        assert firmware.table_state().lasers_on == frozenset()
        rig.capture(1)  # within REASSERT_S of the last command: the rig believes it is on
        assert firmware.table_state().lasers_on == frozenset()
        now[0] += REASSERT_S
        rig.capture(1)
        assert firmware.table_state().lasers_on == {1}
    finally:
        rig.close()
    assert firmware.table_state().lasers_on == frozenset()


def test_changes_of_the_view_make_held_frames_stale(renderer, web) -> None:
    rig = web.live_rig(renderer)
    try:
        seen = [rig.generation]
        rig.turn(10.0)
        seen.append(rig.generation)
        rig.configure_camera(exposure_s=0.05)
        seen.append(rig.generation)
        rig.set_laser(1, True)  # a laser does not change the laser-off frame
        seen.append(rig.generation)
        assert seen[0] < seen[1] < seen[2] == seen[3]
    finally:
        rig.close()
