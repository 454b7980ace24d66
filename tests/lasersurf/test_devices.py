"""open_rig: the configured board (a real pyserial URL onto the mock firmware) and camera (a real
OpenCV image-sequence source), opened and closed as scan and calibrate need them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf import simulators  # noqa: F401 - registers sim://
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.config import ConfigError, ScannerConfig
from lasersurf.devices import open_rig


def test_the_configured_board_and_camera_are_opened_and_closed(tmp_path: Path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    config = (ScannerConfig().override("board", port="sim://horus?clock=virtual")
              .override("camera", device=str(tmp_path / "f%d.png"), stale_frames=0))
    clock = VirtualClock()
    with open_rig(config, clock=clock) as devices:
        assert devices.clock is clock and devices.board.clock is clock and devices.camera.clock is clock
        assert devices.camera.is_open and devices.camera.read().image.shape == (48, 64, 3)
        devices.board.laser_on(1)
    assert not devices.camera.is_open
    with pytest.raises(Exception):
        devices.board.laser_on(1)  # closed with the block (lasers and motor switched off)


def test_no_port_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="no board port: give --port"):
        with open_rig(ScannerConfig()):
            pass
