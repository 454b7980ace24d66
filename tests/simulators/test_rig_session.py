"""The one-call simulated scanner: board and camera share the firmware and its clock."""

from __future__ import annotations

import numpy as np
import pytest

from lasersurf import simulators  # noqa: F401 - registers sim://
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.firmware import Faults
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.rig_session import SimulatedScannerError, simulated_scanner
from lasersurf.simulators.scene import Scene, make_object
from lasersurf.simulators.simrig import ciclop


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(Scene(object=make_object("box", 40.0)), ciclop(0.25))


def test_camera_follows_the_board_on_virtual_time(renderer: Renderer) -> None:
    scanner = simulated_scanner(renderer=renderer)
    assert isinstance(scanner.clock, VirtualClock) and scanner.board.version == "0.2"
    scanner.board.motor_on()
    scanner.board.move_to(90.0)
    scanner.board.laser_on(1)
    before = scanner.clock.now()
    frame = scanner.camera.read()
    assert frame.metadata["angle_deg"] == 90.0 and frame.metadata["lasers_on"] == (1,)
    assert not frame.metadata["moving"]
    assert scanner.clock.now() - before == pytest.approx(scanner.sim.params.exposure)
    assert frame.image.shape == (320, 240, 3) and frame.image.dtype == np.uint8
    assert scanner.rig_dict() == renderer.sim.rig.to_dict()
    scanner.close()
    assert scanner.firmware.table_state().lasers_on == frozenset()


def test_noise_is_seeded_by_table_state(renderer: Renderer) -> None:
    a = simulated_scanner(renderer=renderer, seed=3)
    b = simulated_scanner(renderer=renderer, seed=3)
    c = simulated_scanner(renderer=renderer, seed=4)
    a.board.move_to(45.0)  # b and c take a detour: the frame at 45 deg must not depend on it
    for s in (b, c):
        s.board.move_to(200.0)
        s.camera.read()
        s.board.move_to(45.0)
    first, again, other = a.camera.read().image, b.camera.read().image, c.camera.read().image
    assert np.array_equal(first, again)
    assert not np.array_equal(first, other)
    a.board.laser_on(2)
    assert not np.array_equal(a.camera.read().image, first)  # another state, other noise and light


def test_faults_and_url_reach_the_mock_firmware(renderer: Renderer) -> None:
    scanner = simulated_scanner(renderer=renderer, faults=Faults(latency=0.01))
    assert scanner.firmware.faults.latency == 0.01
    by_url = simulated_scanner(renderer=renderer, url="sim://horus?clock=virtual&stuck=3")
    assert by_url.firmware.faults.stuck == 3 and isinstance(by_url.clock, VirtualClock)
    assert by_url.board.port is by_url.port and by_url.camera.clock is by_url.clock
    with pytest.raises(SimulatedScannerError, match="clock and faults come from the URL"):
        simulated_scanner(renderer=renderer, url="sim://horus?clock=virtual", faults=Faults())
    with pytest.raises(SimulatedScannerError, match="either a renderer or a rig"):
        simulated_scanner(renderer=renderer, rig=ciclop(0.25))


def test_builds_its_own_renderer_without_noise() -> None:
    scanner = simulated_scanner(rig=ciclop(0.25), shape="cylinder", object_size=30.0, noise=False)
    assert scanner.sim.params.noise_sigma == 0.0
    a = scanner.camera.read().image
    b = scanner.camera.read().image
    assert np.array_equal(a, b)


def test_new_board_reaches_the_same_firmware(renderer: Renderer) -> None:
    scanner = simulated_scanner(renderer=renderer)
    scanner.board.move_to(30.0)
    again = scanner.new_board()
    assert again.port is not scanner.port and again.port.firmware is scanner.firmware
    again.connect()
    assert scanner.firmware.table_state().angle_deg == 0.0  # the handshake zeroed the position counter
