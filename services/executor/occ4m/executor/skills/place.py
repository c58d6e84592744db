"""place: carry the held object above the cued point, lower it to just above its resting height, open,
retreat upward."""

from __future__ import annotations

from collections.abc import Generator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.motion import OPEN, FloatArray, top_down_grasp
from occ4m.executor.primitives import bring_in_reach, grasp_yaw, grip, reach
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


@register_skill("place")
def place(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    yield from bring_in_reach(ex)
    yaw = grasp_yaw(ex)

    def rest(p: FloatArray) -> FloatArray:
        return np.array([p[0], p[1], max(p[2], cfg.min_hold_z)])

    yield from reach(ex, lambda p: top_down_grasp(rest(p) + [0, 0, cfg.lift_m], yaw))
    yield from reach(ex, lambda p: top_down_grasp(rest(p) + [0, 0, cfg.place_clear_m], yaw))
    yield from grip(ex, OPEN)
    up = rest(ex.target_point()) + [0, 0, cfg.pregrasp_m]
    yield from reach(ex, lambda _: top_down_grasp(up, yaw), track=False)
    return True
