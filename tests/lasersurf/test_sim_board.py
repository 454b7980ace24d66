"""``lasersurf sim-board --pty``: prints a pty path, serves the mock board, exits 0 on Ctrl-C."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import serial

RUNNER = ("import argparse, sys; from lasersurf.commands import sim_board; "
          "p = argparse.ArgumentParser(); sim_board.register(p.add_subparsers()); "
          "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))")


def test_sim_board_serves_a_pty_until_interrupted() -> None:
    with subprocess.Popen([sys.executable, "-c", RUNNER, "sim-board", "--pty", "--firmware", "Horus 0.2",
                           "--boot", "0.3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        serve(proc)


def test_sim_board_stops_on_ctrl_c_when_started_with_sigint_ignored() -> None:
    # a script's background job (`lasersurf sim-board --pty &` in a non-interactive shell) starts with SIGINT ignored
    ignoring = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); " + RUNNER
    with subprocess.Popen([sys.executable, "-c", ignoring, "sim-board", "--pty", "--firmware", "Horus 0.2", "--boot", "0.3"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        serve(proc)


def serve(proc: subprocess.Popen[str]) -> None:
    assert proc.stdout is not None
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")
        with serial.Serial(path, 115200, timeout=2.0) as port:
            # opening the device reset the mock Arduino: its hello follows the 0.3 s boot
            assert port.read_until(b"help]\r\n") == b"\r\nHorus 0.2 ['$' for help]\r\n"
            port.write(b"M71T1\n")
            assert port.readline() == b"ok\r\n"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_board_fabscan_dialect() -> None:
    with subprocess.Popen([sys.executable, "-c", RUNNER, "sim-board", "--pty", "--dialect", "fabscan", "--boot", "0.3"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        assert proc.stdout is not None
        try:
            path = proc.stdout.readline().strip()
            with serial.Serial(path, 57600, timeout=0.2) as port:
                deadline = time.monotonic() + 5  # lines are lost while the board boots (FabScanPi-Server waits 2 s)
                while time.monotonic() < deadline and b">" not in port.read(8):
                    port.write(b"\n")
                while port.read(64):  # answers to earlier empty lines: read until 0.2 s of silence
                    pass
                port.timeout = 2.0
                port.write(b"M200;\n")
                assert port.read_until(b">\r\n") == b"M200;\nv.20190211\r\n>\r\n"
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def test_sim_board_rejects_bad_fault_options() -> None:
    done = subprocess.run([sys.executable, "-c", RUNNER, "sim-board", "--pty", "--drop", "0"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode != 0 and "drop must be a line/move number >= 1" in done.stderr
