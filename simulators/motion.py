"""Turntable motion of the mock boards: whole-step positions over time.

Two profiles, one per firmware:

- :class:`TrapezoidMove`, horus-fw / GRBL 0.9 (``planner.c`` plan_buffer_line, ``stepper.c``
  st_prep_buffer): a rest-to-rest move at the block's nominal speed with constant
  acceleration, trapezoidal (or triangular when the cruise speed is never reached).
- :class:`ConstantRateMove`, the FabScan firmware (``MotorDriver.cpp`` step() with
  AccelStepper runSpeedToPosition): one step every ``interval`` seconds, the first one at once.

Positions are whole motor steps; a step counts once it has been fully travelled.
"""

from __future__ import annotations

import math

import numpy as np
from dataclasses import dataclass


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move with a trapezoidal (or triangular) speed profile.

    Parameters
    ----------
    distance : float
        Path length, degrees (>= 0).
    speed, acceleration : float
        Cruise speed (deg/s) and acceleration (deg/s^2), both > 0.
    """
    if distance <= 0:
        return 0.0
    ramp = speed * speed / acceleration  # distance of both ramps at full speed
    if distance >= ramp:
        return 2.0 * speed / acceleration + (distance - ramp) / speed
    return 2.0 * math.sqrt(distance / acceleration)


def trapezoid_distance(elapsed: float, distance: float, speed: float, acceleration: float) -> float:
    """Distance travelled ``elapsed`` seconds into the move of :func:`trapezoid_time`."""
    total = trapezoid_time(distance, speed, acceleration)
    if elapsed >= total:
        return distance
    peak = min(speed, math.sqrt(acceleration * distance))
    ramp_time = peak / acceleration
    if elapsed <= ramp_time:
        return 0.5 * acceleration * elapsed * elapsed
    if elapsed <= total - ramp_time:
        return 0.5 * peak * ramp_time + peak * (elapsed - ramp_time)
    remaining = total - elapsed
    return distance - 0.5 * acceleration * remaining * remaining


@dataclass(frozen=True)
class TrapezoidMove:
    """A rest-to-rest move between whole-step positions (horus-fw).

    Attributes
    ----------
    start : float
        Clock time the motion begins, s.
    start_steps, end_steps : int
        Positions in motor steps.
    steps_per_deg : float
        Motor steps per degree (distance = steps / steps_per_deg).
    speed : float
        Nominal (cruise) speed, deg/s.
    acceleration : float
        deg/s^2; 0 means the table never gets going (the move never ends).
    stuck : bool
        Fault injection: the motor never turns.
    """

    start: float
    start_steps: int
    end_steps: int
    steps_per_deg: float
    speed: float
    acceleration: float
    stuck: bool = False

    @property
    def distance(self) -> float:
        return abs(self.end_steps - self.start_steps) / self.steps_per_deg

    @property
    def duration(self) -> float:
        if self.end_steps == self.start_steps:
            return 0.0
        if self.stuck or self.acceleration <= 0 or self.speed <= 0:
            return math.inf
        return trapezoid_time(self.distance, self.speed, self.acceleration)

    @property
    def end(self) -> float:
        return self.start + self.duration

    def steps_at(self, t: float) -> int:
        """Whole-step position at time ``t``."""
        if t <= self.start or self.end_steps == self.start_steps:
            return self.start_steps
        if t >= self.end:
            return self.end_steps
        if not math.isfinite(self.duration):
            return self.start_steps
        travelled = trapezoid_distance(t - self.start, self.distance, self.speed, self.acceleration)
        total = abs(self.end_steps - self.start_steps)
        done = min(int(math.floor(travelled * self.steps_per_deg + 1e-9)), total)
        return self.start_steps + (done if self.end_steps > self.start_steps else -done)

    def stopped_at(self, t: float) -> TrapezoidMove:
        """This move cut off at ``t`` (steppers killed): it ends where it stands then."""
        steps = self.steps_at(t)
        return TrapezoidMove(start=min(self.start, t), start_steps=steps, end_steps=steps,
                             steps_per_deg=self.steps_per_deg, speed=self.speed, acceleration=self.acceleration)


@dataclass(frozen=True)
class ConstantRateMove:
    """Steps at a fixed interval, the first one at ``start`` (FabScan firmware).

    Attributes
    ----------
    start : float
        Clock time of the first step, s.
    start_steps, end_steps : int
        Positions in motor steps.
    interval : float
        Seconds between steps; ``inf`` when the speed is 0 (the firmware then never finishes).
    """

    start: float
    start_steps: int
    end_steps: int
    interval: float

    @property
    def duration(self) -> float:
        count = abs(self.end_steps - self.start_steps)
        if count == 0:
            return 0.0
        if not math.isfinite(self.interval):
            return math.inf
        return (count - 1) * self.interval

    @property
    def end(self) -> float:
        return self.start + self.duration

    def steps_at(self, t: float) -> int:
        count = abs(self.end_steps - self.start_steps)
        if count == 0 or t < self.start or not math.isfinite(self.interval):
            return self.start_steps
        done = count if self.interval == 0 else min(count, int(math.floor((t - self.start) / self.interval + 1e-9)) + 1)
        return self.start_steps + (done if self.end_steps > self.start_steps else -done)


Move = TrapezoidMove | ConstantRateMove  # (ScheduledMove too, defined below)


@dataclass(frozen=True, eq=False)
class ScheduledMove:
    """Steps at given times (FabScan ``G02``: AccelStepper's acceleration, step by step).

    Attributes
    ----------
    start : float
        Clock time the step times count from, s.
    start_steps : int
        Position before the first step.
    times : (N,) float ndarray
        Seconds after ``start`` of each step, non-decreasing.
    positions : (N,) int ndarray
        Position after each step.
    """

    start: float
    start_steps: int
    times: np.ndarray
    positions: np.ndarray

    @property
    def end_steps(self) -> int:
        return int(self.positions[-1]) if len(self.positions) else self.start_steps

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    @property
    def end(self) -> float:
        return self.start + self.duration

    def steps_at(self, t: float) -> int:
        k = int(np.searchsorted(self.times, t - self.start, side="right"))
        return self.start_steps if k == 0 else int(self.positions[k - 1])


def accelstepper_run_to(position: int, target: int, *, speed: float, max_speed: float, acceleration: float,
                        n: int, c0: float, cn: float, direction: int, limit: int = 1 << 17) -> tuple[np.ndarray, np.ndarray]:
    """Step times and positions of AccelStepper::runToNewPosition (``AccelStepper.cpp`` computeNewSpeed, run).

    The state arguments are the stepper's fields when the call starts; float arithmetic is
    done in 32 bits as on the AVR. Returns (times (N,) s from the first step, positions (N,)).
    Raises ValueError if the stepper has not stopped after ``limit`` steps.
    """
    f = np.float32
    c_min = f(1e6) / f(max_speed)
    times: list[float] = []
    positions: list[int] = []
    clock_us = 0.0
    interval_us = 0

    def compute() -> tuple[float, int, int, float, int]:
        nonlocal n, cn, direction, speed
        distance = target - position
        steps_to_stop = int(f(f(speed) * f(speed)) / f(2.0 * f(acceleration)))
        if distance == 0 and steps_to_stop <= 1:
            speed, n = 0.0, 0
            return 0.0, 0, n, cn, direction
        if distance > 0:
            if n > 0:
                if steps_to_stop >= distance or direction == -1:
                    n = -steps_to_stop
            elif n < 0:
                if steps_to_stop < distance and direction == 1:
                    n = -n
        elif distance < 0:
            if n > 0:
                if steps_to_stop >= -distance or direction == 1:
                    n = -steps_to_stop
            elif n < 0:
                if steps_to_stop < -distance and direction == -1:
                    n = -n
        if n == 0:
            cn = float(f(c0))
            direction = 1 if distance > 0 else -1
        else:
            cn = float(f(f(cn) - f(f(2.0) * f(cn)) / f(f(4.0) * f(n) + f(1))))
            cn = max(cn, float(c_min))
        n += 1
        speed = float(f(1e6) / f(cn)) * direction
        return speed, int(cn), n, cn, direction

    speed, interval_us, n, cn, direction = compute()  # moveTo(target)
    first = True
    while speed != 0.0 or target != position:
        if not interval_us:
            raise ValueError("the stepper has no step interval but has not arrived: it never stops")
        clock_us = 0.0 if first else clock_us + interval_us
        first = False
        position += direction
        times.append(clock_us / 1e6)
        positions.append(position)
        if len(times) > limit:
            raise ValueError(f"the stepper has not stopped after {limit} steps")
        speed, interval_us, n, cn, direction = compute()
    return np.asarray(times, dtype=np.float64), np.asarray(positions, dtype=np.int64)
