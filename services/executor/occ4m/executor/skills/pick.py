"""pick: pre-grasp above the cued point, descend, close, lift; then the executor checks its own work and
tries again from the live memory where the grasp failed.

The cued point is re-grounded on the way down (a moved object is followed), from the clean sightings of the
executor's `ObjectLedger` (the hand above an object hides part of it: what the camera makes of the rest does
not move the target). The fingers close across the base's heading; where no collision-free way down exists
so (a bin wall beside the object in the open fingers' way), the hand turns a quarter turn above the object
and tries again: the objects are square in plan view, so both grasps hold them alike.

Before each attempt the target is re-grounded on a view of the table without the arm (`ObjectLedger.refresh`:
the nearest clean sighting of its label within `match_radius_m`): after a place the arm is tucked and
`fresh_frames` frames are taken; before a retry the arm is tucked for `look_frames` frames. A target out of
the camera's view (after a place in a bin the base stands beyond the bin, the other objects at the image's
edge or out of it) is first brought straight ahead of the arm by the base.

Self-check after the lift: the fingers stopped short of closing (the finger joint above `held_min_width`),
and the memory no longer sees the object where it was grasped (a clean sighting within `still_there_m` after
the lift: it stayed on the table). A failed check, or no arm path, is retried up to `grasp_retries` times:
gripper open, the arm out of the camera's view for `look_frames` frames, the target re-grounded from the
live track, the arm re-planned (the task planner is not asked again); after an attempt that found no arm
path the base first brings the target straight ahead of the arm (`face_tol_m`). Each retry and its cause go into the
step's result (`StepResult.retries`); the last failure fails the step with cause `grasp`.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Iterator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.loop import SkillFailure
from occ4m.executor.motion import CLOSED, OPEN, MotionPlanningError, top_down_grasp
from occ4m.executor.primitives import (
    bring_in_reach,
    grasp_yaw,
    grip,
    hold,
    in_camera_view,
    reach,
    ready,
    tuck,
    tucked,
)
from occ4m.executor.skills.registry import register_skill
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution

#: the held object's box is this much narrower than the object across the fingers (they squeeze it)
SQUEEZE_M = 0.006


@register_skill("pick")
def pick(ex: Execution) -> Generator[Cue, None, bool]:
    cfg = ex.config
    cause = "no attempt"
    unreachable = False
    assert ex.binder is not None and ex.binder.step.target is not None
    for attempt in range(cfg.grasp_retries + 1):
        if attempt:
            ex.notes.retries.append({"attempt": attempt, "cause": cause, "t": round(ex.t, 3)})
            if ex.gripper_cmd != OPEN:
                yield from grip(ex, OPEN)
            ex.arm.hold(None)
            yield from tuck(ex)
        if attempt or tucked(ex):  # a fresh view of the table without the arm (after a place, a retry)
            if unreachable or not in_camera_view(ex, ex.target_point()):
                yield from bring_in_reach(ex, face=True)  # the target ahead of the arm, in the camera's view
            since = ex.t
            yield from hold(ex, cfg.frame_every * (cfg.look_frames if attempt else cfg.fresh_frames))
            moved = ex.ledger.refresh(ex.binder.step.target, ex.eyes.snapshot(), since)
            ex.notes.checks[f"refreshed_m_{attempt}"] = None if moved is None else round(moved, 4)
            ex.binder.reground()
            yield from ex.observe(force=True)
        try:
            failed = yield from _grasp(ex, face=unreachable)
            unreachable = False
        except MotionPlanningError as exc:
            failed, unreachable = f"no arm path: {exc}", True
        if failed is None:
            ex.notes.checks["attempts"] = attempt + 1
            return True
        cause = failed
    ex.notes.checks["attempts"] = cfg.grasp_retries + 1
    raise SkillFailure("grasp", f"nothing held after {cfg.grasp_retries + 1} attempt(s): {cause}")


def _grasp(ex: Execution, face: bool = False) -> Generator[Cue, None, str | None]:
    """One attempt (`face`: the base first brings the target straight ahead of the arm, after an attempt
    that found no arm path); returns None when the object is held, else why not."""
    cfg = ex.config
    if ex.gripper_cmd != OPEN:
        yield from grip(ex, OPEN)
    ex.arm.hold(None)
    yield from bring_in_reach(ex, face=face)
    yield from ready(ex)
    yaw = grasp_yaw(ex)
    yield from _above(ex, yaw)
    try:
        yield from _down(ex, yaw)
    except MotionPlanningError:
        yaw += math.pi / 2
        yield from _above(ex, yaw)
        yield from _down(ex, yaw)
    here = ex.target_point()
    track = ex.target_track()
    label = ex.target_label()
    yield from grip(ex, CLOSED)
    half = cfg.object_half_size(label) if label is not None else None
    if half is not None and ex.fingers() > cfg.held_min_width:
        ex.arm.hold([half[0], max(half[1] - SQUEEZE_M, 0.005), half[2]])  # the lift plans with it
    lift = np.array([here[0], here[1], max(here[2], cfg.min_hold_z) + cfg.lift_m])
    yield from reach(ex, lambda _: top_down_grasp(lift, yaw), track=False, clear=[(here, cfg.clear_m)])
    lifted = ex.t
    yield from hold(ex, cfg.frame_every * max(1, cfg.look_frames // 2))
    width = ex.fingers()
    ex.notes.checks["finger_m"] = round(width, 4)
    if width <= cfg.held_min_width:
        ex.arm.hold(None)
        return f"nothing between the fingers after the lift ({1000 * width:.1f} mm)"
    if label is not None and ex.ledger.seen_near(label, here, lifted, cfg.still_there_m):
        ex.notes.checks["memory"] = "still seen where it was grasped"
        ex.arm.hold(None)
        return "the memory still sees it where it was grasped"
    ex.notes.checks["memory"] = "not seen where it was grasped"
    ex.ledger.grasped(track, label or "", here, lifted)
    return None


def _above(ex: Execution, yaw: float) -> Iterator[Cue]:
    yield from reach(ex, lambda p: top_down_grasp(p + [0, 0, ex.config.pregrasp_m], yaw))


def _down(ex: Execution, yaw: float) -> Iterator[Cue]:
    yield from reach(ex, lambda p: top_down_grasp(p, yaw))
