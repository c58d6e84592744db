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
"""

from __future__ import annotations

from occ4m.sim._vulkan import ensure_vulkan

ensure_vulkan()

from occ4m.sim.envs import t1, t1b, t1c, t2, t3, t4, t5, t6  # noqa: E402, F401

TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]
ENV_IDS = {t: f"OCC4M-{t}-v1" for t in TASKS}
