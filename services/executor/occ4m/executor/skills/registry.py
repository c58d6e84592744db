"""Skills by name: a skill is a function of the running executor that drives the robot through the live loop,
yields every cue and returns whether it succeeded. Each registers itself with `@register_skill("name")`.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

from occ4m.schemas import Cue

if TYPE_CHECKING:
    from occ4m.executor.core import Executor

Skill = Callable[["Executor"], Generator[Cue, None, bool]]

_SKILLS: dict[str, Skill] = {}


def register_skill(name: str) -> Callable[[Skill], Skill]:
    """Register the decorated function as the skill `name` (a word of `occ4m.schemas.SKILLS`)."""

    def add(skill: Skill) -> Skill:
        if name in _SKILLS:
            raise ValueError(
                f"skill {name!r} is registered twice ({_SKILLS[name].__module__}, {skill.__module__})"
            )
        _SKILLS[name] = skill
        return skill

    return add


def get_skill(name: str) -> Skill:
    """The skill registered as `name`."""
    try:
        return _SKILLS[name]
    except KeyError:
        raise KeyError(f"no skill {name!r}; registered: {sorted(_SKILLS)}") from None


def skill_names() -> list[str]:
    return sorted(_SKILLS)
