"""Capture plans of the calibration procedures (plain :class:`~lasersurf.acquisition.plan.ScanPlan` factories).

Turntable (laser planes and turntable axis)
    The pattern stands on the platform (its printed face ~25 mm in front of the axis, toward the
    camera) and the table turns through ``start_deg..end_deg`` (both included) in ``step_deg``
    steps; at every step a laser-off frame (the pattern pose) and each laser alone (its line on the
    pattern). Default: -60..+60 deg in 10 deg steps (13 views), lasers 1 and 2.

Held views (camera intrinsics)
    The pattern is held at varied poses in front of a still camera; the table does not move. A
    session of such views numbers them as steps (view ``i`` is step ``i``, commanded angle 0) with
    one laser-off capture each: the plan lists no laser (``lasers = ()``, background only);
    :func:`lasersurf.acquisition.session.record_held_views` records such a session.
"""

from __future__ import annotations

import math

from lasersurf.acquisition.plan import MAX_STEPS, PlanError, ScanPlan

KINDS = ("intrinsics", "lasers", "platform", "all")
"""The calibrations (``lasersurf calibrate WHAT``): the camera's intrinsics (held views), the laser
planes or the turntable (platform; turntable plan), or all three."""

TURNTABLE_START_DEG = -60.0
TURNTABLE_END_DEG = 60.0
TURNTABLE_STEP_DEG = 10.0


def turntable_plan(*, start_deg: float = TURNTABLE_START_DEG, end_deg: float = TURNTABLE_END_DEG,
                   step_deg: float = TURNTABLE_STEP_DEG, lasers: tuple[int, ...] = (1, 2), settle_s: float = 0.2,
                   discard_frames: int = 1, exposure_s: float | None = None) -> ScanPlan:
    """The plan of the laser-plane and turntable calibration: ``start_deg..end_deg`` inclusive.

    Parameters
    ----------
    start_deg, end_deg : float
        First and last table angle, degrees (the last is captured when a whole number of steps
        away from the first).
    step_deg : float
        Angle between views, degrees.
    lasers : tuple of int
        Lasers to calibrate, each captured alone.
    settle_s, discard_frames, exposure_s
        As in :class:`~lasersurf.acquisition.plan.ScanPlan`.

    Returns
    -------
    ScanPlan
        Background frame plus each laser per step.
    """
    if not (isinstance(step_deg, (int, float)) and math.isfinite(step_deg) and step_deg > 0):
        raise PlanError(f"calibration plan key 'step_deg': expected a positive number of degrees, got {step_deg!r}")
    if not end_deg > start_deg:
        raise PlanError(f"calibration plan key 'end_deg': expected an angle above start_deg {start_deg!r}, got {end_deg!r}")
    # half-open plan: end half a step past the last angle so that it is included
    return ScanPlan(step_deg=float(step_deg), start_deg=float(start_deg), end_deg=float(end_deg) + step_deg / 2,
                    lasers=tuple(lasers), background=True, settle_s=settle_s, discard_frames=discard_frames,
                    exposure_s=exposure_s)


def held_views_plan(views: int) -> ScanPlan:
    """The plan that numbers ``views`` held-pattern views as steps (one laser-off capture each).

    Parameters
    ----------
    views : int
        Number of views, 1..3200.
    """
    if isinstance(views, bool) or not isinstance(views, int) or not 1 <= views <= MAX_STEPS:
        raise PlanError(f"held views: expected 1..{MAX_STEPS} views, got {views!r}")
    return ScanPlan(steps_per_revolution=views, lasers=(), background=True, settle_s=0.0, discard_frames=0)
