"""T5 cross-view association: a sign vanishes on table A; the robot drives to table B and back; place the
query-colour cube from table B at the remembered location of the query-colour sign on table A."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import ObjSpec, cube, sign
from occ4m.sim.envs.script import Script, Timeline, lerp, planar, rounded, sample_positions
from occ4m.sim.envs.success import Placed, PlaceTarget
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, TABLE_B_OFFSET_Y, in_view

COLORS = ["red", "green", "blue", "yellow", "magenta"]


@register_env("OCC4M-T5-v1", max_episode_steps=800)
class T5Env(BaseTaskEnv):
    """
    **Task Description:**
    Cross-view association. Three flat signs of different colours lie on table A; the query-colour sign
    vanishes. The robot then drives sideways to table B, where three cubes of the same colours stand, and
    back to table A. Goal: take the query-colour cube from table B and place it where the query-colour sign
    was on table A.

    **Randomizations:**
    - the three colours (from red, green, blue, yellow, magenta) and which one is queried
    - positions of the signs on table A and of the cubes on table B
    - frame counts of the phases

    **Success Conditions:**
    - the query-colour cube rests on table A within 12 cm (planar) of the vanished sign's location
    """

    task_name = "T5"
    tables: ClassVar[dict[str, tuple[float, float]]] = {
        "table_a": (0.0, 0.0),
        "table_b": (0.0, TABLE_B_OFFSET_Y),
    }

    def object_specs(self) -> list[ObjSpec]:
        return [sign(c) for c in COLORS] + [cube(c) for c in COLORS]

    def make_script(self, rng: np.random.Generator) -> Script:
        colors = [str(c) for c in rng.choice(COLORS, size=3, replace=False)]
        query = colors[int(rng.integers(3))]
        signs = [f"{c}_sign" for c in colors]
        cubes = [f"{c}_cube" for c in colors]
        home = np.asarray(HOME_BASE, dtype=float)
        at_b = home + [0.0, TABLE_B_OFFSET_Y, 0.0]
        for _ in range(200):
            a = sample_positions(rng, 3, (-0.18, 0.14), (-0.22, 0.22), 0.13)
            b = sample_positions(rng, 3, (-0.18, 0.14), (-0.22, 0.22), 0.1, offset=(0.0, TABLE_B_OFFSET_Y))
            if in_view(home, np.c_[a, np.zeros(3)], 20) and in_view(at_b, np.c_[b, np.zeros(3)], 20):
                break
        names = signs + cubes
        tl = Timeline(names)
        for k in range(3):
            tl.put(signs[k], np.r_[a[k], self.specs[signs[k]].height_m])
            tl.put(cubes[k], np.r_[b[k], CUBE_HALF])
        tl.snap(int(rng.integers(4, 6)))
        last_seen = tl.frame - 1
        qs = f"{query}_sign"
        sign_pos = np.r_[a[colors.index(query)], 0.0]
        tl.event("vanish", object=qs)
        tl.put(qs, None)
        tl.snap(2)
        tl.event("drive", to="table_b")
        for p in lerp(home, at_b, 5):
            tl.base = p
            tl.snap()
        tl.snap(int(rng.integers(2, 4)))
        tl.event("drive", to="table_a")
        for p in lerp(at_b, home, 5):
            tl.base = p
            tl.snap()
        qc = f"{query}_cube"
        gt = {
            "transfers": [
                {
                    "pick": {
                        "object": qc,
                        "label": f"{query} cube",
                        "position": rounded(np.r_[b[colors.index(query)], CUBE_HALF]),
                    },
                    "place": {
                        "position": rounded(sign_pos),
                        "reference": qs,
                        "what": f"remembered location of the {query} sign on table A",
                    },
                }
            ],
            "identities": {"query_color": query, "pick": qc, "sign": qs},
            "frame_constraints": {"pick_frame": None, "place_frame": last_seen},
        }
        success = Placed((PlaceTarget(qc, planar(sign_pos), 0.12),))
        goal = f"Take the {query} cube from table B and place it where the {query} sign was on table A."
        # the goal names both tables: episode.json says where they are
        tables = {name: [x, y, 0.0] for name, (x, y) in self.tables.items()}
        return tl.script(goal, gt, success, tables=tables)
