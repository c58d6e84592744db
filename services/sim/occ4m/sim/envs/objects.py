"""The movable objects a task may use (cubes, flat markers, signs, grey covers): their specs and how each
is built as a SAPIEN actor."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import sapien
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.structs import Actor

from occ4m.sim.envs.palette import rgb
from occ4m.sim.layout import CUBE_HALF

COVER_HALF = 0.036  # outer half width of a cover
COVER_HEIGHT = 0.07
COVER_WALL = 0.005
MARKER_RADIUS = 0.035
MARKER_THICK = 0.002
SIGN_HALF = 0.04
SIGN_THICK = 0.006


@dataclass
class ObjSpec:
    """An actor a task may use. ``height_m``: centre height above the table (the pose's z on the table)."""

    name: str
    kind: str  # cube | marker | sign | cover
    color: str  # palette name or "grey"
    label: str
    height_m: float
    dynamic: bool = True

    def meta(self) -> dict[str, Any]:
        """The object's entry in episode.json's ``objects``."""
        return {
            "name": self.name,
            "label": self.label,
            "kind": self.kind,
            "color": self.color,
            "rgb": [round(float(c), 3) for c in rgb(self.color)],
            "height_m": self.height_m,
        }


def cube(color: str, idx: int | None = None) -> ObjSpec:
    name = f"{color}_cube" if idx is None else f"{color}_cube_{idx}"
    return ObjSpec(name, "cube", color, f"{color} cube", CUBE_HALF)


def marker(color: str) -> ObjSpec:
    """A flat disc on the table, seen but not touched (kinematic, no collision)."""
    return ObjSpec(f"{color}_marker", "marker", color, f"{color} marker", MARKER_THICK / 2, dynamic=False)


def sign(color: str) -> ObjSpec:
    return ObjSpec(f"{color}_sign", "sign", color, f"{color} sign", SIGN_THICK / 2)


def cover(idx: int) -> ObjSpec:
    return ObjSpec(f"cover_{idx}", "cover", "grey", "grey cover", COVER_HEIGHT / 2)


def build_object(scene: ManiSkillScene, spec: ObjSpec, pose: np.ndarray) -> Actor:
    """The actor of ``spec``, created at ``pose`` (its centre [x, y, z]; upright)."""
    mat = sapien.render.RenderMaterial(base_color=[*rgb(spec.color), 1.0])
    b = scene.create_actor_builder()
    if spec.kind == "cube":
        h = [CUBE_HALF] * 3
        b.add_box_collision(half_size=h)
        b.add_box_visual(half_size=h, material=mat)
    elif spec.kind == "marker":
        b.add_cylinder_visual(
            radius=MARKER_RADIUS,
            half_length=MARKER_THICK / 2,
            material=mat,
            pose=sapien.Pose(q=[0.7071068, 0, 0.7071068, 0]),
        )
    elif spec.kind == "sign":
        h = [SIGN_HALF, SIGN_HALF, SIGN_THICK / 2]
        b.add_box_collision(half_size=h)
        b.add_box_visual(half_size=h, material=mat)
    elif spec.kind == "cover":
        # open-bottomed box with a knob on top: it can hide a cube and be grasped by the knob
        hz = COVER_HEIGHT / 2
        t = COVER_WALL / 2
        a = COVER_HALF
        parts = [
            ([0, 0, hz - t], [a, a, t]),
            ([a - t, 0, -t], [t, a, hz - t]),
            ([-a + t, 0, -t], [t, a, hz - t]),
            ([0, a - t, -t], [a - 2 * t, t, hz - t]),
            ([0, -a + t, -t], [a - 2 * t, t, hz - t]),
            ([0, 0, hz + 0.012], [0.012, 0.012, 0.012]),
        ]
        for p, hs in parts:
            b.add_box_collision(sapien.Pose(p=p), half_size=hs)
            b.add_box_visual(sapien.Pose(p=p), half_size=hs, material=mat)
    else:
        raise ValueError(spec.kind)
    b.initial_pose = sapien.Pose(p=pose.tolist())
    if spec.dynamic:
        return b.build(name=spec.name)
    return b.build_kinematic(name=spec.name)
