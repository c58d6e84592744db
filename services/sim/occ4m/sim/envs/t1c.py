"""T1c: as T1b, and after the green cube vanishes the robot base translates 0.30 m."""

from __future__ import annotations

import numpy as np
from mani_skill.utils.registration import register_env

from occ4m.sim.envs.t1 import T1Env

BASE_SHIFT_M = 0.30


@register_env("OCC4M-T1c-v1", max_episode_steps=500)
class T1cEnv(T1Env):
    """
    **Task Description:**
    As T1b (put the red cube where the vanished green cube was, place target in the final frame), and after
    the green cube vanishes the robot base translates 0.30 m, so the remembered place must be transferred
    to the new viewpoint.

    **Randomizations:**
    - as T1: cube positions, distractor number and colours, vanishing frame
    - direction of the base translation (sideways to backwards-sideways, either side); its length is 0.30 m

    **Success Conditions:**
    - the red cube rests on the table within 8 cm (planar) of the green cube's last location
    """

    task_name = "T1c"
    place_frame = "final"

    def base_motion(self, rng: np.random.Generator) -> np.ndarray:
        a = np.deg2rad(rng.uniform(90.0, 125.0)) * rng.choice([-1.0, 1.0])
        return BASE_SHIFT_M * np.array([np.cos(a), np.sin(a)])
