"""T1b: as T1, but the place target must be given in the current (last) frame; the camera stays fixed."""

from __future__ import annotations

from mani_skill.utils.registration import register_env

from occ4m.sim.envs.t1 import T1Env


@register_env("OCC4M-T1b-v1", max_episode_steps=500)
class T1bEnv(T1Env):
    """
    **Task Description:**
    As T1 (the green cube vanishes; put the red cube where it was), but the place target must be expressed
    in the current (last) frame. The camera does not move.

    **Randomizations:**
    - as T1: cube positions, distractor number and colours, vanishing frame

    **Success Conditions:**
    - the red cube rests on the table within 8 cm (planar) of the green cube's last location
    """

    task_name = "T1b"
    place_frame = "final"
