"""T1 spatial persistence: the green cube vanishes; place the red cube at its last location."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.base import BaseTaskEnv
from occ4m.sim.envs.objects import ObjSpec, cube
from occ4m.sim.envs.script import Script, Timeline, planar, rounded, sample_positions
from occ4m.sim.envs.success import Placed, PlaceTarget
from occ4m.sim.layout import CUBE_HALF, HOME_BASE, in_view

DISTRACTORS = ["blue", "yellow", "magenta", "cyan", "orange"]
GOAL = "Put the red cube where the green cube was."


@register_env("OCC4M-T1-v1", max_episode_steps=500)
class T1Env(BaseTaskEnv):
    """
    **Task Description:**
    Spatial persistence. The robot watches a table with a red cube, a green cube and up to two distractor
    cubes; the green cube vanishes. Goal: put the red cube where the green cube was.

    **Randomizations:**
    - positions of all cubes on table A (at least 10 cm apart)
    - number (0-2) and colours of the distractor cubes
    - the frame at which the green cube vanishes

    **Success Conditions:**
    - the red cube rests on the table within 8 cm (planar) of the green cube's last location
    """

    task_name = "T1"
    radius = 0.08
    place_frame: str | None = None  # T1b/T1c: the place target must be given in the final frame

    def object_specs(self) -> list[ObjSpec]:
        return [cube("red"), cube("green")] + [cube(c) for c in DISTRACTORS]

    def base_motion(self, rng: np.random.Generator) -> np.ndarray | None:
        """Planar displacement of the base after the green cube vanishes (T1c)."""
        return None

    def make_script(self, rng: np.random.Generator) -> Script:
        n_dis = int(rng.integers(0, 3))
        dis = [str(c) for c in rng.choice(DISTRACTORS, size=n_dis, replace=False)]
        names = ["red_cube", "green_cube"] + [f"{c}_cube" for c in dis]
        motion = self.base_motion(rng)
        home = np.asarray(HOME_BASE, dtype=float)
        end_base = home if motion is None else home + np.array([motion[0], motion[1], 0.0])
        for _ in range(100):
            xy = sample_positions(rng, len(names), (-0.18, 0.14), (-0.22, 0.22), 0.1)
            pts = np.concatenate([xy, np.full((len(xy), 1), CUBE_HALF)], axis=1)
            if in_view(home, pts, margin=20) and in_view(end_base, pts[:2], margin=20):
                break
        tl = Timeline(names)
        for n, p in zip(names, pts, strict=True):
            tl.put(n, p)
        n_before = int(rng.integers(5, 9))
        tl.snap(n_before)
        tl.event("vanish", object="green_cube")
        tl.put("green_cube", None)
        tl.snap(2)
        if motion is not None:
            tl.event("base_motion", displacement=rounded(motion))
            for b in np.linspace(home, end_base, 7)[1:]:
                tl.base = b
                tl.snap()
        tl.snap(int(rng.integers(3, 6)))
        green = pts[1]
        gt = {
            "transfers": [
                {
                    "pick": {"object": "red_cube", "label": "red cube", "position": rounded(pts[0])},
                    "place": {
                        "position": rounded(green),
                        "reference": "green_cube",
                        "what": "last location of the green cube",
                    },
                }
            ],
            "identities": {},
            "frame_constraints": {"pick_frame": None, "place_frame": self.place_frame},
        }
        success = Placed((PlaceTarget("red_cube", planar(green), self.radius),))
        return tl.script(GOAL, gt, success)
