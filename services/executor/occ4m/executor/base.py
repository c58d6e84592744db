"""Classical base control: a straight-line trajectory with a velocity ramp toward a world-frame target
(paper Section 2.3; the navigate skill, T1c and T5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BaseTrajectory:
    """Trapezoidal speed profile along the segment start → goal (planar), heading kept fixed.

    The speed ramps up at `accel` to `max_speed`, cruises, and ramps down to rest at the goal; short moves
    never reach cruise speed (a triangular profile).
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    max_speed: float = 0.3  # m/s
    accel: float = 0.6  # m/s^2

    def __post_init__(self) -> None:
        if not (self.max_speed > 0 and self.accel > 0):
            raise ValueError("max_speed and accel must be positive")

    @property
    def length(self) -> float:
        return math.dist(self.start, self.goal)

    @property
    def _ramp(self) -> tuple[float, float]:
        """(peak speed, ramp duration)."""
        peak = min(self.max_speed, math.sqrt(self.accel * self.length))
        return peak, peak / self.accel

    @property
    def duration(self) -> float:
        peak, ramp = self._ramp
        if peak == 0:
            return 0.0
        cruise = (self.length - peak * ramp) / peak
        return 2 * ramp + cruise

    def distance(self, t: float) -> float:
        """Distance travelled along the segment at time t."""
        peak, ramp = self._ramp
        total, length = self.duration, self.length
        t = min(max(t, 0.0), total)
        if t < ramp:
            return 0.5 * self.accel * t * t
        if t > total - ramp:
            r = total - t
            return length - 0.5 * self.accel * r * r
        return 0.5 * peak * ramp + peak * (t - ramp)

    def speed(self, t: float) -> float:
        peak, _ = self._ramp
        total = self.duration
        if t <= 0 or t >= total:
            return 0.0
        return min(self.accel * t, peak, self.accel * (total - t))

    def position(self, t: float) -> np.ndarray:
        s = self.distance(t)
        start, goal = np.asarray(self.start, float), np.asarray(self.goal, float)
        if self.length == 0:
            return start
        return start + (goal - start) * (s / self.length)
