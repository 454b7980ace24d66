"""One behaviour suite, run against the mock board through the sim:// URL and through a pty.

The pty variant opens the device path with a plain ``serial.Serial``; its read timeouts are
short real I/O timeouts. Time on the board only moves when the test advances its virtual clock.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import serial

from lasersurf import simulators  # noqa: F401  (registers sim://)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.simulators.firmware import Faults, MockFirmware, trapezoid_time
from lasersurf.simulators.pty_server import PtyServer

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"
LOCK = 0.025  # stepper.c st_go_idle delay ($1)


class Link:
    """A port onto a mock board; ``write`` returns once the board has the bytes (a pty server polls)."""

    def __init__(self, port: serial.SerialBase, firmware: MockFirmware, server: PtyServer | None = None) -> None:
        self.port, self.firmware, self.clock = port, firmware, firmware.clock
        self.server = server
        self.written = 0

    def write(self, data: bytes) -> None:
        self.port.write(data)
        self.written += len(data)
        if self.server is not None:
            give_up = time.monotonic() + 5.0
            while self.server.bytes_in < self.written and time.monotonic() < give_up:
                time.sleep(0.001)

    def ask(self, data: bytes, after: float = 0.0) -> bytes:
        self.write(data)
        if after:
            self.clock.advance(after)
        return self.port.readline()


def url_link(query: str) -> Iterator[Link]:
    port = serial.serial_for_url(f"sim://horus?clock=virtual{query}", baudrate=115200, timeout=0.3)
    assert isinstance(port, serial.SerialBase)
    yield Link(port, port.firmware)
    port.close()


def pty_link(query: str) -> Iterator[Link]:
    options = dict(part.split("=") for part in query.split("&") if part)
    reset = options.pop("autoreset", "1") == "1"
    firmware = MockFirmware(clock=VirtualClock(), faults=Faults.from_dict(options), auto_reset=reset)
    with PtyServer(firmware) as server:
        assert server.path is not None and server.path.startswith("/dev/")
        port = serial.Serial(server.path, 115200, timeout=0.3)
        try:
            yield Link(port, firmware, server)
        finally:
            port.close()


@pytest.fixture(params=["url", "pty"])
def make_link(request: pytest.FixtureRequest):
    opened = []

    def make(query: str = "&autoreset=0") -> Link:
        gen = (url_link if request.param == "url" else pty_link)(query)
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


def test_opening_the_port_resets_the_board_and_it_says_hello_after_booting(make_link) -> None:
    link = make_link("")  # auto-reset on open, as an Arduino on USB
    link.write(b"M17\n")  # lost: the bootloader runs
    assert link.port.read(1) == b""
    link.clock.advance(2.0 + LOCK)
    assert link.port.read_until(b"help]\r\n") == HELLO
    assert not link.firmware.table_state().motor_enabled


def test_hello_on_ctrl_x(link: Link) -> None:
    link.write(b"\x18")
    link.clock.advance(LOCK)
    assert link.port.read_until(b"help]\r\n") == HELLO


def test_one_reply_per_line(link: Link) -> None:
    assert link.ask(b"M17\n") == b"ok\r\n"
    assert link.ask(b"G7\n") == b"error: Unsupported command\r\n"
    assert link.ask(b"M18\r\n", LOCK) == b"ok\r\n"
    assert link.port.readline() == b""  # the empty line between \r and \n gets no reply


def test_feed_rate_zero_after_reset(link: Link) -> None:
    assert link.ask(b"G1X10\n") == b"error: Undefined feed rate\r\n"


def test_move_ok_only_after_the_move_with_run_during_it(link: Link) -> None:
    assert link.ask(b"M17\n") == b"ok\r\n"
    assert link.ask(b"G1F180\n") == b"ok\r\n"
    link.write(b"G1X90\n")
    assert link.port.readline() == b""  # no ok while the table turns
    assert link.ask(b"?").startswith(b"<Run,MPos:")
    link.clock.advance(trapezoid_time(90, 180, 180) + LOCK + 0.001)
    assert link.port.readline() == b"ok\r\n"
    assert link.ask(b"?") == b"<Idle,MPos:90.000,0.000,0.000,WPos:90.000,0.000,0.000>\r\n"
    assert link.firmware.table_state().angle_deg == 90.0


def test_lasers_sensor_origin_and_laser_timer(link: Link) -> None:
    link.write(b"M50T0\n")
    link.clock.advance(LOCK)
    assert link.port.readline() == b"60\r\n" and link.port.readline() == b"ok\r\n"
    assert link.ask(b"M71T2\n", LOCK) == b"ok\r\n"
    link.clock.advance(255)
    assert link.firmware.table_state().lasers_on == frozenset()
    assert link.ask(b"G1F90\n", LOCK) == b"ok\r\n"
    assert link.ask(b"G1X10\n", 5) == b"ok\r\n"
    assert link.ask(b"G50\n", LOCK) == b"ok\r\n"
    assert link.ask(b"?").startswith(b"<Idle,MPos:0.000,")


def test_ctrl_x_during_motion_gives_alarm(link: Link) -> None:
    link.ask(b"G1F180\n", LOCK)
    link.write(b"G1X360\n")
    link.clock.advance(0.5)
    link.write(b"\x18")
    link.clock.advance(2.0)
    assert link.port.readline() == b"ALARM: Abort during cycle\r\n"
    assert link.port.readline() == b"ok\r\n"  # the G1 line returns from its wait and completes
    assert link.port.read_until(b"help]\r\n") == HELLO
    assert link.port.readline() == b"['$H'|'$X' to unlock]\r\n"
    assert link.ask(b"G1X0\n") == b"error: Alarm lock\r\n"


def test_host_at_another_baud_rate_reads_garbage(make_link, request: pytest.FixtureRequest) -> None:
    link = make_link()
    link.port.baudrate = 19200  # the Bluetooth build's rate, on a 115200 board
    link.write(b"\x18")
    link.clock.advance(LOCK)
    data = link.port.read(64)
    assert link.firmware.baudrate == 115200
    assert HELLO not in data  # the Ctrl-X arrived garbled too: at most garbage comes back


def test_latency_fault(make_link) -> None:
    link = make_link("&autoreset=0&latency=0.5")
    link.write(b"M17\n")
    assert link.port.read(4) == b""  # within the 0.3 s read timeout nothing arrives
    link.clock.advance(0.5)
    assert link.port.readline() == b"ok\r\n"


def test_disconnect_fault_breaks_the_port(make_link) -> None:
    link = make_link("&autoreset=0&disconnect=2")
    assert link.ask(b"M17\n") == b"ok\r\n"
    link.write(b"M18\n")
    with pytest.raises(serial.SerialException):
        for _ in range(50):  # the pty hangs up within a few server polls
            link.port.read(1)
