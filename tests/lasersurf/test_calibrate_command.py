"""``lasersurf calibrate``: simulated runs against the true rig, the recorded sessions, user mistakes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lasersurf.cli import main
from lasersurf.triangulation.calibration import intrinsics_errors, rig_errors
from lasersurf.triangulation.rig import CameraModel, RigModel

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"
SMALL = ["--config", str(CONFIG)]


@pytest.fixture(scope="module")
def lasers_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("calib")
    # full size, default seed: the bounds (the 480 x 640 preset reaches ~0.1 deg on a normal)
    assert main(["-q", "calibrate", "lasers", "--simulate", "--preset", "ciclop", "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def intrinsics_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("intrinsics")
    assert main(["-q", "calibrate", "intrinsics", "--simulate", *SMALL, "-o", str(out)]) == 0
    return out


def test_simulated_lasers_writes_rig_report_session_and_truth(lasers_run: Path, capsys) -> None:
    rig = RigModel.from_toml(lasers_run / "rig.toml")
    truth = RigModel.from_toml(lasers_run / "ground_truth" / "rig.toml")
    assert rig.laser_indices == (1, 2) and rig.camera == truth.camera  # simulated lasers: the true intrinsics
    report = json.loads((lasers_run / "report.json").read_text())
    assert report["kind"] == "lasers" and report["rig"]["views"] == 13
    # the confirmed angles: the commanded ones in whole motor steps (360 / 3200 deg)
    assert report["rig"]["angles_deg"] == pytest.approx(np.arange(-60.0, 61.0, 10.0).tolist(), abs=360 / 3200 / 2)
    assert main(["info", str(lasers_run / "session")]) == 0
    info = capsys.readouterr().out
    assert "39 captures, 13 of 13 steps complete" in info and "complete: stop success" in info


def test_simulated_lasers_within_the_calibration_bounds(lasers_run: Path) -> None:
    """The [Triangulation] issue's bounds, at the full-size preset."""
    report = json.loads((lasers_run / "report.json").read_text())
    rig = RigModel.from_toml(lasers_run / "rig.toml")
    truth = RigModel.from_toml(lasers_run / "ground_truth" / "rig.toml")
    errors = rig_errors(rig, truth)
    assert report["errors"] == errors  # the report says what the files hold (floats round-trip exactly)
    for index, laser in errors["lasers"].items():
        rep = report["rig"]["lasers"][index]
        assert rep["views"] >= 5 and rep["inliers"] > 300 and rep["spread_mm"] < 0.1, rep
        assert laser["normal_deg"] <= 0.05 and laser["offset_mm"] <= 0.1, laser
    assert errors["platform"]["axis_deg"] <= 0.05 and errors["platform"]["centre_mm"] <= 0.1, errors["platform"]
    assert report["rig"]["turntable"]["circle_rms_mm"] < 0.1


def test_replayed_calibration_session_gives_the_same_rig(lasers_run: Path, tmp_path: Path) -> None:
    truth = RigModel.from_toml(lasers_run / "ground_truth" / "rig.toml")
    camera = tmp_path / "camera.toml"
    camera.write_text(truth.camera.to_toml_string())
    out = tmp_path / "again"
    assert main(["-q", "calibrate", "lasers", "--replay", str(lasers_run / "session"), "--camera-calibration",
                 str(camera), "-o", str(out)]) == 0
    assert RigModel.from_toml(out / "rig.toml") == RigModel.from_toml(lasers_run / "rig.toml")
    assert not (out / "session").exists()


def test_simulated_intrinsics(intrinsics_run: Path, capsys) -> None:
    report = json.loads((intrinsics_run / "report.json").read_text())
    camera = CameraModel.from_toml(intrinsics_run / "camera.toml")
    truth = RigModel.from_toml(intrinsics_run / "ground_truth" / "rig.toml").camera
    errors = intrinsics_errors(camera, truth)
    assert report["errors"]["intrinsics"] == errors
    intr = report["intrinsics"]
    assert intr["views"] == 20 and intr["rms_px"] < 0.1, intr["rms_px"]
    assert max(errors["focal_pct"]) <= 0.1 and errors["principal_point_px"] <= 1.0, errors
    assert errors["distortion_max_abs"] < 0.02, errors
    assert not (intrinsics_run / "rig.toml").exists()  # a rig model needs its lasers: camera.toml only
    assert main(["info", str(intrinsics_run / "session")]) == 0
    assert "20 captures" in capsys.readouterr().out


def test_intrinsics_from_photos(intrinsics_run: Path, tmp_path: Path) -> None:
    """The real-camera path: the simulated run's recorded views as photos give the same intrinsics."""
    photos = str(intrinsics_run / "session" / "frames" / "*.png")
    assert main(["-q", "calibrate", "intrinsics", "--frames", photos, "-o", str(tmp_path)]) == 0
    assert CameraModel.from_toml(tmp_path / "camera.toml") == CameraModel.from_toml(intrinsics_run / "camera.toml")
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["intrinsics"]["views"] == 20 and "errors" not in report
    assert not (tmp_path / "ground_truth").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["intrinsics", "--simulate", *SMALL, "--views", "4"], "expected the pattern in at least 6 views, found it in 4 of 4"),
        (["lasers", "--simulate", "--pattern", "chessboard:9by6"], "--pattern: expected chessboard"),
        (["lasers", "--simulate", "--pattern", "charuco:7x5:15:11:DICT_NOPE"], "ArUco dictionary"),
        (["lasers", "--origin-height", "30"], "needs the camera intrinsics"),
        (["intrinsics"], "give --frames"),
        (["intrinsics", "--frames", "/nonexistent/*.png"], "found none"),
        (["all", "--simulate", "--camera-calibration", "x.toml"], "do not give --camera-calibration"),
    ],
)
def test_user_mistakes_are_one_line_errors(argv: list[str], message: str, tmp_path: Path, capsys) -> None:
    assert main(["-q", "calibrate", *argv, "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lasersurf calibrate: error: ") and message in err[0], err


def test_missing_port_and_origin_height_are_refused(tmp_path: Path, capsys) -> None:
    camera = tmp_path / "camera.toml"
    from lasersurf.simulators.simrig import ciclop_small

    camera.write_text(ciclop_small().rig.camera.to_toml_string())
    argv = ["calibrate", "lasers", "--camera-calibration", str(camera), "-o", str(tmp_path / "out")]
    assert main(argv) == 2
    assert "--origin-height: expected the height" in capsys.readouterr().err
    assert main([*argv, "--origin-height", "30"]) == 2
    assert "no board port: give --port" in capsys.readouterr().err


def test_replay_of_the_wrong_procedure_is_refused(intrinsics_run: Path, tmp_path: Path, capsys) -> None:
    camera = intrinsics_run / "camera.toml"
    assert main(["calibrate", "lasers", "--replay", str(intrinsics_run / "session"), "--camera-calibration",
                 str(camera), "-o", str(tmp_path / "out")]) == 2
    assert "expected a recorded turntable calibration, got intrinsics" in capsys.readouterr().err


@pytest.mark.slow
def test_simulated_all_full_size(tmp_path: Path) -> None:
    """The issue's targets at full size, the laser planes and turntable with the calibrated intrinsics."""
    assert main(["-q", "calibrate", "all", "--simulate", "--preset", "ciclop", "--views", "25", "-o", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    errors = report["errors"]
    assert max(errors["intrinsics"]["focal_pct"]) <= 0.1 and errors["intrinsics"]["principal_point_px"] <= 1.0, errors
    for laser in errors["lasers"].values():
        assert laser["normal_deg"] <= 0.05 and laser["offset_mm"] <= 0.1, errors
    assert errors["platform"]["axis_deg"] <= 0.05 and errors["platform"]["centre_mm"] <= 0.1, errors
    rig = RigModel.from_toml(tmp_path / "rig.toml")
    assert rig.camera == CameraModel.from_toml(tmp_path / "camera.toml")
    assert (tmp_path / "session" / "session.jsonl").is_file() and (tmp_path / "session-intrinsics" / "session.jsonl").is_file()
