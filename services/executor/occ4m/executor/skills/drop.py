"""drop: open the gripper `drop_m` above the cued point and let the object fall."""

from __future__ import annotations

from collections.abc import Generator
from typing import TYPE_CHECKING

from occ4m.executor.motion import OPEN, top_down_grasp
from occ4m.executor.primitives import bring_in_reach, grasp_yaw, grip, hold, reach
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


@register_skill("drop")
def drop(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    yield from bring_in_reach(ex)
    yaw = grasp_yaw(ex)
    yield from reach(ex, lambda p: top_down_grasp(p + [0, 0, max(cfg.drop_m, cfg.min_hold_z)], yaw))
    yield from grip(ex, OPEN)
    yield from hold(ex, cfg.settle_steps)
    return True
