"""Single-arm mobile Panda: the Panda arm of ManiSkill's ``panda_v2.urdf`` on a box base with virtual base
joints (x, y, yaw), as ManiSkill's ``fetch`` agent does, a mast with the egocentric ``shoulder`` camera, and a
``wrist`` camera on the hand.

The URDF is generated at import into a cache folder with absolute mesh paths. Two agents are registered:

- ``occ4m_mobile_panda``: the stock Panda visuals (textured ``.glb``, ~135k triangles, slow on lavapipe);
- ``occ4m_mobile_panda_lowpoly``: the collision meshes as visuals in flat colours (the recording default).

Base frame: origin on the floor (z = -TABLE_HEIGHT), x forward. The base joints are positions in the world
frame, so ``qpos[:3] = (x, y, yaw)`` is the base pose.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from pathlib import Path
from typing import Any, ClassVar

from occ4m.sim._vulkan import ensure_vulkan

ensure_vulkan()

import numpy as np  # noqa: E402
import sapien  # noqa: E402
import torch  # noqa: E402
from mani_skill import PACKAGE_ASSET_DIR  # noqa: E402
from mani_skill.agents.base_agent import BaseAgent, Keyframe  # noqa: E402
from mani_skill.agents.controllers import (  # noqa: E402
    PDJointPosControllerConfig,
    PDJointPosMimicControllerConfig,
    deepcopy_dict,
)
from mani_skill.agents.registration import register_agent  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import common, sapien_utils  # noqa: E402

from occ4m.sim.layout import (  # noqa: E402
    ARM_MOUNT,
    CAMERA_FOV,
    CAMERA_SIZE,
    SHOULDER_CAMERA_LOCAL,
    SHOULDER_CAMERA_PITCH,
    TABLE_HEIGHT,
    TUCKED_ARM_QPOS,
)

PANDA_DIR = Path(PACKAGE_ASSET_DIR) / "robots" / "panda"
BASE_JOINTS = ["root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"]
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
GRIPPER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]

# flat colours of the low-poly robot: light links, dark hand, so a mid-grey cover is distinct from it
_LOWPOLY_RGBA = {
    "default": "0.92 0.92 0.94 1",
    "hand": "0.2 0.2 0.22 1",
    "finger": "0.2 0.2 0.22 1",
}

_ZERO_INERTIAL = (
    '<inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>'
)


def _base_urdf(base_rgba: str) -> str:
    mx, my, mz = ARM_MOUNT
    cx, cy, cz = SHOULDER_CAMERA_LOCAL
    base_h = mz
    mast_h = cz - base_h
    return f"""
  <link name="root">{_ZERO_INERTIAL}</link>
  <link name="root_arm_1_link_1">{_ZERO_INERTIAL}</link>
  <link name="root_arm_1_link_2">{_ZERO_INERTIAL}</link>
  <joint name="root_x_axis_joint" type="prismatic">
    <parent link="root"/><child link="root_arm_1_link_1"/><axis xyz="1 0 0"/>
    <limit effort="1000" lower="-20" upper="20" velocity="1.0"/>
  </joint>
  <joint name="root_y_axis_joint" type="prismatic">
    <parent link="root_arm_1_link_1"/><child link="root_arm_1_link_2"/><axis xyz="0 1 0"/>
    <limit effort="1000" lower="-20" upper="20" velocity="1.0"/>
  </joint>
  <joint name="root_z_rotation_joint" type="continuous">
    <parent link="root_arm_1_link_2"/><child link="mobile_base"/><axis xyz="0 0 1"/>
  </joint>
  <link name="mobile_base">
    <inertial><origin xyz="0 0 {base_h / 2}"/><mass value="60"/>
      <inertia ixx="2" ixy="0" ixz="0" iyy="2" iyz="0" izz="2"/></inertial>
    <visual><origin xyz="0 0 {base_h / 2}"/><geometry><box size="0.44 0.44 {base_h}"/></geometry>
      <material name="base"><color rgba="{base_rgba}"/></material></visual>
    <collision><origin xyz="0 0 {base_h / 2}"/><geometry><box size="0.44 0.44 {base_h}"/></geometry></collision>
    <visual><origin xyz="{cx - 0.03} {cy} {base_h + mast_h / 2}"/><geometry><box size="0.04 0.04 {mast_h}"/></geometry>
      <material name="base"><color rgba="{base_rgba}"/></material></visual>
  </link>
  <link name="shoulder_camera_link">{_ZERO_INERTIAL}</link>
  <joint name="shoulder_camera_joint" type="fixed">
    <origin rpy="0 {SHOULDER_CAMERA_PITCH} 0" xyz="{cx} {cy} {cz}"/>
    <parent link="mobile_base"/><child link="shoulder_camera_link"/>
  </joint>
  <joint name="arm_mount_joint" type="fixed">
    <origin rpy="0 0 0" xyz="{mx} {my} {mz}"/>
    <parent link="mobile_base"/><child link="panda_link0"/>
  </joint>
"""


def _lowpoly(urdf: str) -> str:
    """Swap every textured visual mesh for its collision mesh with a flat colour."""

    def repl(match: re.Match[str]) -> str:
        name = match.group(1)
        rgba = _LOWPOLY_RGBA.get(name, _LOWPOLY_RGBA["default"])
        return (
            f'<mesh filename="{PANDA_DIR}/franka_description/meshes/collision/{name}.stl"/>'
            f'</geometry><material name="lp_{name}"><color rgba="{rgba}"/></material>'
        )

    return re.sub(r'<mesh filename="[^"]*meshes/visual/(\w+)\.glb"/>\s*</geometry>', repl, urdf)


def build_urdf(lowpoly: bool) -> str:
    """URDF text of the mobile Panda (absolute mesh paths)."""
    src = (PANDA_DIR / "panda_v2.urdf").read_text()
    src = src.replace('filename="franka_description/', f'filename="{PANDA_DIR}/franka_description/')
    if lowpoly:
        src = _lowpoly(src)
    body = src.split("<robot", 1)[1]
    body = body.split(">", 1)[1]
    base_rgba = "0.25 0.27 0.32 1"
    return f'<?xml version="1.0"?>\n<robot name="occ4m_mobile_panda">{_base_urdf(base_rgba)}{body}'


def write_urdf(lowpoly: bool) -> str:
    text = build_urdf(lowpoly)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = Path(os.environ.get("OCC4M_CACHE", Path(tempfile.gettempdir()) / "occ4m-sim"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"mobile_panda_{'lowpoly' if lowpoly else 'stock'}_{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return str(path)


def base_qpos(x: float, y: float, yaw: float) -> np.ndarray:
    """Full robot qpos for a base pose with the arm tucked and the gripper open."""
    return np.concatenate([[x, y, yaw], TUCKED_ARM_QPOS, [0.04, 0.04]]).astype(np.float32)


class _MobilePandaBase(BaseAgent):
    urdf_config: ClassVar[Any] = dict(
        _materials=dict(gripper=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0)),
        link=dict(
            panda_leftfinger=dict(material="gripper", patch_radius=0.1, min_patch_radius=0.1),
            panda_rightfinger=dict(material="gripper", patch_radius=0.1, min_patch_radius=0.1),
        ),
    )
    keyframes: ClassVar[Any] = dict(
        rest=Keyframe(qpos=base_qpos(-0.62, 0.0, 0.0), pose=sapien.Pose(p=[0, 0, -TABLE_HEIGHT]))
    )
    base_joint_names = BASE_JOINTS
    arm_joint_names = ARM_JOINTS
    gripper_joint_names = GRIPPER_JOINTS
    ee_link_name = "panda_hand_tcp"

    @property
    def _sensor_configs(self) -> list[CameraConfig]:
        # SAPIEN camera frame: x forward, y left, z up; the wrist camera looks along the hand's z axis
        return [
            CameraConfig(
                uid="shoulder",
                pose=sapien.Pose(),
                width=CAMERA_SIZE,
                height=CAMERA_SIZE,
                fov=CAMERA_FOV,
                near=0.01,
                far=20,
                mount=self.robot.links_map["shoulder_camera_link"],
            ),
            CameraConfig(
                uid="wrist",
                pose=sapien.Pose(p=[0.06, 0.0, 0.02], q=[0.7071068, 0.0, -0.7071068, 0.0]),
                width=CAMERA_SIZE,
                height=CAMERA_SIZE,
                fov=1.4,
                near=0.01,
                far=20,
                mount=self.robot.links_map["panda_hand"],
            ),
        ]

    @property
    def _controller_configs(self) -> dict[str, Any]:
        stiff, damp, force = 1e3, 1e2, 100
        arm = PDJointPosControllerConfig(
            self.arm_joint_names, None, None, stiff, damp, force, normalize_action=False
        )
        gripper = PDJointPosMimicControllerConfig(
            self.gripper_joint_names,
            lower=-0.01,
            upper=0.04,
            stiffness=stiff,
            damping=damp,
            force_limit=force,
            mimic={"panda_finger_joint2": {"joint": "panda_finger_joint1"}},
        )
        base = PDJointPosControllerConfig(
            self.base_joint_names, None, None, 1e5, 1e4, 1e4, normalize_action=False
        )
        # one control mode: absolute base and arm joint targets (occ4m.sim.record.make_env)
        return deepcopy_dict(dict(pd_joint_pos=dict(base=base, arm=arm, gripper=gripper)))

    def _after_init(self) -> None:
        links = self.robot.get_links()
        self.finger1_link = sapien_utils.get_obj_by_name(links, "panda_leftfinger")
        self.finger2_link = sapien_utils.get_obj_by_name(links, "panda_rightfinger")
        self.tcp = sapien_utils.get_obj_by_name(links, self.ee_link_name)

    def is_grasping(self, object: Any = None, min_force: float = 0.5, max_angle: float = 85) -> Any:
        """As ManiSkill's Panda: both fingers push on the object from opposite sides."""
        lf = self.scene.get_pairwise_contact_forces(self.finger1_link, object)
        rf = self.scene.get_pairwise_contact_forces(self.finger2_link, object)
        ldir = self.finger1_link.pose.to_transformation_matrix()[..., :3, 1]
        rdir = -self.finger2_link.pose.to_transformation_matrix()[..., :3, 1]
        lang = common.compute_angle_between(ldir, lf)
        rang = common.compute_angle_between(rdir, rf)
        lflag = (torch.linalg.norm(lf, axis=1) >= min_force) & (torch.rad2deg(lang) <= max_angle)
        rflag = (torch.linalg.norm(rf, axis=1) >= min_force) & (torch.rad2deg(rang) <= max_angle)
        return lflag & rflag


@register_agent()
class MobilePanda(_MobilePandaBase):
    uid = "occ4m_mobile_panda"
    urdf_path = write_urdf(lowpoly=False)


@register_agent()
class MobilePandaLowPoly(_MobilePandaBase):
    uid = "occ4m_mobile_panda_lowpoly"
    urdf_path = write_urdf(lowpoly=True)
