"""lasersurf scan on both boards (horus-fw and FabScan), and the errors of a rig that is not there.

The real-rig cases run ``lasersurf scan`` without --simulate on a mock board behind a ``sim://``
URL on the system clock (it resets as the port opens, as an Arduino does; ``boot=0`` keeps the
test quick) and a camera that is a file.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.acquisition.session import SessionReader
from lasersurf.cli import main
from lasersurf.fitting.grid_io import read_grid
from lasersurf.simulators.simrig import ciclop_small

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"
BOARD = "sim://horus?clock=system&boot=0"


def error_lines(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("calib") / "rig.toml"
    ciclop_small().rig.to_toml(path)
    return path


def test_fabscan_board_scan_resume_and_replay(tmp_path: Path, capsys) -> None:
    # the same scan, resume and replay as on horus-fw (tests/lasersurf/test_scan_failures.py), on the
    # FabScan mock: the link breaks on line 12; the FabScan firmware cannot say where the table stands,
    # so the resume needs --confirm-reset
    out = tmp_path / "scan"
    args = ["-q", "scan", "--simulate", "--board", "fabscan", "--config", str(CONFIG), "--steps", "6", "-o", str(out)]
    assert main([*args, "--port", "sim://fabscan?disconnect=12"]) == 1
    err = error_lines(capsys)
    assert len(err) == 1 and "scan failed: BoardDisconnectedError" in err[0], err
    command = shlex.split(err[0].split("continue it with: ", 1)[1])
    resume = [w for w in command[1:] if not w.startswith("sim://") and w != "--port"]
    assert "--board" in resume and "fabscan" in resume
    assert main(resume) == 2
    err = error_lines(capsys)
    assert len(err) == 1 and "cannot report where the table stands" in err[0] and "--confirm-reset" in err[0]
    assert main([*resume, "--confirm-reset"]) == 0
    final = SessionReader(out / "session")
    assert final.complete and len(final.events) == 18 and final.start.board["dialect"] == "fabscan"
    assert final.start.board["steps_per_rev"] == 3200
    report = json.loads((out / "report.json").read_text())
    assert report["scan"]["exit_status"] == "success" and report["accuracy"]["cloud"]["rms"] < 0.2
    again = tmp_path / "replay"
    assert main(["-q", "replay", str(out / "session"), "-o", str(again)]) == 0
    np.testing.assert_array_equal(read_grid(out / "grid.npz").points, read_grid(again / "grid.npz").points)


def test_a_missing_port_names_the_option_and_where_boards_appear(tmp_path: Path, calibration: Path,
                                                                 capsys) -> None:
    out = tmp_path / "out"
    code = main(["scan", "--config", str(CONFIG), "--calibration", str(calibration), "--port", "/dev/ttyUSB97",
                 "--camera", str(tmp_path / "no-camera.avi"), "-o", str(out)])
    assert code == 2
    err = error_lines(capsys)
    assert len(err) == 1, err
    assert "'/dev/ttyUSB97' does not exist" in err[0] and "--port" in err[0]
    assert "/dev/ttyUSB*" in err[0] and "/dev/ttyACM*" in err[0]
    assert "camera" not in err[0]  # the board is opened first
    assert err[0].count("Errno") <= 1 and err[0].count("No such file") <= 1
    assert not out.exists()  # nothing was scanned: no output folder


def test_a_missing_camera_names_the_option_and_the_video_devices(tmp_path: Path, calibration: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["scan", "--config", str(CONFIG), "--calibration", str(calibration), "--port", BOARD,
                 "--camera", "/dev/video97", "-o", str(out)])
    assert code == 2
    err = error_lines(capsys)
    assert len(err) == 1 and "cannot open it" in err[0] and "--camera" in err[0] and "/dev/video*" in err[0], err
    assert not out.exists()


def test_a_video_that_ends_mid_scan_exits_1_with_the_resume_command(tmp_path: Path, calibration: Path,
                                                                    capsys) -> None:
    video = tmp_path / "short.avi"
    rig = ciclop_small().rig
    width, height = rig.camera.width, rig.camera.height
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (width, height))
    for k in range(20):  # each step flushes the 2 stale frames before each capture: this runs out in step 1
        writer.write(np.full((height, width, 3), 10 * k, np.uint8))
    writer.release()
    out = tmp_path / "scan"
    code = main(["scan", "--config", str(CONFIG), "--calibration", str(calibration), "--port", BOARD,
                 "--camera", str(video), "--steps", "4", "-o", str(out)])
    assert code == 1
    err = error_lines(capsys)
    line = [e for e in err if "continue it with" in e]
    assert len(line) == 1 and "scan failed: NoFrameError" in line[0], err
    command = shlex.split(line[0].split("continue it with: ", 1)[1])
    assert command[-2:] == ["--resume", str(out / "session")]
    reader = SessionReader(out / "session")
    assert reader.stop.exit_status == "fail" and 0 < reader.first_incomplete_step() < 4


def test_a_wrong_baud_rate_names_the_option(tmp_path: Path, calibration: Path, capsys) -> None:
    out = tmp_path / "out"
    code = main(["scan", "--config", str(CONFIG), "--calibration", str(calibration), "--port", BOARD,
                 "--baud", "19200", "--camera", "/dev/video97", "-o", str(out)])
    assert code == 2
    err = error_lines(capsys)
    assert len(err) == 1 and "wrong baud rate" in err[0] and "--baud" in err[0], err
    assert not out.exists()
