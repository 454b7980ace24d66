"""Scan plan: derived angles, TOML round trip, errors naming the key and the allowed range."""

from __future__ import annotations

from pathlib import Path

import pytest

from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.acquisition.plan import PlanError, ScanPlan


def test_defaults_are_a_full_turn_of_200_steps_with_background_and_two_lasers() -> None:
    plan = ScanPlan()
    assert plan.steps_per_revolution == 200
    assert plan.step_count == 200
    assert plan.step_angle == pytest.approx(1.8)
    assert plan.full_turn
    assert plan.angle(0) == 0.0
    assert plan.angle(199) == pytest.approx(358.2)
    assert plan.captures == (0, 1, 2)


def test_step_angle_instead_of_steps_and_half_open_partial_range() -> None:
    plan = ScanPlan(step_deg=0.45)
    assert plan.step_count == 800 and plan.full_turn
    part = ScanPlan(step_deg=1.8, start_deg=10.0, end_deg=100.0, lasers=(2,), background=False)
    assert part.step_count == 50
    assert part.angle(49) == pytest.approx(98.2)
    assert not part.full_turn
    assert part.captures == (2,)
    # a span that is not a multiple of the step ends at the last angle before end_deg
    assert ScanPlan(step_deg=7.0, end_deg=20.0).step_count == 3
    with pytest.raises(PlanError, match="step index"):
        part.angle(50)


def test_toml_round_trip(tmp_path: Path) -> None:
    plan = ScanPlan(step_deg=2.5, start_deg=-10.0, end_deg=80.0, lasers=(3, 1), background=False,
                    settle_s=0.35, discard_frames=2, exposure_s=0.02)
    path = tmp_path / "plan.toml"
    path.write_text(plan.to_toml_string())
    assert ScanPlan.from_toml(path) == plan
    assert ScanPlan.from_dict(plan.to_dict()) == plan
    steps = ScanPlan(steps_per_revolution=400)
    path.write_text(steps.to_toml_string())
    assert ScanPlan.from_toml(path) == steps
    config = tmp_path / "scanner.toml"
    config.write_text("port = '/dev/ttyUSB0'\n\n[plan]\n" + steps.to_toml_string())
    assert ScanPlan.from_toml(config, table="plan") == steps


def test_background_only_plan_has_one_capture_per_step() -> None:
    plan = ScanPlan(steps_per_revolution=20, lasers=())
    assert plan.captures == (0,) and plan.step_count == 20


@pytest.mark.parametrize(("values", "key", "allowed"), [
    ({"steps_per_revolution": 0}, "steps_per_revolution", "[1, 3200]"),
    ({"steps_per_revolution": 3201}, "steps_per_revolution", "[1, 3200]"),
    ({"steps_per_revolution": 2.5}, "steps_per_revolution", "an integer in [1, 3200]"),
    ({"step_deg": 0.0}, "step_deg", "[0.1125, 360]"),
    ({"step_deg": float("nan")}, "step_deg", "[0.1125, 360]"),
    # issue 13: 5e-324 raised OverflowError in step_count, 1e-300 was accepted and 0.001 planned
    # 360 000 steps (hours of scanning): a step is at least one of the motor's 3200 a turn
    ({"step_deg": 5e-324}, "step_deg", "expected a number in [0.1125, 360], got 5e-324"),
    ({"step_deg": 1e-300}, "step_deg", "[0.1125, 360]"),
    ({"step_deg": 0.001}, "step_deg", "[0.1125, 360]"),
    ({"steps_per_revolution": 100, "step_deg": 3.6}, "step_deg", "only one"),
    ({"start_deg": 90.0, "end_deg": 90.0}, "end_deg", "(90, 450]"),
    ({"end_deg": 400.0}, "end_deg", "(0, 360]"),
    ({"start_deg": -400.0}, "start_deg", "[-360, 720]"),
    ({"lasers": (5,)}, "lasers", "[1, 4]"),
    ({"lasers": (), "background": False}, "lasers", "when background is false"),
    ({"lasers": (1, 1)}, "lasers", "distinct"),
    ({"lasers": "12"}, "lasers", "[1, 4]"),
    ({"background": 1}, "background", "true or false"),
    ({"settle_s": -0.1}, "settle_s", "[0, 60]"),
    ({"discard_frames": 101}, "discard_frames", "[0, 100]"),
    ({"exposure_s": 0.0}, "exposure_s", "(0, 10]"),
])
def test_bad_values_name_key_and_allowed_range(values: dict, key: str, allowed: str) -> None:
    with pytest.raises(PlanError) as info:
        ScanPlan(**values)
    message = str(info.value)
    assert f"{key}:" in message and allowed in message
    assert isinstance(info.value, ValueError) and isinstance(info.value, AcquisitionError)


def test_file_errors_name_file_and_key(tmp_path: Path) -> None:
    path = tmp_path / "plan.toml"
    path.write_text("steps_per_revolution = 200\nsettle = 0.1\n")
    with pytest.raises(PlanError, match=r"plan\.toml: unknown key 'settle'; expected one of .*settle_s"):
        ScanPlan.from_toml(path)
    path.write_text("lasers = [1, 7]\n")
    with pytest.raises(PlanError, match=r"plan\.toml: lasers: expected .*\[1, 4\], got \[1, 7\]"):
        ScanPlan.from_toml(path)
    path.write_text("steps_per_revolution = \n")
    with pytest.raises(PlanError, match="not valid TOML"):
        ScanPlan.from_toml(path)
    path.write_text("steps_per_revolution = 10\n")
    with pytest.raises(PlanError, match=r"expected a \[plan\] table"):
        ScanPlan.from_toml(path, table="plan")
    with pytest.raises(PlanError, match="cannot read"):
        ScanPlan.from_toml(tmp_path / "absent.toml")
