"""Simulated camera: follows the board's angle and lasers on its clock, blurs and flags motion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from lasersurf.acquisition.camera import CameraSettings, CameraStateError
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.camera import SimulatedCamera, SimulatedCameraError
from lasersurf.simulators.firmware import MockFirmware
from lasersurf.simulators.renderer import Renderer
from lasersurf.simulators.scene import Scene, box
from lasersurf.simulators.simrig import ciclop_small


@dataclass(frozen=True)
class State:
    time: float
    angle_deg: float
    moving: bool
    lasers_on: frozenset[int]
    motor_enabled: bool = True


class Turntable:
    """A hand-written table: constant-speed moves computed from the clock, lasers by call."""

    def __init__(self, clock: VirtualClock) -> None:
        self.clock = clock
        self._from, self._to, self._t0, self._speed = 0.0, 0.0, 0.0, 90.0
        self._lasers: frozenset[int] = frozenset()

    def move_to(self, angle: float, speed: float = 90.0) -> None:
        self._from, self._to = self.table_state().angle_deg, angle
        self._t0, self._speed = self.clock.now(), speed

    def lasers(self, *on: int) -> None:
        self._lasers = frozenset(on)

    def table_state(self, t: float | None = None) -> State:
        t = self.clock.now() if t is None else t
        span = abs(self._to - self._from) / self._speed
        f = min(max((t - self._t0) / span, 0.0), 1.0) if span > 0 else 1.0
        return State(t, self._from + f * (self._to - self._from), 0.0 < f < 1.0, self._lasers)


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(Scene(object=box(40.0, 30.0, 60.0)), ciclop_small(noise_sigma=0.0))


def test_follows_angle_and_lasers_and_advances_the_clock(renderer: Renderer) -> None:
    clock = VirtualClock(10.0)
    table = Turntable(clock)
    with SimulatedCamera(renderer, table, rng=np.random.default_rng(0)) as cam:
        table.lasers(2)
        table.move_to(30.0)
        clock.advance(1.0)  # the move (1/3 s) is over
        frame = cam.read()
        exposure = renderer.sim.params.exposure
        assert frame.timestamp == pytest.approx(11.0 + exposure)
        assert clock.now() == pytest.approx(11.0 + exposure)
        assert frame.metadata["angle_deg"] == 30.0 and frame.metadata["lasers_on"] == (2,)
        assert not frame.metadata["moving"] and not frame.metadata["changed"]
        np.testing.assert_array_equal(frame.image, renderer.render(30.0, {2}))
        assert frame.image.shape == (640, 480, 3) and frame.image.dtype == np.uint8


def test_frame_taken_during_motion_is_blurred_and_flagged(renderer: Renderer) -> None:
    clock = VirtualClock()
    table = Turntable(clock)
    cam = SimulatedCamera(renderer, table, rng=np.random.default_rng(0), blur_samples=4)
    cam.open()
    table.lasers(1)
    table.move_to(90.0, speed=60.0)
    frame = cam.read()
    assert frame.metadata["moving"] and frame.metadata["changed"]
    e = frame.metadata["exposure"]
    angles = [60.0 * e * (k + 0.5) / 4 for k in range(4)]
    expected = sum(renderer.render_linear(a, {1}) for a in angles) / 4
    np.testing.assert_array_equal(frame.image, renderer.expose(expected))
    sharp = renderer.render(angles[0], {1})
    assert np.any(frame.image != sharp)
    clock.advance(2.0)
    assert not cam.read().metadata["moving"]


def test_settings_and_states(renderer: Renderer) -> None:
    clock = VirtualClock()
    cam = SimulatedCamera(renderer, Turntable(clock), rng=np.random.default_rng(0))
    with pytest.raises(CameraStateError):
        cam.read()
    cam.open()
    base = cam.read().image.astype(float)
    applied = cam.configure(CameraSettings(exposure=renderer.sim.params.exposure / 2))
    assert applied.exposure == pytest.approx(renderer.sim.params.exposure / 2) and applied.width == 480
    t0 = clock.now()
    dim = cam.read().image.astype(float)
    assert clock.now() - t0 == pytest.approx(applied.exposure)
    assert dim.mean() == pytest.approx(base.mean() / 2, rel=0.02)
    with pytest.raises(SimulatedCameraError, match="width"):
        cam.configure(CameraSettings(width=640))
    cam.close()
    with pytest.raises(CameraStateError):
        cam.flush()


def test_with_the_mock_firmware(renderer: Renderer) -> None:
    clock = VirtualClock()
    board = MockFirmware(clock=clock)
    cam = SimulatedCamera(renderer, board, rng=np.random.default_rng(3))
    cam.open()
    board.write(b"M17\nM71T1\nG1F90\nG1X45\n")
    moving = cam.read()
    assert moving.metadata["moving"] and moving.metadata["lasers_on"] == (1,)
    clock.advance(2.0)
    board.write(b"M70T1\nM71T2\n")
    clock.advance(0.1)
    board.read()
    still = cam.read()
    assert not still.metadata["moving"]
    assert still.metadata["angle_deg"] == pytest.approx(45.0, abs=0.2)
    assert still.metadata["lasers_on"] == (2,)
    np.testing.assert_array_equal(still.image, renderer.render(still.metadata["angle_deg"], {2}))


def test_a_read_like_the_last_gives_its_frame_and_the_noise_state_exposing_leaves() -> None:
    """The camera re-uses the last read's frame when light, noise state and exposure are the same
    (a discarded frame, then the kept one, reseeded per table state): every frame and the noise
    generator's state after each read must be what exposing anew gives."""
    renderer = Renderer(Scene(object=box(40.0, 30.0, 60.0)), ciclop_small())  # with sensor noise
    clock = VirtualClock()
    table = Turntable(clock)
    table.lasers(1)
    table.move_to(20.0)
    clock.advance(1.0)
    cam = SimulatedCamera(renderer, table, rng=0)
    cam.open()
    exposure = cam.settings().exposure
    frames = []
    for seed in (5, 5, 5, 6, 6, 5, None, None):  # None: the generator goes on from the last read
        if seed is not None:
            cam.rng = np.random.default_rng(seed)
        reference = np.random.default_rng(seed) if seed is not None else reference
        expected = renderer.expose(renderer.render_radiance(20.0, {1}), reference, exposure=exposure)
        frame = cam.read().image
        np.testing.assert_array_equal(frame, expected)
        assert cam.rng.bit_generator.state == reference.bit_generator.state
        assert all(frame is not other for other in frames)
        frame[:] = 0  # a caller's change of its frame reaches no later one
        frames.append(frame)
    table.lasers(2)
    cam.rng = np.random.default_rng(6)
    np.testing.assert_array_equal(cam.read().image, renderer.render(20.0, {2}, np.random.default_rng(6)))
