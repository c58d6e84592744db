"""The fixed scene of the tasks: lights, the floor, tables and bins (static actors)."""

from __future__ import annotations

import sapien
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs import Actor

from occ4m.sim.envs.palette import BIN_RGB, FLOOR_RGB, RGB, TABLE_RGB
from occ4m.sim.layout import TABLE_HEIGHT, TABLE_SIZE, TABLE_THICKNESS

BIN_HALF = 0.09  # outer half width of a bin
BIN_WALL = 0.008
BIN_HEIGHT = 0.04
TABLE_LEG_HALF = 0.025
TABLE_LEG_INSET = 0.04  # from the table top's edges to a leg's centre


def add_lights(scene: ManiSkillScene) -> None:
    scene.set_ambient_light([0.45, 0.45, 0.45])
    scene.add_directional_light([0.3, 0.2, -1], [0.9, 0.9, 0.9])
    scene.add_directional_light([-0.5, -0.3, -1], [0.35, 0.35, 0.35])


def _static_box(
    scene: ManiSkillScene,
    name: str,
    center: tuple[float, float, float],
    half: tuple[float, float, float],
    color: RGB,
) -> Actor:
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=half)
    b.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(base_color=[*color, 1.0]))
    b.initial_pose = sapien.Pose(p=list(center))
    return b.build_static(name=name)


def build_floor(scene: ManiSkillScene) -> None:
    """A plane collision at z = -TABLE_HEIGHT with a large flat box as its visual."""
    floor = scene.create_actor_builder()
    floor.add_plane_collision(sapien.Pose(p=[0, 0, -TABLE_HEIGHT], q=[0.7071068, 0, -0.7071068, 0]))
    floor.add_box_visual(
        sapien.Pose(p=[0, 0, -TABLE_HEIGHT - 0.01]),
        half_size=[60, 60, 0.01],
        material=sapien.render.RenderMaterial(base_color=[*FLOOR_RGB, 1.0]),
    )
    floor.initial_pose = sapien.Pose()
    floor.build_static(name="floor")


def build_table(scene: ManiSkillScene, name: str, x: float, y: float) -> None:
    """A table whose top surface is centred at (x, y, 0), on four legs down to the floor."""
    hx, hy = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
    _static_box(scene, name, (x, y, -TABLE_THICKNESS / 2), (hx, hy, TABLE_THICKNESS / 2), TABLE_RGB)
    leg_h = (TABLE_HEIGHT - TABLE_THICKNESS) / 2
    for i, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        _static_box(
            scene,
            f"{name}_leg{i}",
            (x + sx * (hx - TABLE_LEG_INSET), y + sy * (hy - TABLE_LEG_INSET), -TABLE_THICKNESS - leg_h),
            (TABLE_LEG_HALF, TABLE_LEG_HALF, leg_h),
            TABLE_RGB,
        )


def build_bin(scene: ManiSkillScene, name: str, x: float, y: float) -> None:
    """An open square bin (four walls, no floor) standing on the table, centred at (x, y)."""
    half, wall, height = BIN_HALF, BIN_WALL, BIN_HEIGHT
    b = scene.create_actor_builder()
    mat = sapien.render.RenderMaterial(base_color=[*BIN_RGB, 1.0])
    for px, py, hx, hy in [
        (half - wall, 0, wall, half),
        (-half + wall, 0, wall, half),
        (0, half - wall, half, wall),
        (0, -half + wall, half, wall),
    ]:
        pose = sapien.Pose(p=[px, py, height / 2])
        b.add_box_collision(pose, half_size=[hx, hy, height / 2])
        b.add_box_visual(pose, half_size=[hx, hy, height / 2], material=mat)
    b.initial_pose = sapien.Pose(p=[x, y, 0])
    b.build_static(name=name)
