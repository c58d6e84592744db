"""The robot of a live task env as mplib (ManiSkill's motion planner) needs it, and the joint actions that
drive it. Resume an episode and move the arm:

    env = make_env("T1")
    restore_end_state(env, seed, load_end_state(episode_dir))
    planner = arm_planner(env)                      # Panda arm on the mobile base, tables as obstacles
    result = planner.plan_qpos_to_pose(goal_pose7, arm_qpos(env), time_step=1 / env.unwrapped.control_freq,
                                       use_point_cloud=True)
    for q in result["position"]:
        env.step(joint_action(env, arm=q, gripper=OPEN))

Control mode ``pd_joint_pos`` (``make_env``'s default): an action is 11 numbers, the absolute targets of the
base joints (x, y, yaw in the world frame), the seven arm joints, and the gripper in [-1, 1]. The planner is
an arm-only one (``panda_v2.urdf`` and its SRDF from ManiSkill, the robot's own arm and hand): its base is
``panda_link0``, which the mobile base carries, so after the base moves call :func:`sync_base`. Goal poses
are [x, y, z, qw, qx, qy, qz] of ``panda_hand_tcp`` in the world frame; ``TCP_DOWN`` points the gripper at
the table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from occ4m.sim.layout import TABLE_B_OFFSET_Y, TABLE_SIZE
from occ4m.sim.robot import ARM_JOINTS, GRIPPER_JOINTS, PANDA_DIR

OPEN = 1.0
CLOSED = -1.0
#: TCP orientation (qw, qx, qy, qz) with the gripper pointing straight down, fingers closing along y
TCP_DOWN = (0.0, 1.0, 0.0, 0.0)
#: gripper joint range of the controller (metres per finger): action -1 -> lower, 1 -> upper
_GRIPPER_RANGE = (-0.01, 0.04)


def _u(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def robot_qpos(env: Any) -> np.ndarray:
    """All 12 joint positions: base x, y, yaw, 7 arm joints, 2 finger joints."""
    q: np.ndarray = _u(env).agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)
    return q


def arm_qpos(env: Any) -> np.ndarray:
    """The 9 joint positions the arm planner works on (7 arm joints, 2 fingers)."""
    return robot_qpos(env)[3:]


def gripper_command(env: Any) -> float:
    """The gripper action that keeps the fingers where they are."""
    finger = float(robot_qpos(env)[10])
    lo, hi = _GRIPPER_RANGE
    return float(np.clip(2 * (finger - lo) / (hi - lo) - 1, -1.0, 1.0))


def joint_action(
    env: Any,
    base: np.ndarray | list[float] | None = None,
    arm: np.ndarray | list[float] | None = None,
    gripper: float | None = None,
) -> Any:
    """An 11-number ``pd_joint_pos`` action (a torch tensor [1, 11]); what is not given holds still."""
    import torch

    q = robot_qpos(env)
    b = q[:3] if base is None else np.asarray(base, dtype=np.float64)
    a = q[3:10] if arm is None else np.asarray(arm, dtype=np.float64)[:7]
    g = gripper_command(env) if gripper is None else float(gripper)
    return torch.as_tensor(np.r_[b, a, g], dtype=torch.float32)[None]


def hold_action(env: Any, gripper: float | None = None) -> Any:
    """The action that keeps base and arm where they are. The gripper stays at its current opening, which
    exerts no grip force: pass ``gripper=CLOSED`` to keep holding a grasped object."""
    return joint_action(env, gripper=gripper)


def link0_pose(env: Any) -> np.ndarray:
    """World pose [x, y, z, qw, qx, qy, qz] of the arm's base link (the planner's base)."""
    p: np.ndarray = _u(env).agent.robot.links_map["panda_link0"].pose.raw_pose[0].cpu().numpy()
    return p.astype(np.float64)


def table_points(env: Any, spacing: float = 0.01) -> np.ndarray:
    """Points on the top of every table of the task (table B only where the task has it), for mplib's point
    cloud collision checking."""
    hx, hy = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
    xs, ys = np.meshgrid(np.arange(-hx, hx + 1e-9, spacing), np.arange(-hy, hy + 1e-9, spacing))
    top = np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, -0.005)]
    tables = [top]
    if getattr(_u(env), "with_table_b", False):
        tables.append(top + [0.0, TABLE_B_OFFSET_Y, 0.0])
    return np.concatenate(tables)


def sync_base(planner: Any, env: Any) -> None:
    """Tell the planner where the arm's base is now (after the mobile base moved)."""
    planner.set_base_pose(link0_pose(env))


def arm_planner(
    env: Any, tables: bool = True, joint_vel_limit: float = 0.9, joint_acc_limit: float = 0.9
) -> Any:
    """An mplib Planner for the arm of ``env``'s robot, its base set to where the arm is mounted now and, with
    ``tables``, the table tops as a point cloud (plan with ``use_point_cloud=True``)."""
    import mplib

    links = [link.name for link in _u(env).agent.robot.get_links() if link.name.startswith("panda_")]
    planner = mplib.Planner(
        urdf=str(PANDA_DIR / "panda_v2.urdf"),
        srdf=str(PANDA_DIR / "panda_v2.srdf"),
        move_group="panda_hand_tcp",
        user_link_names=links,
        user_joint_names=ARM_JOINTS + GRIPPER_JOINTS,
        joint_vel_limits=np.full(len(ARM_JOINTS), joint_vel_limit),
        joint_acc_limits=np.full(len(ARM_JOINTS), joint_acc_limit),
    )
    sync_base(planner, env)
    if tables:
        planner.update_point_cloud(table_points(env))
    return planner


def tcp_pose(env: Any) -> np.ndarray:
    """World pose [x, y, z, qw, qx, qy, qz] of ``panda_hand_tcp``."""
    p: np.ndarray = _u(env).agent.tcp.pose.raw_pose[0].cpu().numpy()
    return p.astype(np.float64)
