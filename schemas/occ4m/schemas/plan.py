"""Planner output and executor cues (paper Section 2.3)."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import BaseModel, Field, model_validator

from occ4m.schemas.types import MESSAGE, Pixel, Time, Vec3

#: touch, press and push act on a fixed-base arm too (the MIKASA-Robo tasks, docs/mikasa.md)
Skill = Literal["navigate", "pick", "place", "drop", "reset", "touch", "press", "push"]
SKILLS: tuple[str, ...] = get_args(Skill)


class Target(BaseModel):
    """Where a skill acts: a persistent track (follows the live object) or a fixed historical place."""

    model_config = MESSAGE

    track_id: str | None = Field(default=None, min_length=1, max_length=64)
    point: Vec3 | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> Target:
        if (self.track_id is None) == (self.point is None):
            raise ValueError(
                "a target is either {'track_id': ...} or {'point': [x, y, z]}, exactly one of them"
            )
        return self


class PlanStep(BaseModel):
    model_config = MESSAGE

    skill: Skill
    target: Target | None = None
    #: push only: where the target object is pushed to
    to: Target | None = None

    @model_validator(mode="after")
    def _target_needed(self) -> PlanStep:
        if self.skill != "reset" and self.target is None:
            raise ValueError(f"skill {self.skill!r} needs a target")
        if (self.skill == "push") != (self.to is not None):
            raise ValueError(
                f"a push needs a destination 'to', and only a push has one (skill {self.skill!r})"
            )
        return self


class Plan(BaseModel):
    """One planner call's answer: an ordered, non-empty skill sequence."""

    model_config = MESSAGE

    steps: list[PlanStep] = Field(min_length=1, max_length=64)
    goal: str | None = None
    backend: str | None = None


class Cue(BaseModel):
    """The live cue on `occ4m/<robot>/executor/cue`: a target reprojected into the current view (eq. 1)."""

    model_config = MESSAGE

    step: int = Field(ge=0, description="index of the plan step being executed")
    skill: Skill
    target: Target
    world_point: Vec3
    pixel: Pixel | None = Field(description="eq. 1 in the current view; null when behind the camera")
    in_view: bool
    camera: str = Field(min_length=1, max_length=64)
    t: Time
    frame: int = Field(ge=0)
    seq: int = Field(ge=0, description="cue update counter within the episode")
