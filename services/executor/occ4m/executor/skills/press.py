"""press: the fingers closed into one blunt tip, brought over the cued button `press_lift_m` above where it
presses, straight down to `press_above_m` above the button's centre point (pushing its cap in), back up the
same way (the button springs back) and the arm held still; nothing within the button's own footprint (its
size by label) is an obstacle. No base motion: it runs on a fixed-base arm;
the target must be within the arm's reach (else cause target)."""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.motion import CLOSED, ArmPath, FloatArray, top_down_grasp
from occ4m.executor.primitives import check_target, follow, grip, hand_yaw, hold, hold_still, reach
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


@register_skill("press")
def press(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    check_target(ex.target_point(), ex.arm.mount_pose(), cfg.max_reach_m, "button")
    yaw = hand_yaw(ex)

    def at(h: float) -> Callable[[FloatArray], FloatArray]:
        def pose(p: FloatArray) -> FloatArray:
            return top_down_grasp(p + [0.0, 0.0, cfg.press_above_m + h], yaw)

        return pose

    # nothing within the button's own footprint is an obstacle (its base, its cap: parts of one thing)
    half = cfg.object_half_size(ex.target_label() or "")
    own = [(ex.target_point(), float(np.hypot(half[0], half[1])) + cfg.clear_m)] if half is not None else []
    yield from reach(ex, at(cfg.press_lift_m), settle=0, clear=own)
    # clear of what the hand was at (a touched cube between the fingers) they close
    yield from grip(ex, CLOSED)
    # straight down and back up the same way (the button springs back under the lifting hand)
    ex.avoid([(ex.target_point(), cfg.clear_m), *own])
    down = ex.arm.plan_to_pose(at(0.0)(ex.target_point()))
    yield from follow(ex, down)
    yield from hold(ex, 1)
    yield from follow(ex, ArmPath(down.position[::-1].copy()))
    ex.notes.checks["still"] = yield from hold_still(ex)
    return True
