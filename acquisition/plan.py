"""The scan plan: which table angles, which lasers, how long to settle, what to discard.

A plan is a frozen dataclass, built in Python or loaded from TOML::

    steps_per_revolution = 200    # or: step_deg = 1.8  (give one of the two)
    start_deg = 0.0
    end_deg = 360.0               # steps cover [start_deg, end_deg): a full turn by default
    lasers = [1, 2]
    background = true             # a laser-off frame per step, before the laser frames
    settle_s = 0.2                # wait after a move has finished, seconds
    discard_frames = 1            # frames read and dropped after each change of lasers
    exposure_s = 0.033            # camera exposure, seconds (omit: leave the camera's own)

Step ``i`` is at ``start_deg + i * step_deg`` degrees; the steps stop before ``end_deg``
(half-open), so a full turn of 200 steps ends at 358.2 degrees and no angle is scanned twice.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lasersurf.acquisition.board import LASERS, STEPS_PER_REV
from lasersurf.acquisition.errors import AcquisitionError
from lasersurf.loader import check_fields, limits, load
from lasersurf.toml_files import read_toml

DEFAULT_STEPS = 200
MAX_STEPS = STEPS_PER_REV  # the board's motor steps per revolution: no finer step exists
MIN_STEP_DEG = 360.0 / MAX_STEPS  # one motor step: a plan has at most MAX_STEPS steps
MAX_SETTLE_S = 60.0
MAX_DISCARD = 100
MAX_EXPOSURE_S = 10.0
_ANGLE_TOLERANCE = 1e-9


class PlanError(AcquisitionError, ValueError):
    """A scan plan value (or plan file) outside what the scanner can do; names the key."""


@dataclass(frozen=True)
class ScanPlan:
    """What a scan does at each step.

    Parameters
    ----------
    steps_per_revolution : int, optional
        Steps in a full turn, 1..3200 (the step angle is 360 / steps). Default 200 when
        ``step_deg`` is not given either.
    step_deg : float, optional
        Step angle, degrees, in [360 / 3200, 360] (no finer than a motor step, so a plan has at
        most 3200 steps); give this or ``steps_per_revolution``, not both.
    start_deg, end_deg : float
        Angles of the scan, degrees; steps cover ``[start_deg, end_deg)``,
        ``0 < end_deg - start_deg <= 360``, both within -360..720.
    lasers : tuple of int
        Lasers to capture, each alone, 1..4, distinct, in capture order; may be empty when
        ``background`` is on (laser-off views only, e.g. of a held calibration pattern).
    background : bool
        Capture a laser-off frame per step before the laser frames.
    settle_s : float
        Seconds to wait after a move has finished, 0..60.
    discard_frames : int
        Frames to read and drop after each change of lasers, 0..100.
    exposure_s : float, optional
        Camera exposure, seconds, in (0, 10]; None leaves the camera's setting.
    """

    steps_per_revolution: int | None = field(default=None, metadata=limits(1, MAX_STEPS))
    step_deg: float | None = field(default=None, metadata=limits(MIN_STEP_DEG, 360))
    start_deg: float = field(default=0.0, metadata=limits(-360, 720))
    end_deg: float = field(default=360.0, metadata=limits(-360, 720))
    lasers: tuple[int, ...] = field(default=(1, 2), metadata=limits(min(LASERS), max(LASERS), distinct=True))
    background: bool = True
    settle_s: float = field(default=0.2, metadata=limits(0, MAX_SETTLE_S))
    discard_frames: int = field(default=1, metadata=limits(0, MAX_DISCARD))
    exposure_s: float | None = field(default=None, metadata=limits(0, MAX_EXPOSURE_S, lo_open=True))

    def __post_init__(self) -> None:
        check_fields(self, error=PlanError)
        steps, step = self.steps_per_revolution, self.step_deg
        if steps is not None and step is not None:
            raise PlanError(f"steps_per_revolution and step_deg: expected only one of the two, got {steps!r} and {step!r}")
        if steps is None and step is None:
            object.__setattr__(self, "steps_per_revolution", DEFAULT_STEPS)
        start, end = self.start_deg, self.end_deg
        if not 0 < end - start <= 360 + _ANGLE_TOLERANCE:
            raise PlanError(f"end_deg: expected a number in ({start:g}, {start + 360:g}] (start_deg + at most one "
                            f"turn), got {end!r}")
        if not self.lasers and not self.background:
            raise PlanError("lasers: expected at least one laser when background is false (a step needs a capture), "
                            "got []")

    # ------------------------------------------------------------------ derived

    @property
    def step_angle(self) -> float:
        """Angle between steps, degrees."""
        if self.step_deg is not None:
            return self.step_deg
        assert self.steps_per_revolution is not None
        return 360.0 / self.steps_per_revolution

    @property
    def step_count(self) -> int:
        """Number of steps in ``[start_deg, end_deg)``."""
        return max(1, math.ceil((self.end_deg - self.start_deg) / self.step_angle - _ANGLE_TOLERANCE))

    @property
    def full_turn(self) -> bool:
        """True when the steps cover a whole revolution evenly (the grid is periodic)."""
        span = self.end_deg - self.start_deg
        return abs(span - 360.0) <= 1e-6 and abs(self.step_count * self.step_angle - 360.0) <= 1e-6

    def angle(self, step: int) -> float:
        """Commanded table angle of step ``step`` (0-based), degrees."""
        if not 0 <= step < self.step_count:
            raise PlanError(f"step index: expected 0..{self.step_count - 1}, got {step}")
        return self.start_deg + step * self.step_angle

    @property
    def captures(self) -> tuple[int, ...]:
        """Lasers captured per step in order; 0 is the laser-off background."""
        return ((0,) if self.background else ()) + self.lasers

    # ------------------------------------------------------------------ (de)serialisation

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary (JSON/TOML types); ``None`` fields are left out."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "steps_per_revolution" and self.step_deg is not None:
                continue
            if value is None:
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str | None = None) -> ScanPlan:
        """Build from a mapping (e.g. a TOML table); unknown keys are an error.

        Parameters
        ----------
        data : mapping
            Plan keys (see the class) to values.
        source : str, optional
            Where the mapping came from (a file name), for messages.
        """
        return load(cls, data, source=source, error=PlanError)

    @classmethod
    def from_toml(cls, path: str | Path, *, table: str | None = None) -> ScanPlan:
        """Load a plan from a TOML file.

        Parameters
        ----------
        path : str or Path
            The file.
        table : str, optional
            Name of the table holding the plan (e.g. ``"plan"`` in a scanner config); by default
            the whole document is the plan.
        """
        path = Path(path)
        doc = read_toml(path, error=PlanError, what="plan file")
        if table is not None:
            if table not in doc:
                raise PlanError(f"{path}: expected a [{table}] table, got keys {sorted(doc)}")
            doc = doc[table]
        return cls.from_dict(doc, source=str(path))

    def to_toml_string(self) -> str:
        """The plan as a TOML document (top-level keys), readable by :meth:`from_toml`."""
        lines = []
        for key, value in self.to_dict().items():
            if isinstance(value, bool):
                text = "true" if value else "false"
            elif isinstance(value, list):
                text = "[" + ", ".join(str(v) for v in value) + "]"
            elif isinstance(value, float):
                text = repr(value)
            else:
                text = str(value)
            lines.append(f"{key} = {text}")
        return "\n".join(lines) + "\n"
