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


class FixedBaseRobot(SimRobot):
    """The robot of a ManiSkill env whose arm stands on a fixed base (the stock Panda of ManiSkill's table
    tasks: qpos [9], action [8], 7 arm joints and the gripper, control mode `pd_joint_pos`), through the
    `Robot` layout: the base joints read the mount's x, y and yaw, which never change. A skill that drives
    the base fails with RobotError (touch, press and push never do; navigate does). `boxes`: the static
    scene's obstacles.

    `horizon`: the env's episode length in control steps (its `elapsed_steps`); a step past it raises
    RobotError, so a plan is judged within the episode's own limit. `success_once`: the env's own
    `success` at any step so far (as MIKASA-Robo's benchmark counts an episode).
    """

    def __init__(
        self, env: RobotEnv, t0: float = 0.0, boxes: Sequence[Box] = (), horizon: int | None = None
    ) -> None:
        super().__init__(env, t0)
        self._boxes = list(boxes)
        self.horizon = horizon
        self.success_once = False
        self._pose = super().mount_pose()
        w, x, y, z = self._pose[3:]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        self.base = np.array([self._pose[0], self._pose[1], yaw])
        n = int(self.articulation.get_qpos().shape[-1])
        if n != 9:
            raise RobotError(f"a fixed-base Panda has 9 joints (7 arm, 2 fingers), this robot {n}")

    def qpos(self) -> FloatArray:
        q = np.asarray(self.articulation.get_qpos()[0].cpu().numpy(), dtype=np.float64)
        return np.concatenate([self.base, q])

    def mount_pose(self) -> FloatArray:
        return self._pose.copy()

    def collision_boxes(self) -> Sequence[Box]:
        return list(self._boxes)

    def rest_qpos(self) -> FloatArray:
        return np.concatenate([self.base, np.asarray(self.u.agent.keyframes["rest"].qpos, dtype=np.float64)])

    def elapsed(self) -> int:
        """The env's own step count in this episode."""
        u: Any = self.u  # a ManiSkill env (its elapsed_steps are not part of TaskEnv)
        return int(np.asarray(u.elapsed_steps).reshape(-1)[0])

    def step(self, base: FloatArray, arm: FloatArray, gripper: float) -> None:
        if np.abs(np.asarray(base, dtype=np.float64) - self.base).max() > 1e-6:
            raise RobotError("this robot's base is fixed: a skill that drives the base cannot run on it")
        if self.horizon is not None and self.elapsed() >= self.horizon:
            raise RobotError(f"the episode's limit of {self.horizon} control steps is reached")
        _, _, _, _, info = self.u.step(np.concatenate([arm, [gripper]]).astype(np.float32))
        self.success_once = self.success_once or _true(info.get("success", False))
        self._t += self._dt


def _true(value: Any) -> bool:
    return bool(value.any().item()) if hasattr(value, "any") else bool(value)
