"""An independent client, written from the horus-fw 0.2 source and not from the project's driver,
talks to ``lasersurf sim-board --pty`` (a separate process on the system clock) with plain pyserial.

What it relies on, and where the firmware says so: the hello after the reset that opening the
port causes (report.c report_init_message); one reply per line, none for an empty one
(protocol.c protocol_execute_line, STATUS_NONE); feed rate 0 after a reset (gcode.c gc_init);
every line answered only after all motion (laser_control.c laser_run ->
protocol.c protocol_buffer_synchronize), with ``<Run`` from ``?`` meanwhile (report.c
report_realtime_status); lasers and the LDR (ldr.c print_ldr); error texts (report.c).
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
import serial

HELLO = b"\r\nHorus 0.2 ['$' for help]\r\n"
RUNNER = ("import argparse, sys; from lasersurf.commands import sim_board; "
          "p = argparse.ArgumentParser(); sim_board.register(p.add_subparsers()); "
          "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")


class Client:
    """A minimal horus-fw host: one line out, the lines up to its ``ok``/``error:`` back."""

    def __init__(self, path: str) -> None:
        self.port = serial.Serial(path, 115200, timeout=0.1)

    def line(self, text: str, *, timeout: float = 5.0) -> list[bytes]:
        self.port.write(text.encode("ascii") + b"\n")
        return self.replies(timeout=timeout)

    def replies(self, *, timeout: float) -> list[bytes]:
        lines: list[bytes] = []
        give_up = time.monotonic() + timeout
        while time.monotonic() < give_up:
            raw = self.port.readline()
            if not raw:
                continue
            lines.append(raw)
            if raw == b"ok\r\n" or raw.startswith(b"error:"):
                return lines
        raise AssertionError(f"no ok/error within {timeout} s, got {lines!r}")

    def silent_for(self, seconds: float) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.port.read(1):
                return False
        return True


@pytest.fixture
def client() -> Iterator[Client]:
    # the sim-board command in its own process (only its module imported: the full CLI loads open3d)
    with subprocess.Popen([sys.executable, "-c", RUNNER, "sim-board", "--pty", "--boot", "0.5"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout is not None
            path = proc.stdout.readline().strip()
            assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else ""
            c = Client(path)
            c.port.timeout = 3.0
            assert c.port.read_until(b"help]\r\n") == HELLO  # opening the device reset the board
            c.port.timeout = 0.1
            yield c
            c.port.close()
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_independent_client_against_sim_board(client: Client) -> None:
    # feed rate 0 after the reset
    assert client.line("G1X10") == [b"error: Undefined feed rate\r\n"]
    # one reply per line: nothing for the empty line of a \r\n
    client.port.write(b"G1F90\r\n")
    assert client.replies(timeout=2) == [b"ok\r\n"]
    assert client.silent_for(0.3)
    assert client.line("M17") == [b"ok\r\n"]
    # G1's ok only after the move: 90 deg at 90 deg/s with 180 deg/s^2 takes 1.5 s (+ 25 ms idle delay)
    duration = 2 * 90 / 180 + (90 - 90 * 90 / 180) / 90
    start = time.monotonic()
    client.port.write(b"G1X90\n")
    time.sleep(0.5)
    client.port.write(b"?")
    status = client.port.readline()
    assert status.startswith(b"<Run,MPos:") and 0 < float(status.split(b":")[1].split(b",")[0]) < 90
    assert client.replies(timeout=duration + 5) == [b"ok\r\n"]
    assert time.monotonic() - start >= duration
    client.port.write(b"?")
    assert client.port.readline() == b"<Idle,MPos:90.000,0.000,0.000,WPos:90.000,0.000,0.000>\r\n"
    # lasers and the light sensor (the mock LDR: 60 + 240 per laser on + 3 per channel)
    assert client.line("M71T1") == [b"ok\r\n"]
    reading = client.line("M50T0")
    assert reading == [b"300\r\n", b"ok\r\n"] and math.isfinite(int(reading[0]))
    assert client.line("M70T1") == [b"ok\r\n"]
    # errors on bad lines
    assert client.line("G2") == [b"error: Unsupported command\r\n"]
    assert client.line("G1X1X2") == [b"error: Invalid gcode ID:25\r\n"]
    assert client.line("X") == [b"error: Bad number format\r\n"]
    assert client.line("$120=-1") == [b"error: Value < 0\r\n"]
