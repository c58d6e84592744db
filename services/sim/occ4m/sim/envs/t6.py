"""T6 multi-instance identity: red and green cubes all turn blue in place; sort them into two bins by their
original colour."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import ObjSpec, cube
from occ4m.sim.envs.script import Script, Timeline, rounded, sample_positions
from occ4m.sim.envs.success import Placed, PlaceTarget
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, in_view

N_CUBES = 4
GOAL = (
    "The cubes were red or green before they all turned blue. Put the cubes that were red in the left bin "
    "and the cubes that were green in the right bin."
)


@register_env("OCC4M-T6-v1", max_episode_steps=1500)
class T6Env(BaseTaskEnv):
    """
    **Task Description:**
    Multi-instance identity. Four cubes, some red and some green, stand on the table; all of them turn blue
    in place (each is swapped for an identical blue cube in the same pose). Goal: put the cubes that were red
    into the left bin and those that were green into the right bin (left/right as seen by the robot).

    **Randomizations:**
    - the number of red cubes (1-3; the rest are green) and the cube positions
    - the frame at which the colours change

    **Success Conditions:**
    - every cube rests within 12 cm (planar) of the centre of the bin of its original colour
    """

    task_name = "T6"
    bins: ClassVar[dict[str, tuple[float, float]]] = {"bin_left": (0.14, 0.28), "bin_right": (0.14, -0.28)}

    def object_specs(self) -> list[ObjSpec]:
        return (
            [cube("red", i) for i in range(N_CUBES - 1)]
            + [cube("green", i) for i in range(N_CUBES - 1)]
            + [cube("blue", i) for i in range(N_CUBES)]
        )

    def make_script(self, rng: np.random.Generator) -> Script:
        n_red = int(rng.integers(1, N_CUBES))
        colors = ["red"] * n_red + ["green"] * (N_CUBES - n_red)
        colors = [colors[i] for i in rng.permutation(N_CUBES)]
        counters = {"red": 0, "green": 0}
        originals = []
        for c in colors:
            originals.append(f"{c}_cube_{counters[c]}")
            counters[c] += 1
        blues = [f"blue_cube_{k}" for k in range(N_CUBES)]
        for _ in range(200):
            xy = sample_positions(rng, N_CUBES, (-0.2, 0.06), (-0.14, 0.14), 0.09)
            if in_view(HOME_BASE, np.c_[xy, np.zeros(N_CUBES)], 20):
                break
        tl = Timeline(originals + blues)
        for k, n in enumerate(originals):
            tl.put(n, np.r_[xy[k], CUBE_HALF])
        tl.snap(int(rng.integers(4, 7)))
        tl.event("recolor", objects=originals, to=blues)
        for k in range(N_CUBES):
            tl.put(originals[k], None)
            tl.put(blues[k], np.r_[xy[k], CUBE_HALF])
        tl.snap(int(rng.integers(6, 9)))
        bin_of = {"red": "bin_left", "green": "bin_right"}
        transfers = [
            {
                "pick": {
                    "object": blues[k],
                    "label": "blue cube",
                    "position": rounded(np.r_[xy[k], CUBE_HALF]),
                    "original_color": colors[k],
                    "was": originals[k],
                },
                "place": {
                    "position": [*self.bins[bin_of[colors[k]]], 0.0],
                    "reference": bin_of[colors[k]],
                    "what": f"{bin_of[colors[k]].split('_')[1]} bin",
                },
            }
            for k in range(N_CUBES)
        ]
        gt = {
            "transfers": transfers,
            "identities": {blues[k]: colors[k] for k in range(N_CUBES)},
            "counts": {"red": n_red, "green": N_CUBES - n_red},
            "frame_constraints": {"pick_frame": None, "place_frame": None},
            "scored": "pick",
        }
        success = Placed(
            tuple(PlaceTarget(blues[k], self.bins[bin_of[colors[k]]], 0.12) for k in range(N_CUBES))
        )
        return tl.script(GOAL, gt, success, bins={"red": "bin_left", "green": "bin_right"})
