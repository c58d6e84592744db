"""touch, press and push (the fixed-base arm's skills) without a simulator: their plan steps and the check
of the point they act on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from occ4m.executor import ExecutorConfig, get_skill
from occ4m.executor.loop import SkillFailure
from occ4m.executor.primitives import check_target
from occ4m.schemas import PlanStep

MOUNT = np.array([-0.615, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # the Panda of ManiSkill's table tasks


def test_touch_press_and_push_are_registered_skills():
    assert {get_skill(s).__name__ for s in ("touch", "press", "push")} == {"touch", "press", "push"}


def test_a_push_step_needs_a_destination_and_only_a_push_has_one():
    cube, there = {"track_id": "cube-1"}, {"point": [0.2, 0.0, 0.0]}
    assert PlanStep(skill="push", target=cube, to=there).to is not None
    with pytest.raises(ValidationError, match="a push needs a destination"):
        PlanStep(skill="push", target=cube)
    with pytest.raises(ValidationError, match="only a push has one"):
        PlanStep(skill="touch", target=cube, to=there)
    with pytest.raises(ValidationError, match="needs a target"):
        PlanStep(skill="press")


def test_a_point_within_the_arms_reach_is_accepted_as_it_is():
    p = check_target(np.array([0.0, 0.2, 0.02]), MOUNT, 0.85, "touch target")
    assert p.tolist() == [0.0, 0.2, 0.02]


@pytest.mark.parametrize(
    ("point", "message"),
    [
        ([0.5, 0.0, 0.02], r"1\.11 m from the arm's mount, beyond its reach of 0\.85 m"),
        ([math.nan, 0.0, 0.02], "not a finite world point"),
        ([0.0, 0.2], "not a finite world point"),
        ([0.0, 0.2, -0.3], "below the arm's mount"),
    ],
)
def test_a_target_the_arm_cannot_act_on_fails_the_step_saying_why(point, message):
    with pytest.raises(SkillFailure, match=message) as err:
        check_target(np.array(point), MOUNT, 0.85, "touch target")
    assert err.value.cause == "target"


@pytest.mark.parametrize(
    "bad",
    [
        {"joint_vel_limit": 0.0},
        {"joint_acc_limit": -1.0},
        {"joint_vel_limit": (1.0,) * 6},
        {"still_steps": 0},
    ],
)
def test_contact_settings_that_cannot_run_are_refused(bad):
    with pytest.raises(ValueError):
        ExecutorConfig(**bad)
