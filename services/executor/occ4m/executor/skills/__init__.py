"""The executor's skills, one module each (pick, place, drop, reset, navigate; touch, press, push), found by name:

    from occ4m.executor.skills import get_skill
    ok = yield from get_skill(step.skill)(executor)

Adding a skill is adding one module here that decorates its function with `@register_skill("name")`:
every module of this package is imported below, which registers it.
"""

from __future__ import annotations

import importlib
import pkgutil

from occ4m.executor.skills.registry import Skill, get_skill, register_skill, skill_names

for _module in pkgutil.iter_modules(__path__):
    if _module.name != "registry":
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["Skill", "get_skill", "register_skill", "skill_names"]
