"""One behaviour suite, run against the mock board through the sim:// URL and through a pty.

The pty variant opens the device path with a plain ``serial.Serial``; its read timeouts are
short real I/O timeouts. Time on the board only moves when the test advances its virtual clock.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import serial

from lasersurf import simulators  # noqa: F401  (registers sim://)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.firmware import Faults, MockFirmware, trapezoid_time
from lasersurf.simulators.pty_server import PtyServer

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"


@dataclass
class Link:
    port: serial.SerialBase
    firmware: MockFirmware
    clock: VirtualClock

    def ask(self, data: bytes) -> bytes:
        self.port.write(data)
        return self.port.readline()


def url_link(faults: str) -> Iterator[Link]:
    port = serial.serial_for_url(f"sim://horus?clock=virtual{faults}", baudrate=115200, timeout=0.3)
    assert isinstance(port, serial.SerialBase)
    yield Link(port, port.firmware, port.firmware.clock)
    port.close()


def pty_link(faults: str) -> Iterator[Link]:
    options = dict(part.split("=") for part in faults.split("&") if part)
    firmware = MockFirmware(clock=VirtualClock(), faults=Faults.from_dict(options))
    with PtyServer(firmware) as server:
        assert server.path is not None and server.path.startswith("/dev/")
        port = serial.Serial(server.path, 115200, timeout=0.3)
        try:
            yield Link(port, firmware, firmware.clock)  # type: ignore[arg-type]
        finally:
            port.close()


@pytest.fixture(params=["url", "pty"])
def make_link(request: pytest.FixtureRequest):
    opened = []

    def make(faults: str = "") -> Link:
        gen = (url_link if request.param == "url" else pty_link)(faults)
        opened.append(gen)
        return next(gen)

    yield make
    for gen in opened:
        gen.close()


@pytest.fixture
def link(make_link) -> Link:
    return make_link()


def test_port_is_a_real_serial_port(link: Link) -> None:
    assert isinstance(link.port, serial.SerialBase) and link.port.is_open


def test_hello_on_ctrl_x(link: Link) -> None:
    link.port.write(b"\x18\r\n")
    assert link.port.read_until(b"help]\r\n") == HELLO


def test_every_line_answered(link: Link) -> None:
    assert link.ask(b"M17\n") == b"ok\r\n"
    assert link.ask(b"G7\n") == b"error: Unsupported command\r\n"
    link.port.write(b"M18\r\n")
    assert link.port.readline() + link.port.readline() == b"ok\r\nok\r\n"  # CR and LF both end a line


def test_move_ok_when_queued_then_run_until_idle_at_target(link: Link) -> None:
    assert link.ask(b"G1X90\n") == b"ok\r\n"
    assert link.ask(b"?").startswith(b"<Run,MPos:")
    link.clock.advance(trapezoid_time(90, 180, 180) + 0.01)
    assert link.ask(b"?") == b"<Idle,MPos:90.000,0.000,0.000,WPos:90.000,0.000,0.000>\r\n"
    assert link.firmware.table_state().angle_deg == 90.0


def test_laser_answers_only_after_motion_ends(link: Link) -> None:
    assert link.ask(b"G1X180\n") == b"ok\r\n"
    end = trapezoid_time(180, 180, 180)
    assert link.ask(b"M71T1\n") == b""  # still moving: no answer yet
    link.clock.advance(end)
    assert link.port.readline() == b"ok\r\n"
    state = link.firmware.table_state()
    assert state.lasers_on == {1} and state.angle_deg == 180.0 and link.clock.now() >= end


def test_sensor_origin_and_laser_timer(link: Link) -> None:
    link.port.write(b"M50T0\n")
    assert link.port.readline() == b"60\r\n" and link.port.readline() == b"ok\r\n"
    assert link.ask(b"M71T2\n") == b"ok\r\n"
    link.clock.advance(255)
    assert link.firmware.table_state().lasers_on == frozenset()
    assert link.ask(b"G1X10\n") == b"ok\r\n"
    link.clock.advance(5)
    assert link.ask(b"G50\n") == b"ok\r\n"
    assert link.ask(b"?").startswith(b"<Idle,MPos:0.000,")


def test_ctrl_x_during_motion_gives_alarm(link: Link) -> None:
    link.ask(b"G1X360\n")
    link.clock.advance(0.5)
    link.port.write(b"\x18")
    assert link.port.readline() == b"ALARM: Abort during cycle\r\n"
    assert link.port.read_until(b"help]\r\n") == HELLO
    assert link.port.readline() == b"['$H'|'$X' to unlock]\r\n"
    assert link.ask(b"G1X0\n") == b"error: Alarm lock\r\n"


def test_latency_fault(make_link) -> None:
    link = make_link("&latency=0.5")
    link.port.write(b"M17\n")
    assert link.port.read(4) == b""  # within the 0.3 s read timeout nothing arrives
    link.clock.advance(0.5)
    assert link.port.readline() == b"ok\r\n"


def test_disconnect_fault_breaks_the_port(make_link) -> None:
    link = make_link("&disconnect=2")
    assert link.ask(b"M17\n") == b"ok\r\n"
    link.port.write(b"M18\n")
    with pytest.raises(serial.SerialException):
        for _ in range(50):  # the pty hangs up within a few server polls
            link.port.read(1)
