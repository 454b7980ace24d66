"""``lasersurf serve`` as a process: a real uvicorn, a mock board on a pty, a camera reading image files.

The board's truth is read from outside the server after it exited: the mock firmware (in the
``sim-board`` process) answers ``M50T0`` with its light sensor, which sees each laser that is on.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import serial
from websockets.sync.client import connect


def lasersurf(*args: str, **options) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "lasersurf", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **options)


def stop(proc: subprocess.Popen[str]) -> tuple[int | None, str]:
    """Ctrl-C, wait for the end; (exit code, stderr). Idempotent."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr and not proc.stderr.closed else ""
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()
    return code, err


def request(url: str, body: dict | None = None, *, headers: dict | None = None) -> tuple[int, dict]:
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=30) as res:
            return res.status, json.loads(res.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def sensor(path: str) -> int:
    """The light sensor read on the pty directly (no handshake: a Ctrl-X would reset the board)."""
    with serial.Serial(path, 115200, timeout=2.0) as port:
        port.reset_input_buffer()
        port.write(b"M50T0\n")
        value = port.readline().strip()
        assert port.readline().strip() == b"ok"
    return int(value)


@pytest.fixture
def board():
    # no reset when a program opens the port (a link without DTR reset): this test's own opening of
    # the port after the server exited must not switch the lasers off itself
    proc = lasersurf("sim-board", "--pty", "--no-autoreset")
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), stop(proc)
        yield path
    finally:
        stop(proc)


def test_real_rig_server_exit_leaves_lasers_and_motor_off(board: str, tmp_path: Path) -> None:
    for i in range(40):  # the "camera": an image sequence, read by OpenCV as a video
        cv2.imwrite(str(tmp_path / f"img{i:03d}.png"), np.full((48, 64, 3), 40 + i, np.uint8))
    proc = lasersurf("serve", "--board", board, "--camera", str(tmp_path / "img%03d.png"), "--port", "0",
                     "--data", str(tmp_path / "scans"))
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), stop(proc)
        code, state = request(url + "api/state")
        assert code == 200 and state["rig"]["simulated"] is False and state["rig"]["board"] == board
        assert state["rig"]["calibrated"] is False
        with connect(url.replace("http", "ws") + "ws") as ws:
            hello = json.loads(ws.recv())
            me = {"X-Lasersurf-Client": hello["client"]}
            assert hello["control"]
            dark = request(url + "api/rig/sensor", {"channel": 0}, headers=me)[1]["value"]
            code, reply = request(url + "api/rig/laser", {"index": 1, "on": True}, headers=me)
            assert code == 200, reply
            assert request(url + "api/rig/motor", {"on": True}, headers=me)[0] == 200
            lit = request(url + "api/rig/sensor", {"channel": 0}, headers=me)[1]["value"]
            assert lit > dark  # the firmware's sensor sees the laser
            code, reply = request(url + "api/scan/start", {"steps": 4}, headers=me)
            assert code == 400 and "--calibration" in reply["error"]
            code, stderr = stop(proc)  # Ctrl-C with the controlling page still connected, laser 1 on
    finally:
        stop(proc)
    assert code == 0 and "rig closed: lasers and motor off" in stderr, stderr
    assert sensor(board) == dark  # read by this test on the board's pty after the server exited


def test_a_bind_beyond_this_machine_gets_a_token(tmp_path: Path) -> None:
    proc = lasersurf("serve", "--simulate", "--config", str(Path(__file__).resolve().parents[3] / "configs" / "sim-small.toml"),
                     "--host", "0.0.0.0", "--port", "0", "--data", str(tmp_path / "scans"))
    try:
        printed = proc.stdout.readline().strip()
        assert "?token=" in printed, stop(proc)
        port = printed.split(":")[2].split("/")[0]
        token = printed.split("?token=")[1]
        base = f"http://127.0.0.1:{port}/"
        assert request(base + "api/state")[0] == 401
        assert request(base + "api/state", headers={"Authorization": "Bearer " + token + "x"})[0] == 401
        code, state = request(base + "api/state", headers={"Authorization": "Bearer " + token})
        assert code == 200 and state["rig"]["simulated"]
    finally:
        code, stderr = stop(proc)
    assert code == 0 and "every request needs the token" in stderr and "rig closed: lasers and motor off" in stderr


def test_serve_errors_are_one_line(tmp_path: Path) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        done = subprocess.run([sys.executable, "-m", "lasersurf", "serve", "--simulate", "--port", str(port),
                               "--data", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"lasersurf serve: error: cannot listen on 127.0.0.1:{port}: "
                                                "Address already in use"]
    done = subprocess.run([sys.executable, "-m", "lasersurf", "serve", "--board", "/dev/nonexistent-tty",
                           "--camera", str(tmp_path / "none%03d.png"), "--port", "0", "--data", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2  # the board is opened first (lasersurf.devices.open_rig), and it is not there
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]
    assert done.stderr.startswith("lasersurf serve: error: board port '/dev/nonexistent-tty' does not exist")
