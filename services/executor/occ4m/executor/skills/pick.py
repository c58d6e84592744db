"""pick: pre-grasp above the cued point, descend, close, lift; succeeds when something is between the fingers.
The cued point is re-grounded on the way down (a moved object is followed).

The fingers close across the base's heading; where no collision-free way down exists so (a bin wall beside
the object in the open fingers' way), the hand turns a quarter turn above the object and tries again: the
objects are square in plan view, so both grasps hold them alike.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Iterator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.motion import CLOSED, OPEN, MotionPlanningError, top_down_grasp
from occ4m.executor.primitives import bring_in_reach, grasp_yaw, grip, holding, reach, ready
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


@register_skill("pick")
def pick(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    if ex.gripper_cmd != OPEN:
        yield from grip(ex, OPEN)
    yield from bring_in_reach(ex)
    yield from ready(ex)
    yaw = grasp_yaw(ex)
    yield from _above(ex, yaw)
    try:
        yield from _down(ex, yaw)
    except MotionPlanningError:
        yaw += math.pi / 2
        yield from _above(ex, yaw)
        yield from _down(ex, yaw)
    yield from grip(ex, CLOSED)
    here = ex.target_point()
    lift = np.array([here[0], here[1], max(here[2], cfg.min_hold_z) + cfg.lift_m])
    yield from reach(ex, lambda _: top_down_grasp(lift, yaw), track=False)
    return holding(ex)


def _above(ex: Execution, yaw: float) -> Iterator[Cue]:
    yield from reach(ex, lambda p: top_down_grasp(p + [0, 0, ex.config.pregrasp_m], yaw))


def _down(ex: Execution, yaw: float) -> Iterator[Cue]:
    yield from reach(ex, lambda p: top_down_grasp(p, yaw))
