"""The robot the skills drive, as one small protocol with two implementations (docs/DESIGN.md, "The acting
loop"):

- `SimRobot(env)`: a ManiSkill task env of `occ4m.sim` in this process (the in-process evaluation); one
  `step` is one `env.step`;
- `occ4m.executor.remote.RemoteRobot`: the live robot over Zenoh (`robot/command` out, `robot/state` in);
  one `step` sends a `RobotCommand` answering the newest `RobotState` and returns with the next state,
  holding (the current targets again) while an input of the loop is stale.

The skills, the motion primitives and the arm planner (`occ4m.executor.motion.ArmPlanner`) read the robot
only through `Robot`: its joint positions, the arm's mount pose, the static scene's collision boxes, the
rest keyframe and the control period. A `Robot` is positioned by absolute targets (`pd_joint_pos`): base
x, y, yaw; 7 arm joints; the gripper (+1 open, -1 closed).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from occ4m.executor.protocols import Box, RobotEnv

FloatArray = NDArray[np.float64]


class RobotError(RuntimeError):
    """The robot cannot carry on with the step (its inputs stayed stale for too long): the step fails with
    this message, the plan stops."""


class Robot(Protocol):
    """What the skills use of the robot."""

    @property
    def dt(self) -> float:
        """The control period, s (one `step`)."""
        ...

    @property
    def t(self) -> float:
        """The robot's clock at its current state, s."""
        ...

    def qpos(self) -> FloatArray:
        """Joint positions now [12]: base x, y, yaw; the 7 arm joints; the 2 finger joints."""
        ...

    def mount_pose(self) -> FloatArray:
        """The arm's mount (`panda_link0`) in the world [x, y, z, qw, qx, qy, qz]: the arm planner's base."""
        ...

    def collision_boxes(self) -> Sequence[Box]:
        """The static scene's obstacles (tables, bins) as world-frame boxes."""
        ...

    def rest_qpos(self) -> FloatArray:
        """The robot's rest keyframe [12] (the arm tucked out of the shoulder view: the reset skill's goal)."""
        ...

    def step(self, base: FloatArray, arm: FloatArray, gripper: float) -> None:
        """One control step toward these targets; returns at the next state (raises RobotError when the
        robot cannot go on)."""
        ...

    def evaluate(self) -> Mapping[str, Any]:
        """The task's native criterion now: `{"success": ..., ...}`."""
        ...


class SimRobot:
    """The robot of a ManiSkill task env in this process (control mode `pd_joint_pos`, one sub-scene).

    Its clock starts at `t0` and goes on by `dt` per step (the in-process loop starts it one control step
    after the memory's newest frame).
    """

    def __init__(self, env: RobotEnv, t0: float = 0.0) -> None:
        self.env = env
        self.u = env.unwrapped
        self.articulation = self.u.agent.robot
        self._dt = float(self.u.control_timestep)
        self._t = float(t0)
        self._mount = next(link for link in self.articulation.get_links() if link.get_name() == "panda_link0")

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def t(self) -> float:
        return self._t

    def qpos(self) -> FloatArray:
        return np.asarray(self.articulation.get_qpos()[0].cpu().numpy(), dtype=np.float64)

    def mount_pose(self) -> FloatArray:
        return np.asarray(self._mount.pose.raw_pose[0].cpu().numpy(), dtype=np.float64)

    def collision_boxes(self) -> Sequence[Box]:
        return list(self.u.collision_boxes())

    def rest_qpos(self) -> FloatArray:
        return np.asarray(self.u.agent.keyframes["rest"].qpos, dtype=np.float64)

    def step(self, base: FloatArray, arm: FloatArray, gripper: float) -> None:
        action = np.concatenate([base, arm, [gripper]]).astype(np.float32)
        self.u.step(action)
        self._t += self._dt

    def evaluate(self) -> Mapping[str, Any]:
        return self.u.evaluate()
