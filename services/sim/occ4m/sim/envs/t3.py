"""T3 event history: three cubes move one after another; pick the second mover, place it at the first
mover's pre-motion pose."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import ObjSpec, cube
from occ4m.sim.envs.script import Script, Timeline, lerp, planar, rounded, sample_positions
from occ4m.sim.envs.success import Placed, PlaceTarget
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, in_view

COLORS = ["red", "green", "blue", "yellow", "magenta", "cyan", "orange"]
GOAL = "Pick up the cube that moved second and place it where the cube that moved first was before it moved."


@register_env("OCC4M-T3-v1", max_episode_steps=500)
class T3Env(BaseTaskEnv):
    """
    **Task Description:**
    Event history. Three cubes of different colours stand on the table and move one after another, each
    sliding 15-25 cm to a new place. Goal: pick up the cube that moved second and place it at the position
    the first mover had before it moved.

    **Randomizations:**
    - the three colours (from red, green, blue, yellow, magenta, cyan, orange)
    - initial positions, the order of the movers and their destinations
    - pauses between motions

    **Success Conditions:**
    - the second mover rests on the table within 8 cm (planar) of the first mover's pre-motion position
    """

    task_name = "T3"

    def object_specs(self) -> list[ObjSpec]:
        return [cube(c) for c in COLORS]

    def make_script(self, rng: np.random.Generator) -> Script:
        colors = [str(c) for c in rng.choice(COLORS, size=3, replace=False)]
        names = [f"{c}_cube" for c in colors]
        order = [int(i) for i in rng.permutation(3)]
        xlim, ylim = (-0.18, 0.14), (-0.22, 0.22)
        while True:
            start = sample_positions(rng, 3, xlim, ylim, 0.12)
            cur = start.copy()
            dests = []
            ok = True
            for i in order:
                others = [cur[j] for j in range(3) if j != i] + [start[order[0]]]
                for _ in range(200):
                    d = sample_positions(rng, 1, xlim, ylim, 0.0, avoid=None)[0]
                    dist = np.linalg.norm(d - cur[i])
                    if 0.15 <= dist <= 0.25 and all(np.linalg.norm(d - o) >= 0.1 for o in others):
                        break
                else:
                    ok = False
                    break
                dests.append(d)
                cur[i] = d
            pts = np.r_[start, np.stack(dests)] if ok else start
            if ok and in_view(HOME_BASE, np.c_[pts, np.zeros(len(pts))], margin=20):
                break
        tl = Timeline(names)
        pos = {n: np.r_[start[k], CUBE_HALF] for k, n in enumerate(names)}
        for n, p in pos.items():
            tl.put(n, p)
        tl.snap(3)
        pre_motion = {}
        for k, i in enumerate(order):
            n = names[i]
            pre_motion[n] = pos[n].copy()
            tl.event("motion_start", object=n, order=k + 1, pre_motion_position=rounded(pos[n]))
            target = np.r_[dests[k], CUBE_HALF]
            for p in lerp(pos[n], target, 6):
                tl.put(n, p)
                tl.snap()
            pos[n] = target
            tl.event("motion_end", object=n, order=k + 1, position=rounded(target))
            tl.snap(int(rng.integers(2, 4)))
        first, second = names[order[0]], names[order[1]]
        gt = {
            "transfers": [
                {
                    "pick": {
                        "object": second,
                        "label": self.specs[second].label,
                        "position": rounded(pos[second]),
                    },
                    "place": {
                        "position": rounded(pre_motion[first]),
                        "reference": first,
                        "what": "pre-motion position of the first mover",
                    },
                }
            ],
            "identities": {"movers": [names[i] for i in order], "pick": second},
            "frame_constraints": {"pick_frame": None, "place_frame": None},
        }
        success = Placed((PlaceTarget(second, planar(pre_motion[first]), 0.08),))
        return tl.script(GOAL, gt, success)
