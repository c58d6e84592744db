"""The pick skill beside a fixture: where the open fingers, closing across the base's heading, would touch
a bin wall, the hand turns a quarter turn above the object and the grasp succeeds (T6 seed 7 has a cube
there, 3 cm from the right bin)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim

BESIDE_BIN = np.array([0.0477, -0.1322, 0.025])  # the right bin's outer wall is at y = -0.19


def set_position(actor, p) -> None:
    import torch
    from mani_skill.utils.structs import Pose

    actor.set_pose(Pose.create_from_pq(p=torch.as_tensor(p, dtype=torch.float32)[None]))
    actor.set_linear_velocity(torch.zeros((1, 3)))
    actor.set_angular_velocity(torch.zeros((1, 3)))


def test_a_cube_beside_a_bin_wall_is_picked_with_the_hand_turned_a_quarter_turn():
    from occ4m.eval.episode import make_env
    from occ4m.executor import Executor, MotionPlanningError
    from occ4m.executor.motion import top_down_grasp
    from occ4m.memory.tracker import Memory
    from occ4m.schemas import Plan, PlanStep, Target

    env = make_env("T6")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        cubes = [name for name in u.actors if "cube" in name]
        for i, name in enumerate(cubes):  # one cube on the table, the others far away on the floor
            set_position(u.actors[name], BESIDE_BIN if i == 0 else [30.0 + 0.3 * i, 30.0, -0.725])
        plan = Plan(steps=[PlanStep(skill="pick", target=Target(point=BESIDE_BIN.tolist()))])
        ex = Executor(env, plan, Memory())
        with pytest.raises(MotionPlanningError):  # the fingers across the heading: a bin wall is in the way
            ex.arm.plan_to_pose(top_down_grasp(BESIDE_BIN, float(ex.base_cmd[2])))
        result = ex.execute()
        assert result.steps[0].ok, result.steps
        assert bool(u.agent.is_grasping(u.actors[cubes[0]])[0])
    finally:
        env.close()
