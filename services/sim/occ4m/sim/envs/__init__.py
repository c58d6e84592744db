"""The OCC4M task suite as ManiSkill3 environments (importing this registers them).

| task | env id |
|---|---|
| T1 | OCC4M-T1-v1 |
| T1b | OCC4M-T1b-v1 |
| T1c | OCC4M-T1c-v1 |
| T2 | OCC4M-T2-v1 |
| T3 | OCC4M-T3-v1 |
| T4 | OCC4M-T4-v1 |
| T5 | OCC4M-T5-v1 |
| T6 | OCC4M-T6-v1 |

One task per file (``t1.py`` ... ``t6.py``: its observation phase, ground truth and success criterion), on

- ``base.py``: ``BaseTaskEnv``, the ManiSkill hooks and the frame-by-frame playing of a script;
- ``script.py``: a seed's scripted observation phase and the helpers that write one;
- ``success.py``: the kinds of success criterion a task states (objects placed, object grasped);
- ``objects.py``: the movable objects (cubes, markers, signs, covers) and how each is built;
- ``scene.py``: the fixed scene (lights, floor, tables, bins);
- ``palette.py``: the colours;
- ``render.py``: the robot cameras' pictures and calibration as numpy arrays.
"""

from __future__ import annotations

from occ4m.sim._vulkan import ensure_vulkan

ensure_vulkan()  # before any module of this package imports sapien

from occ4m.sim.envs import t1, t1b, t1c, t2, t3, t4, t5, t6  # noqa: E402, F401
from occ4m.sim.tasks import ENV_IDS, TASKS  # noqa: E402  (the ids of the envs registered here)

__all__ = ["ENV_IDS", "TASKS"]
