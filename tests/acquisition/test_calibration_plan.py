"""Calibration capture plans: the turntable sweep (ends included) and the held-view numbering."""

from __future__ import annotations

import pytest

from lasersurf.acquisition.calibration_plan import held_views_plan, turntable_plan
from lasersurf.acquisition.plan import PlanError


def test_turntable_plan_defaults_sweep_minus_60_to_60_in_10_deg() -> None:
    plan = turntable_plan()
    assert [plan.angle(i) for i in range(plan.step_count)] == [float(a) for a in range(-60, 61, 10)]
    assert plan.captures == (0, 1, 2) and not plan.full_turn


def test_turntable_plan_options() -> None:
    plan = turntable_plan(start_deg=-30.0, end_deg=30.0, step_deg=15.0, lasers=(2,), settle_s=0.5, discard_frames=3,
                          exposure_s=0.05)
    assert [plan.angle(i) for i in range(plan.step_count)] == [-30.0, -15.0, 0.0, 15.0, 30.0]
    assert plan.captures == (0, 2) and (plan.settle_s, plan.discard_frames, plan.exposure_s) == (0.5, 3, 0.05)


@pytest.mark.parametrize("kwargs", [{"step_deg": 0.0}, {"step_deg": float("nan")}, {"end_deg": -60.0},
                                    {"lasers": (5,)}, {"start_deg": -300.0, "end_deg": 300.0}])
def test_turntable_plan_refuses_bad_values(kwargs) -> None:
    with pytest.raises(PlanError):
        turntable_plan(**kwargs)


def test_held_views_plan_numbers_views_as_laser_off_steps() -> None:
    plan = held_views_plan(20)
    assert plan.step_count == 20 and plan.captures == (0,)
    for bad in (0, 3201, True, 2.0):
        with pytest.raises(PlanError, match="views"):
            held_views_plan(bad)
