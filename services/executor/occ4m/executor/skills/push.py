"""push: the cued object slid along the table to the step's destination (`to`: a point, or a track's
place now), held between the fingers, never lifted: the open hand comes down astride the object (one arm
path, the object an obstacle on that way, as the others: the hand must not knock it), its TCP at the
object's centre height, the fingers across the pair of its sides nearer square to the push line (its
sides square to the base, as the executor's grasps take them); they close for `push_grip_steps` (closed on
nothing: cause grasp); one straight line takes it onto the destination (where the arm's reach,
`max_reach_m`, ends first: as near as it reaches, at most `place_tol_m` short). The fingers stay on it: a
push back (TakeItBack: onto the target, then back to its pre-motion pose) goes straight on. The slide is not
re-planned (the object moves with the hand), and the executor's ledger takes the object as moved there
(`ObjectLedger.grasped` / `released`: the hand hides it while it moves). An object already within
`place_tol_m` of the destination is not pushed. No base motion: it runs on a fixed-base arm; the object
must be within the arm's reach, the destination within `place_tol_m` beyond it (else cause target)."""

from __future__ import annotations

import math
from collections.abc import Generator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.loop import SkillFailure
from occ4m.executor.motion import CLOSED, OPEN, FloatArray, top_down_grasp
from occ4m.executor.primitives import check_target, grip, hand_yaw, hold, reach
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution

#: the pushing hand's lowest TCP height above the table (the fingertips clear it)
MIN_PUSH_Z = 0.015
#: a hand this near the object's centre at its height (planar and up) already holds it between its fingers
ASTRIDE_M = 0.015


@register_skill("push")
def push(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    assert ex.binder is not None
    to = ex.binder.step.to
    if to is None:
        raise SkillFailure("target", "a push needs a destination ('to'), the step has none")
    mount = ex.arm.mount_pose()
    obj = check_target(ex.target_point(), mount, cfg.max_reach_m, "object to push")
    # the destination may lie up to `place_tol_m` beyond the arm's reach
    dest = check_target(
        ex.ledger.where(to, ex.eyes.snapshot())[0],
        mount,
        cfg.max_reach_m + cfg.place_tol_m,
        "push destination",
    )
    d = dest[:2] - obj[:2]
    dist = float(np.hypot(*d))
    ex.notes.checks["push_m"] = round(dist, 4)
    if dist <= cfg.place_tol_m:
        return True
    u = d / dist
    z = max(float(obj[2]), MIN_PUSH_Z)
    # the fingers close across the object's sides (square to the base, as the executor's grasps take
    # them), the pair of sides nearer square to the push line
    base = float(ex.base_cmd[2])
    yaw = hand_yaw(
        ex, min((base, base + math.pi / 2), key=lambda y: abs(math.sin(y) * u[0] - math.cos(y) * u[1]))
    )

    def at(xy: FloatArray) -> FloatArray:
        return top_down_grasp(np.array([xy[0], xy[1], z]), yaw)

    tcp = ex.tcp()
    astride = float(np.hypot(*(tcp[:2] - obj[:2]))) < ASTRIDE_M and abs(float(tcp[2]) - z) < ASTRIDE_M
    held = astride and ex.gripper_cmd == CLOSED and ex.fingers() > cfg.held_min_width
    ex.notes.checks["held_before"] = held
    if not held:
        if ex.gripper_cmd != OPEN:
            yield from grip(ex, OPEN)
        yield from reach(ex, lambda p: at(np.asarray(p[:2])), settle=0, near=0.0)
        ex.gripper_cmd = CLOSED
        yield from hold(ex, cfg.push_grip_steps)
    if ex.fingers() <= cfg.held_min_width:
        raise SkillFailure("grasp", f"the fingers closed on nothing ({1000 * ex.fingers():.1f} mm)")
    # the ledger takes the object as carried to the destination (the hand hides it), where the camera's
    # next clean sightings of it go on from
    ex.ledger.grasped(ex.target_track(), ex.target_label() or "", ex.target_point(), ex.t)
    there = np.array([dest[0], dest[1], obj[2]])
    # the object's centre onto the destination; where the arm's reach ends first, as near as it reaches
    end = _within(dest[:2], obj[:2], u, mount[:2], cfg.max_reach_m - 1e-3)
    short = float(np.hypot(*(end - dest[:2])))
    ex.notes.checks["short_m"] = round(short, 3)
    if short > cfg.place_tol_m:
        raise SkillFailure(
            "target", f"the destination is {short:.2f} m beyond where the arm can push the object to"
        )
    yield from reach(ex, lambda _: at(end), track=False, settle=0, clear=[(there, cfg.clear_m)])
    ex.ledger.released(np.array([end[0], end[1], obj[2]]), ex.t)
    return True  # the fingers stay on it: a push back goes straight on, the next touch opens them


def _within(
    end: FloatArray, start: FloatArray, u: FloatArray, mount: FloatArray, reach_m: float
) -> FloatArray:
    """`end` on the line start + s u, or, where it is farther than `reach_m` from `mount`, the farthest
    point of the line within it (the start itself is within)."""
    if float(np.hypot(*(end - mount))) <= reach_m:
        return end
    w = start - mount
    b, c = float(w @ u), float(w @ w) - reach_m**2
    s = -b + math.sqrt(max(b * b - c, 0.0))
    return np.asarray(start + u * max(s, 0.0), dtype=np.float64)
