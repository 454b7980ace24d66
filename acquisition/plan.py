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
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from lasersurf.acquisition.errors import AcquisitionError

DEFAULT_STEPS = 200
MAX_STEPS = 3200  # the board's motor steps per revolution: no finer step exists
MAX_SETTLE_S = 60.0
MAX_DISCARD = 100
MAX_EXPOSURE_S = 10.0
LASER_INDICES = (1, 2, 3, 4)
_ANGLE_TOLERANCE = 1e-9


class PlanError(AcquisitionError, ValueError):
    """A scan plan value (or plan file) outside what the scanner can do; names the key."""


def _fail(key: str, expected: str, got: Any, source: str | None = None) -> PlanError:
    where = f"{source}: " if source else ""
    return PlanError(f"{where}plan key {key!r}: expected {expected}, got {got!r}")


def _finite(value: Any, key: str, expected: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(key, expected, value)
    return float(value)


@dataclass(frozen=True)
class ScanPlan:
    """What a scan does at each step.

    Parameters
    ----------
    steps_per_revolution : int, optional
        Steps in a full turn, 1..3200 (the step angle is 360 / steps). Default 200 when
        ``step_deg`` is not given either.
    step_deg : float, optional
        Step angle, degrees, in (0, 360]; give this or ``steps_per_revolution``, not both.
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

    steps_per_revolution: int | None = None
    step_deg: float | None = None
    start_deg: float = 0.0
    end_deg: float = 360.0
    lasers: tuple[int, ...] = (1, 2)
    background: bool = True
    settle_s: float = 0.2
    discard_frames: int = 1
    exposure_s: float | None = None

    def __post_init__(self) -> None:
        steps, step = self.steps_per_revolution, self.step_deg
        if steps is not None and step is not None:
            raise PlanError(f"plan keys 'steps_per_revolution' ({steps!r}) and 'step_deg' ({step!r}): "
                            "expected only one of the two")
        if steps is None and step is None:
            object.__setattr__(self, "steps_per_revolution", DEFAULT_STEPS)
        elif steps is not None:
            if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
                raise _fail("steps_per_revolution", f"an integer 1..{MAX_STEPS}", steps)
        else:
            value = _finite(step, "step_deg", "a number of degrees in (0, 360]")
            if not 0 < value <= 360:
                raise _fail("step_deg", "a number of degrees in (0, 360]", step)
            object.__setattr__(self, "step_deg", value)
        start = _finite(self.start_deg, "start_deg", "a number of degrees in -360..720")
        end = _finite(self.end_deg, "end_deg", "a number of degrees in -360..720")
        for key, value in (("start_deg", start), ("end_deg", end)):
            if not -360 <= value <= 720:
                raise _fail(key, "a number of degrees in -360..720", value)
        if not 0 < end - start <= 360 + _ANGLE_TOLERANCE:
            raise _fail("end_deg", f"an angle in ({start:g}, {start + 360:g}] (start_deg + at most one turn)", end)
        object.__setattr__(self, "start_deg", start)
        object.__setattr__(self, "end_deg", end)
        lasers = self.lasers
        if isinstance(lasers, (str, bytes)) or not hasattr(lasers, "__iter__"):
            raise _fail("lasers", "a list of distinct laser indices 1..4", lasers)
        lasers = tuple(lasers)
        if (len(set(lasers)) != len(lasers)
                or any(isinstance(i, bool) or not isinstance(i, int) or i not in LASER_INDICES for i in lasers)):
            raise _fail("lasers", "a list of distinct laser indices 1..4", list(lasers))
        object.__setattr__(self, "lasers", lasers)
        if not isinstance(self.background, bool):
            raise _fail("background", "true or false", self.background)
        if not lasers and not self.background:
            raise _fail("lasers", "at least one laser index 1..4 when background is false (a step needs a capture)",
                        list(lasers))
        settle = _finite(self.settle_s, "settle_s", f"seconds in 0..{MAX_SETTLE_S:g}")
        if not 0 <= settle <= MAX_SETTLE_S:
            raise _fail("settle_s", f"seconds in 0..{MAX_SETTLE_S:g}", self.settle_s)
        object.__setattr__(self, "settle_s", settle)
        discard = self.discard_frames
        if isinstance(discard, bool) or not isinstance(discard, int) or not 0 <= discard <= MAX_DISCARD:
            raise _fail("discard_frames", f"an integer 0..{MAX_DISCARD}", discard)
        if self.exposure_s is not None:
            exposure = _finite(self.exposure_s, "exposure_s", f"seconds in (0, {MAX_EXPOSURE_S:g}]")
            if not 0 < exposure <= MAX_EXPOSURE_S:
                raise _fail("exposure_s", f"seconds in (0, {MAX_EXPOSURE_S:g}]", self.exposure_s)
            object.__setattr__(self, "exposure_s", exposure)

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
        if not isinstance(data, Mapping):
            where = f"{source}: " if source else ""
            raise PlanError(f"{where}plan: expected a table of keys, got {type(data).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise PlanError(f"{source + ': ' if source else ''}plan key {unknown[0]!r}: unknown; "
                            f"expected one of {', '.join(known)}")
        kwargs = dict(data)
        if "lasers" in kwargs and isinstance(kwargs["lasers"], list):
            kwargs["lasers"] = tuple(kwargs["lasers"])
        try:
            return cls(**kwargs)
        except PlanError as exc:
            if source:
                raise PlanError(f"{source}: {exc}") from None
            raise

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
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise PlanError(f"{path}: cannot read the plan file: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise PlanError(f"{path}: not valid TOML: {exc}") from None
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
