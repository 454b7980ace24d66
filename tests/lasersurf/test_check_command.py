"""``lasersurf scan --check``: a known object's fitted size and form error, on simulated scans whose
true object is exactly that sphere or cylinder (the simulator's ground truth: the sizes given)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lasersurf.cli import main

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-small.toml"


def scan(tmp_path: Path, *args: str) -> tuple[int, dict]:
    out = tmp_path / "out"
    code = main(["scan", "--simulate", "--config", str(CONFIG), "--steps", "16", "-o", str(out), *args])
    report = json.loads((out / "report.json").read_text()) if (out / "report.json").exists() else {}
    return code, report


def test_a_sphere_scan_reports_its_diameter_and_form_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, report = scan(tmp_path, "--object", "sphere", "--object-size", "40", "--check", "sphere:40")
    assert code == 0
    check = report["check"]
    # the true sphere: 40 mm (a 96-segment polyhedron, its faces up to 0.005 mm inside)
    assert abs(check["size_error_mm"]) < 0.03 and check["diameter_mm"] == pytest.approx(40.0, abs=0.03)
    assert check["form_error_rms_mm"] < 0.05 and check["form_error_pv_mm"] < 0.5
    assert check["form_error_rms_mm"] <= 1.5 * report["accuracy"]["cloud"]["rms"] + 0.005
    assert f"check sphere 40 mm: fitted diameter {check['diameter_mm']:.3f} mm" in capsys.readouterr().err


def test_a_cylinder_scan_reports_its_diameter_and_a_straight_axis(tmp_path: Path) -> None:
    # the built-in cylinder is 50 mm across and 80 mm tall (its largest extent, the size given)
    code, report = scan(tmp_path, "--object", "cylinder", "--object-size", "80", "--check", "cylinder:50")
    assert code == 0
    check = report["check"]
    assert check["diameter_mm"] == pytest.approx(50.0, abs=0.03)
    assert check["axis_tilt_deg"] < 0.1 and check["form_error_rms_mm"] < 0.05


def test_a_bad_check_is_a_one_line_error_before_the_scan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _ = scan(tmp_path, "--object", "sphere", "--check", "ball:40")
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "expected sphere:DIAMETER or cylinder:DIAMETER" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
