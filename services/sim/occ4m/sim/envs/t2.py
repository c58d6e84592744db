"""T2 temporal identity: markers appear one after another; blue cube -> first marker, red -> second."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import ObjSpec, cube, marker
from occ4m.sim.envs.script import Script, Timeline, planar, rounded, sample_positions
from occ4m.sim.envs.success import Placed, PlaceTarget
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, in_view

MARKER_COLORS = ["yellow", "magenta", "cyan", "orange", "green"]
GOAL = (
    "Put the blue cube on the first marker that appeared and the red cube on the second marker that appeared."
)


@register_env("OCC4M-T2-v1", max_episode_steps=500)
class T2Env(BaseTaskEnv):
    """
    **Task Description:**
    Temporal identity. A blue and a red cube stand on the table while three flat markers of different
    colours appear one after another. Goal: put the blue cube on the first marker and the red cube on the
    second marker.

    **Randomizations:**
    - positions of the cubes and markers on table A
    - colours of the markers (three of yellow, magenta, cyan, orange, green) and so their order
    - the number of frames between appearances

    **Success Conditions:**
    - the blue cube rests within 12 cm (planar) of the first marker and the red cube within 12 cm of the
      second marker, both resting on the table
    """

    task_name = "T2"

    def object_specs(self) -> list[ObjSpec]:
        return [cube("blue"), cube("red")] + [marker(c) for c in MARKER_COLORS]

    def make_script(self, rng: np.random.Generator) -> Script:
        colors = [str(c) for c in rng.choice(MARKER_COLORS, size=3, replace=False)]
        names = ["blue_cube", "red_cube"] + [f"{c}_marker" for c in colors]
        for _ in range(100):
            xy = sample_positions(rng, 5, (-0.18, 0.14), (-0.22, 0.22), 0.12)
            if in_view(HOME_BASE, np.c_[xy, np.zeros(5)], margin=20):
                break
        tl = Timeline(names)
        tl.put("blue_cube", np.r_[xy[0], CUBE_HALF])
        tl.put("red_cube", np.r_[xy[1], CUBE_HALF])
        tl.snap(3)
        heights = {n: self.specs[n].height_m for n in names}
        for k, c in enumerate(colors):
            name = f"{c}_marker"
            tl.event("appear", object=name, order=k + 1)
            tl.put(name, np.r_[xy[2 + k], heights[name]])
            tl.snap(int(rng.integers(3, 5)))
        m1, m2 = (np.r_[xy[2], 0.0], np.r_[xy[3], 0.0])
        gt = {
            "transfers": [
                {
                    "pick": {
                        "object": "blue_cube",
                        "label": "blue cube",
                        "position": rounded(np.r_[xy[0], CUBE_HALF]),
                    },
                    "place": {"position": rounded(m1), "reference": names[2], "what": "first marker"},
                },
                {
                    "pick": {
                        "object": "red_cube",
                        "label": "red cube",
                        "position": rounded(np.r_[xy[1], CUBE_HALF]),
                    },
                    "place": {"position": rounded(m2), "reference": names[3], "what": "second marker"},
                },
            ],
            "identities": {"first_marker": names[2], "second_marker": names[3], "third_marker": names[4]},
            "frame_constraints": {"pick_frame": None, "place_frame": None},
        }
        success = Placed(
            (PlaceTarget("blue_cube", planar(xy[2]), 0.12), PlaceTarget("red_cube", planar(xy[3]), 0.12))
        )
        return tl.script(GOAL, gt, success)
