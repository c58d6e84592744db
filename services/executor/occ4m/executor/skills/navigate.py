"""navigate: a ramped straight-line base trajectory that brings the cued point `standoff` ahead of the base
(paper Section 2.3); a track target that moves re-derives the goal on the way."""

from __future__ import annotations

import math
from collections.abc import Generator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.motion import FloatArray
from occ4m.executor.primitives import move_base
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


@register_skill("navigate")
def navigate(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    yaw = float(ex.base_cmd[2])
    c, s = math.cos(yaw), math.sin(yaw)
    forward, left = np.array([c, s]), np.array([-s, c])
    stand = np.asarray(cfg.standoff, dtype=np.float64)
    target = ex.binder.step.target if ex.binder is not None else None
    here = np.asarray(ex.base_cmd[:2], dtype=np.float64)

    def goal_of(point: FloatArray) -> FloatArray:
        # the point `standoff` ahead of the base, sliding along the heading no farther forward than
        # `max_advance_m` (tables stand in front of the base: it moves beside them, not into them)
        d = np.asarray(point[:2], dtype=np.float64) - here
        ahead = min(float(d @ forward) - stand[0], cfg.max_advance_m)
        side = float(d @ left) - stand[1]
        return np.asarray(here + ahead * forward + side * left, dtype=np.float64)

    goal = goal_of(ex.target_point())
    track = target is not None and target.track_id is not None
    yield from move_base(ex, goal, goal_of=goal_of if track else None)
    return True
