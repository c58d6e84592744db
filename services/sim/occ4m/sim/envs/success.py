"""The kinds of native success criterion a task states (ManiSkill's ``evaluate``): objects resting at their
targets, or an object in the gripper. Each task builds its own in ``make_script``; episode.json records it
as ``e2e`` (:meth:`Placed.as_json`, :meth:`Grasped.as_json`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch

from occ4m.sim.layout import CUBE_HALF

if TYPE_CHECKING:
    from occ4m.sim.envs.base import BaseTaskEnv

#: highest centre of a resting object: a cube on the table, with 1 cm to spare (higher: held, or on another)
RESTING_MAX_Z = CUBE_HALF + 0.01
#: lowest centre of a resting object (lower: fallen off the table)
RESTING_MIN_Z = -0.05


@dataclass(frozen=True)
class PlaceTarget:
    """``object`` must rest with its centre within ``radius`` (planar, metres) of ``target`` (x, y)."""

    object: str
    target: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Placed:
    """Every target's object rests on the table (centre z between RESTING_MIN_Z and ``max_z``) within its
    radius of its target. Also reports ``max_error_m``, the largest planar distance to a target."""

    items: tuple[PlaceTarget, ...]
    max_z: float = RESTING_MAX_Z
    kind: ClassVar[str] = "place"

    def evaluate(self, env: BaseTaskEnv) -> dict[str, torch.Tensor]:
        ok = torch.ones(env.num_envs, dtype=torch.bool)
        errors = []
        for item in self.items:
            p = env.actors[item.object].pose.p
            d = torch.linalg.norm(p[:, :2] - torch.as_tensor(list(item.target), dtype=p.dtype), dim=1)
            errors.append(d)
            ok &= (d < item.radius) & (p[:, 2] < self.max_z) & (p[:, 2] > RESTING_MIN_Z)
        return {"success": ok, "max_error_m": torch.stack(errors).max(0).values}

    def as_json(self) -> dict[str, Any]:
        """``{"kind": "place", "items": [{"object", "target": [x, y], "radius"}], "max_z"}``"""
        items = [{"object": i.object, "target": list(i.target), "radius": i.radius} for i in self.items]
        return {"kind": self.kind, "items": items, "max_z": self.max_z}


@dataclass(frozen=True)
class Grasped:
    """The robot holds ``object`` between its fingers (``is_grasping`` of the agent)."""

    object: str
    kind: ClassVar[str] = "grasp"

    def evaluate(self, env: BaseTaskEnv) -> dict[str, torch.Tensor]:
        return {"success": env.agent.is_grasping(env.actors[self.object])}

    def as_json(self) -> dict[str, Any]:
        """``{"kind": "grasp", "object"}``"""
        return {"kind": self.kind, "object": self.object}


Criterion = Placed | Grasped
