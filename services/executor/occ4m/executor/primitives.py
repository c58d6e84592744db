"""The motion primitives the skills are made of: each runs the live loop (`LiveLoop.act`) for as long as the
motion takes and yields its cues. The arm follows mplib paths (re-planned when the re-grounded target moves),
the base a ramped straight line (paper Section 2.3).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import numpy as np

from occ4m.executor.base import BaseTrajectory
from occ4m.executor.motion import N_ARM, N_BASE, ArmPath, FloatArray
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution


def hold(ex: Execution, steps: int) -> Iterator[Cue]:
    """Keep every command for `steps` control steps."""
    for _ in range(steps):
        yield from ex.act()


def follow(ex: Execution, path: ArmPath) -> Iterator[Cue]:
    """Send an arm path, one configuration per control step."""
    for q in path.position:
        ex.arm_cmd = q.copy()
        yield from ex.act()


def grip(ex: Execution, state: float) -> Iterator[Cue]:
    """Open (+1) or close (-1) the gripper and give it time to get there."""
    ex.gripper_cmd = state
    yield from hold(ex, ex.config.gripper_steps)


def reach(ex: Execution, pose_of: Callable[[FloatArray], FloatArray], track: bool = True) -> Iterator[Cue]:
    """Move the TCP to `pose_of(target point)`; with `track`, a re-grounded target that moved farther
    than `replan_tol_m` re-plans the rest of the way from where the arm is."""
    aim = ex.target_point()
    path = ex.arm.plan_to_pose(pose_of(aim))
    k = 0
    while k < len(path):
        ex.arm_cmd = path.position[k].copy()
        k += 1
        yield from ex.act()
        if track and ex.binder is not None:
            now = ex.target_point()
            if np.linalg.norm(now - aim) > ex.config.replan_tol_m:
                aim = now
                path, k = ex.arm.plan_to_pose(pose_of(aim)), 0
                ex.replans += 1
    yield from hold(ex, ex.config.settle_steps // 2)


def ready(ex: Execution) -> Iterator[Cue]:
    """The arm to its ready pose above the table (`ExecutorConfig.ready_arm_qpos`), unless it is there."""
    pose = np.asarray(ex.config.ready_arm_qpos, dtype=np.float64)
    if np.abs(ex.arm.qpos()[N_BASE : N_BASE + N_ARM] - pose).max() > 0.05:
        yield from follow(ex, ex.arm.interpolate(pose))


def move_base(
    ex: Execution, goal_xy: FloatArray, goal_of: Callable[[FloatArray], FloatArray] | None = None
) -> Iterator[Cue]:
    """Ramped straight-line base motion to `goal_xy` (heading kept). With `goal_of`, the goal is
    re-derived from the re-grounded target when it moved, and the ramp restarts from here."""
    cfg = ex.config
    start = ex.arm.qpos()[:2]
    traj = BaseTrajectory(tuple(start), tuple(goal_xy), cfg.base_speed, cfg.base_accel)
    aim = ex.target_point() if ex.binder is not None else None
    s = 0.0
    while s < traj.duration:
        s += ex.dt
        ex.base_cmd[:2] = traj.position(s)
        yield from ex.act()
        if goal_of is not None and aim is not None:
            now = ex.target_point()
            if np.linalg.norm(now - aim) > cfg.replan_tol_m:
                aim = now
                goal = goal_of(now)
                traj = BaseTrajectory(tuple(ex.base_cmd[:2]), tuple(goal), cfg.base_speed, cfg.base_accel)
                s = 0.0
                ex.replans += 1
    yield from hold(ex, cfg.settle_steps)


def bring_in_reach(ex: Execution) -> Iterator[Cue]:
    """Shift the base sideways when the target is beyond the arm's comfortable planar reach."""
    mount = ex.arm.mount_pose()[:2]
    d = ex.target_point()[:2] - mount
    if np.hypot(*d) <= ex.config.max_reach_m:
        return
    yaw = float(ex.base_cmd[2])
    side = np.array([-math.sin(yaw), math.cos(yaw)])
    shift = float(d @ side)
    yield from move_base(ex, ex.arm.qpos()[:2] + side * shift)


def grasp_yaw(ex: Execution) -> float:
    """Grasp yaw: fingers closing across the base's heading (the cubes are axis-aligned)."""
    return float(ex.base_cmd[2])


def holding(ex: Execution) -> bool:
    """Something is between the fingers (they stopped short of closing)."""
    return bool(ex.arm.qpos()[N_BASE + N_ARM] > ex.config.held_min_width)
