"""What the executor uses of the robot, the memory and perception, as structural types (PEP 544).

Nothing here is imported from the parts that satisfy them: a ManiSkill task env of `occ4m.sim` (wrapped by
`gym.make`), `occ4m.memory.Memory` or a client of the memory service, `occ4m.perception.Perception` or
simulator-state detections, and later a live robot, each fit by having these members.

Array-valued members are ManiSkill's batched tensors (one sub-scene: index 0, then `.cpu().numpy()`),
typed `Any` here so that a numpy-backed implementation fits too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from occ4m.schemas import CameraInfo, DetectionFrame, MemorySnapshot

#: A box obstacle in the world frame: (pose [x, y, z, qw, qx, qy, qz], half size [hx, hy, hz]).
Box = tuple[Sequence[float], Sequence[float]]


class Camera(Protocol):
    """One robot camera (a ManiSkill camera sensor)."""

    def capture(self) -> None: ...

    def get_obs(self, rgb: bool, depth: bool, position: bool, segmentation: bool) -> Mapping[str, Any]:
        """`{"rgb": [1, H, W, 3] uint8}`."""
        ...

    def get_params(self) -> Mapping[str, Any]:
        """`{"intrinsic_cv": [1, 3, 3], "extrinsic_cv": [1, 3, 4]}` (OpenCV convention, world to camera)."""
        ...


class Scene(Protocol):
    @property
    def sensors(self) -> Mapping[str, Camera]: ...

    def update_render(self, update_sensors: bool, update_human_render_cameras: bool) -> None: ...


class Link(Protocol):
    @property
    def pose(self) -> Any:
        """The link's world pose; `.raw_pose`: [1, 7] (x, y, z, qw, qx, qy, qz)."""
        ...

    def get_name(self) -> str: ...


class Articulation(Protocol):
    def get_qpos(self) -> Any:
        """[1, 12]: base x, y, yaw; the 7 arm joints; the 2 finger joints."""
        ...

    def get_links(self) -> Sequence[Link]:
        """Among them `panda_link0`, the arm's mount (the arm planner's base)."""
        ...


class Keyframe(Protocol):
    @property
    def qpos(self) -> Any: ...


class Agent(Protocol):
    @property
    def robot(self) -> Articulation: ...

    @property
    def keyframes(self) -> Mapping[str, Keyframe]:
        """Among them `rest`: the arm tucked out of the shoulder view (the reset skill's goal)."""
        ...


class TaskEnv(Protocol):
    """The live robot and its task (the unwrapped ManiSkill env, control mode `pd_joint_pos`)."""

    @property
    def control_timestep(self) -> float: ...

    @property
    def agent(self) -> Agent: ...

    @property
    def scene(self) -> Scene: ...

    def step(self, action: np.ndarray) -> Any:
        """One control step: [11] float32, the absolute targets of base x, y, yaw, the 7 arm joints and
        the gripper (+1 open, -1 closed)."""
        ...

    def evaluate(self) -> Mapping[str, Any]:
        """The task's native criterion: `{"success": ..., ...}`."""
        ...

    def collision_boxes(self) -> Sequence[Box]:
        """The static scene's obstacles (tables, bins) as world-frame boxes."""
        ...


class RobotEnv(Protocol):
    """What `Executor(env, ...)` is given: a (possibly wrapped) task env."""

    @property
    def unwrapped(self) -> TaskEnv: ...


class LiveMemory(Protocol):
    """The memory the executor folds live detections into and re-grounds targets from."""

    @property
    def t(self) -> float | None:
        """Time of the newest frame folded in; None before the first."""
        ...

    def step(self, frame: DetectionFrame) -> object: ...

    def snapshot(self) -> MemorySnapshot: ...


class FramePerception(Protocol):
    """Live frames to detections for the memory."""

    def perceive_frame(self, rgb: np.ndarray, camera: CameraInfo, t: float, frame: int) -> DetectionFrame: ...
