"""The task suite's conditions and their ManiSkill env ids (importing this loads no simulator)."""

from __future__ import annotations

TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]
ENV_IDS = {t: f"OCC4M-{t}-v1" for t in TASKS}
