"""The executor's settings: one validated object, the paper's values as defaults where it gives one."""

from __future__ import annotations

from dataclasses import dataclass

from occ4m.executor.binding import CHUNK_S

#: The arm above the table in front of the base, fingers down: where picks and places start from.
READY_ARM_QPOS = (0.0, 0.1, 0.0, -2.2, 0.0, 2.3, 0.785)


@dataclass(frozen=True)
class ExecutorConfig:
    """Executor settings; the paper's values are the defaults where it gives one."""

    chunk_s: float = CHUNK_S  # paper Appendix A: the cue is re-grounded at 0.8 s action-chunk boundaries
    frame_every: int = 2  # control steps between live frames (20 Hz control -> 10 Hz, the recording rate)
    camera: str = "shoulder"
    replan_tol_m: float = 0.01  # re-plan the arm when the re-grounded target moved farther than this
    pregrasp_m: float = 0.10  # approach height above the target
    lift_m: float = 0.15  # lift height after a grasp, above the table
    min_hold_z: float = 0.025  # a held object's centre never goes below this (a cube's half size)
    place_clear_m: float = 0.008  # released this far above its resting height
    drop_m: float = 0.10  # drop: released this far above the target
    gripper_steps: int = 10
    settle_steps: int = 10
    held_min_width: float = 0.004  # finger joint (m) above which something is between the fingers
    base_speed: float = 0.3  # m/s, navigate (paper Section 2.3: straight line with a velocity ramp)
    base_accel: float = 0.6  # m/s^2
    standoff: tuple[float, float] = (0.65, 0.0)  # navigate: the target ends this far ahead of the base
    max_advance_m: float = 0.0  # navigate never drives the base farther forward than this (table edges)
    max_reach_m: float = 0.70  # planar reach from the arm mount; farther targets shift the base first
    ready_arm_qpos: tuple[float, ...] = READY_ARM_QPOS

    def __post_init__(self) -> None:
        if self.frame_every < 1:
            raise ValueError(f"frame_every must be at least 1 control step, got {self.frame_every}")
        if not self.chunk_s > 0:
            raise ValueError(f"chunk_s must be positive (math.inf: never re-ground), got {self.chunk_s}")
        if len(self.ready_arm_qpos) != 7:
            raise ValueError(f"ready_arm_qpos must hold the 7 arm joints, got {len(self.ready_arm_qpos)}")
