"""Execution resumes from a recording's end state: mplib plans for the env's arm, the joint actions drive it,
and T4's native criterion (the hiding cover grasped) becomes true when the robot really grasps it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occ4m.recording import load_episode

pytestmark = pytest.mark.sim


def _follow(env: Any, result: dict[str, Any], gripper: float) -> None:
    from occ4m.sim.motion import joint_action

    assert result["status"] == "Success", result["status"]
    for q in result["position"]:
        env.step(joint_action(env, arm=q, gripper=gripper))
    for _ in range(10):
        env.step(joint_action(env, arm=result["position"][-1], gripper=gripper))


def test_t4_grasping_the_hiding_cover_is_success(recordings: Path) -> None:
    from occ4m.sim.envs.base import COVER_HEIGHT
    from occ4m.sim.motion import (
        CLOSED,
        OPEN,
        TCP_DOWN,
        arm_planner,
        arm_qpos,
        hold_action,
        joint_action,
        robot_qpos,
        sync_base,
        tcp_pose,
    )
    from occ4m.sim.record import make_env, restore_end_state

    env = make_env("T4", obs_mode="none")
    try:
        u = env.unwrapped
        for seed in (0, 1):
            ep = load_episode(recordings / f"T4_{seed}")
            restore_end_state(env, seed, ep.end_state())
            target = ep.meta.e2e["object"]
            others = [o.name for o in ep.meta.objects if o.kind == "cover" and o.name != target]
            cover = ep.frames["object_poses"][-1, ep.meta.object_index(target), :3]
            knob = cover + [0.0, 0.0, COVER_HEIGHT / 2 + 0.014]
            # drive sideways so that the arm's mount is level with the cover, then plan for the arm
            base = robot_qpos(env)[:3]
            goal_base = np.array([base[0], cover[1] + 0.16, base[2]])
            for s in np.linspace(0, 1, 30)[1:]:
                env.step(joint_action(env, base=base + s * (goal_base - base), gripper=OPEN))
            for _ in range(10):
                env.step(joint_action(env, base=goal_base, gripper=OPEN))
            assert np.allclose(robot_qpos(env)[:3], goal_base, atol=5e-3)
            planner = arm_planner(env)
            sync_base(planner, env)
            dt = 1 / u.control_freq
            above = np.r_[knob + [0.0, 0.0, 0.1], TCP_DOWN]
            plan = planner.plan_qpos_to_pose(
                above, arm_qpos(env), time_step=dt, use_point_cloud=True, planning_time=5
            )
            _follow(env, plan, OPEN)
            assert np.linalg.norm(tcp_pose(env)[:3] - above[:3]) < 0.01
            _follow(env, planner.plan_screw(np.r_[knob, TCP_DOWN], arm_qpos(env), time_step=dt), OPEN)
            assert np.linalg.norm(tcp_pose(env)[:3] - knob) < 0.01
            assert not bool(u.evaluate()["success"][0])
            for _ in range(15):
                env.step(joint_action(env, gripper=CLOSED))
            assert bool(u.evaluate()["success"][0]), (
                f"seed {seed}: the hiding cover is grasped, criterion false"
            )
            for name in others:
                assert not bool(u.agent.is_grasping(u.actors[name])[0])
            for _ in range(5):
                env.step(hold_action(env, gripper=CLOSED))
            assert bool(u.evaluate()["success"][0])
    finally:
        env.close()
