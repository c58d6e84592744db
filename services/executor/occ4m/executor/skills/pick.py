"""pick: pre-grasp above the cued point, descend, close, lift; succeeds when something is between the fingers.
The cued point is re-grounded on the way down (a moved object is followed)."""

from __future__ import annotations

from collections.abc import Generator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.motion import CLOSED, OPEN, top_down_grasp
from occ4m.executor.primitives import bring_in_reach, grasp_yaw, grip, holding, reach, ready
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Executor


@register_skill("pick")
def pick(ex: Executor) -> Generator[Cue, None, bool]:
    cfg = ex.config
    if ex.gripper_cmd != OPEN:
        yield from grip(ex, OPEN)
    yield from bring_in_reach(ex)
    yield from ready(ex)
    yaw = grasp_yaw(ex)
    yield from reach(ex, lambda p: top_down_grasp(p + [0, 0, cfg.pregrasp_m], yaw))
    yield from reach(ex, lambda p: top_down_grasp(p, yaw))
    yield from grip(ex, CLOSED)
    here = ex.target_point()
    lift = np.array([here[0], here[1], max(here[2], cfg.min_hold_z) + cfg.lift_m])
    yield from reach(ex, lambda _: top_down_grasp(lift, yaw), track=False)
    return holding(ex)
