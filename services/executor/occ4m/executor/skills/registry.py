"""Skills by name: a skill is a function of the running executor that drives the robot through the live loop,
yields every cue and returns whether it succeeded. Each registers itself with `@register_skill("name")`.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

from occ4m.registry import Registry
from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Execution

Skill = Callable[["Execution"], Generator[Cue, None, bool]]

#: name -> skill, in registration order.
SKILLS: Registry[Skill] = Registry("skill")


def register_skill(name: str) -> Callable[[Skill], Skill]:
    """Register the decorated function as the skill `name` (a word of `occ4m.schemas.SKILLS`)."""
    return SKILLS.register(name)


def get_skill(name: str) -> Skill:
    """The skill registered as `name`."""
    return SKILLS.lookup(name)


def skill_names() -> list[str]:
    return sorted(SKILLS)
