"""The acting half of the loop: commands to the robot, its state, the episode and the executor's status.

A `RobotCommand` names the robot state it was computed from (`state_seq`, `state_t`): the robot refuses a
command whose state is older than its staleness limit or whose `seq` does not increase, so it never moves
on a stale or replayed command, whatever the clocks of the two hosts say. Joint and base targets are
positions (the skills plan paths; a position target held is a stop), the gripper is -1 (closed) … 1 (open).
"""

from __future__ import annotations

from typing import Annotated, Literal, get_args

from pydantic import BaseModel, Field

from occ4m.schemas.plan import Plan
from occ4m.schemas.types import MESSAGE, Finite, Time

#: A joint position in radians (a revolute joint never needs more than one turn either way).
JointAngle = Annotated[float, Field(ge=-6.2832, le=6.2832, allow_inf_nan=False)]
#: A planar base pose target or reading [x, y, yaw] (metres, metres, radians).
BasePose = Annotated[
    list[Annotated[float, Field(ge=-1e4, le=1e4, allow_inf_nan=False)]],
    Field(min_length=3, max_length=3, description="[x, y, yaw] in metres and radians, world frame"),
]
Seq = Annotated[int, Field(ge=0, description="strictly increasing per sender")]


class RobotCommand(BaseModel):
    """`occ4m/<robot>/robot/command`: one control step's targets (published with BLOCK)."""

    model_config = MESSAGE

    seq: Seq
    state_seq: int = Field(ge=0, description="seq of the RobotState this command was computed from")
    state_t: Time = Field(description="t of that RobotState (the robot's own clock)")
    arm: list[JointAngle] = Field(min_length=1, max_length=16, description="arm joint position targets, rad")
    gripper: float = Field(ge=-1.0, le=1.0, allow_inf_nan=False, description="-1 closed … 1 open")
    base: BasePose | None = Field(default=None, description="base pose target; null for a fixed base")


class RobotState(BaseModel):
    """`occ4m/<robot>/robot/state`, at the control rate: what the executor plans from."""

    model_config = MESSAGE

    seq: Seq
    t: Time
    arm: list[Finite] = Field(min_length=1, max_length=16, description="arm joint positions, rad")
    fingers: list[Finite] = Field(min_length=1, max_length=4, description="finger joint positions, m")
    gripper: float = Field(ge=-1.0, le=1.0, allow_inf_nan=False, description="last gripper target")
    base: BasePose | None = None
    mount_pose: list[Finite] = Field(
        min_length=7, max_length=7, description="arm mount in the world [x, y, z, qw, qx, qy, qz]"
    )
    control_dt: float = Field(gt=0.0, le=1.0, allow_inf_nan=False)
    last_command_seq: int | None = Field(default=None, ge=0)
    holding: bool = Field(default=False, description="the watchdog holds the robot (no fresh command)")
    frame: int | None = Field(
        default=None, ge=0, description="index of the last camera frame published (null before the first)"
    )
    rejected: dict[str, int] = Field(
        default_factory=dict, description="commands refused so far, by reason (never executed)"
    )


EpisodePhase = Literal["observing", "acting", "done"]
EPISODE_PHASES: tuple[str, ...] = get_args(EpisodePhase)


class EpisodeStatus(BaseModel):
    """`occ4m/<robot>/sim/episode`: which episode the live robot runs and how far it is."""

    model_config = MESSAGE

    task: str = Field(min_length=1, max_length=64)
    seed: int = Field(ge=0)
    goal: str = Field(min_length=1, max_length=2000)
    phase: EpisodePhase
    t: Time
    success: bool | None = Field(default=None, description="the task's native criterion, once judged")


ExecutorState = Literal["idle", "running", "holding", "done", "failed"]
EXECUTOR_STATES: tuple[str, ...] = get_args(ExecutorState)


class ExecutorStatus(BaseModel):
    """`occ4m/<robot>/executor/status`: on every change and at least once a second."""

    model_config = MESSAGE

    state: ExecutorState
    t: Finite = Field(description="the executor's wall clock, seconds")
    plan: Plan | None = None
    plan_id: str | None = Field(default=None, max_length=128)
    step: int | None = Field(default=None, ge=0)
    reason: str | None = Field(default=None, max_length=2000, description="why holding or failed")
