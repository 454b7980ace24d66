"""OpenCV camera: clear errors without a device, real video sources through VideoCapture."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from lasersurf.acquisition.camera import (
    CameraSettings,
    CameraSettingsError,
    CameraStateError,
    CameraUnavailableError,
    NoFrameError,
    OpenCVCamera,
)
from lasersurf.acquisition.clock import VirtualClock
from lasersurf.acquisition.errors import AcquisitionError


def frames(n: int = 6, size: tuple[int, int] = (64, 48)) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n)]


def test_absent_camera_gives_a_clear_error(tmp_path: Path) -> None:
    cam = OpenCVCamera(str(tmp_path / "video99"))
    with pytest.raises(CameraUnavailableError, match="cannot open"):
        cam.open()
    assert issubclass(CameraUnavailableError, AcquisitionError)
    with pytest.raises(CameraStateError, match="not open"):
        cam.read()


def test_image_sequence_is_a_real_source(tmp_path: Path) -> None:
    shots = frames()
    for i, img in enumerate(shots):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), img)
    clock = VirtualClock(5.0)
    with OpenCVCamera(str(tmp_path / "frame_%03d.png"), clock=clock, stale_frames=2) as cam:
        first = cam.read()
        np.testing.assert_array_equal(first.image, shots[0])
        assert first.timestamp == 5.0 and first.image.dtype == np.uint8
        cam.flush()  # drops frames 1 and 2, as after a change of scene
        np.testing.assert_array_equal(cam.read().image, shots[3])
        s = cam.settings()
        assert (s.width, s.height) == (64, 48)
        cam.read(), cam.read()
        with pytest.raises(NoFrameError, match="no frame"):
            cam.read()
    assert not cam.is_open


def test_landscape_webcam_frames_are_rotated_to_the_portrait_rig(tmp_path: Path) -> None:
    shots = frames()
    for i, img in enumerate(shots):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), img)
    with OpenCVCamera(str(tmp_path / "frame_%03d.png"), rotation=90) as cam:
        image = cam.read().image
    assert image.shape == (64, 48, 3)
    np.testing.assert_array_equal(image, np.rot90(shots[0], k=-1))  # clockwise
    with pytest.raises(CameraStateError, match="rotation"):
        OpenCVCamera(0, rotation=45)


def test_lossless_video_file_is_a_real_source(tmp_path: Path) -> None:
    shots = frames(5)
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (64, 48))
    assert writer.isOpened()
    for img in shots:
        writer.write(img)
    writer.release()
    cam = OpenCVCamera(str(path))
    cam.open()
    applied = cam.configure(CameraSettings(width=64, height=48))
    assert (applied.width, applied.height) == (64, 48)
    got = [cam.read().image for _ in shots]
    for a, b in zip(got, shots, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(NoFrameError):
        cam.flush()
    cam.close()
    cam.close()


@pytest.mark.hardware
def test_real_camera(request: pytest.FixtureRequest) -> None:
    source = request.config.getoption("--camera")
    if source is None:
        pytest.skip("give --camera to test a real camera")
    with OpenCVCamera(source) as cam:
        cam.flush()
        frame = cam.read()
        assert frame.image.ndim == 3 and frame.image.shape[2] == 3 and frame.image.dtype == np.uint8
        later = cam.read()
        assert later.timestamp >= frame.timestamp


def test_settings_load_strictly() -> None:
    settings = CameraSettings(width=1280, height=960, exposure=0.02)
    assert CameraSettings.from_dict(settings.to_dict()) == settings
    with pytest.raises(CameraSettingsError, match=r"^camera settings unknown key 'fps'; expected one of width"):
        CameraSettings.from_dict({"fps": 30})
    with pytest.raises(CameraSettingsError, match=r"^cam.json: camera settings exposure: expected a number > 0, got 0"):
        CameraSettings.from_dict({"exposure": 0}, source="cam.json")
    assert isinstance(CameraSettingsError("x"), (AcquisitionError, ValueError))
