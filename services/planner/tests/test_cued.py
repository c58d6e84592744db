"""The observe-wait-act rules (`occ4m.planner.cued`) on memory snapshots written out by hand: the cue is what
was first seen before the wait, in appearance order; the answers are the right tracks or places."""

from __future__ import annotations

import pytest

from occ4m.planner.cued import as_plan, cue_nouns, plan_cued
from occ4m.planner.errors import AmbiguousMemory, GoalNotUnderstood
from occ4m.schemas import MemorySnapshot

REMEMBER = "Observe the cube's color, wait, then touch the cube of the same color."
IMPOSTER = "Observe the cubes shown, wait, then touch the cube whose color was not present before."
CHAIN = (
    "Observe which colored cubes appear during the cue, wait, then touch all of them in the same order "
    "as the cubes were shown and press the center button."
)
TAKE_BACK = (
    "Push the cube onto the red target, and when the target changes color, return the cube to its original "
    "position."
)


def track(i, label, xy, first, last, moved_from=None):
    rec = {
        "id": f"obj-{i}", "label": label, "position": [xy[0], xy[1], 0.02], "state": "visible",
        "first_seen": first, "last_seen": last, "misses": 0,
    }  # fmt: skip
    if moved_from is not None:
        rec["motion_events"] = [
            {"start": first + 0.1, "pre_motion_position": [*moved_from, 0.02], "position": rec["position"]}
        ]
    return rec


def snapshot(*tracks):
    return MemorySnapshot.model_validate({"t": 2.0, "frame": 40, "objects": list(tracks)})


def test_same_colour_is_the_present_cube_of_the_cue_colour_not_the_cue_track():
    snap = snapshot(
        track(0, "blue cube", (0.0, 0.0), 0.0, 0.2),  # the cue, then hidden
        track(1, "red cube", (0.0, 0.2), 0.5, 2.0),
        track(2, "blue cube", (0.0, -0.2), 0.5, 2.0),
        track(3, "green cube", (0.1, 0.0), 0.5, 2.0),
    )
    (touch,) = plan_cued(REMEMBER, snap, cue_end=0.3)
    assert touch.skill == "touch" and touch.target.track_id == "obj-2"


def test_not_present_before_is_the_colour_the_cue_lacked():
    cue = [track(i, f"{c} cube", (0.0, 0.1 * i), 0.0, 0.2) for i, c in enumerate(["red", "green", "maroon"])]
    now = [track(10 + i, f"{c} cube", (0.2, 0.1 * i), 0.5, 2.0) for i, c in enumerate(["maroon", "red", "teal", "green"])]  # fmt: skip
    (touch,) = plan_cued(IMPOSTER, snapshot(*cue, *now), cue_end=0.3)
    assert touch.label == "teal cube" and touch.target.track_id == "obj-12"


def test_chain_touches_in_appearance_order_then_presses_the_button():
    order = ["teal", "red", "yellow"]
    cue = [track(i, f"{c} cube", (0.0, 0.0), 0.1 * i, 0.1 * i + 0.05) for i, c in enumerate(order)]
    colours = ["yellow", "blue", "red", "teal", "green"]
    now = [track(10 + i, f"{c} cube", (0.2, 0.1 * i), 0.6, 2.0) for i, c in enumerate(colours)]
    button = [
        track(30, "grey button", (-0.1, 0.0), 0.0, 2.0),
        track(31, "pink button", (-0.1, 0.01), 0.0, 2.0),
    ]
    actions = plan_cued(CHAIN, snapshot(*cue, *now, *button), cue_end=0.4)
    assert [a.label for a in actions if a.skill == "touch"] == ["teal cube", "red cube", "yellow cube"]
    assert [a.skill for a in actions][-1] == "press"
    assert actions[-1].target.track_id == "obj-30"  # one button of two parts: the first seen


def test_take_it_back_pushes_to_the_red_target_then_to_the_pre_motion_pose():
    snap = snapshot(
        track(0, "green cube", (0.2, 0.0), 0.0, 2.0, moved_from=(0.0, 0.13)),
        {**track(1, "maroon region", (0.2, -0.02), 0.0, 2.0), "position": [0.2, -0.02, 0.0]},
    )
    first, back = plan_cued(TAKE_BACK, snap)
    assert first.skill == back.skill == "push" and first.target.track_id == back.target.track_id == "obj-0"
    assert first.to.point == [0.2, -0.02, 0.0]  # a "red target" may be a maroon one
    assert back.to.point == [0.0, 0.13, 0.02]


def test_the_actions_become_the_executors_plan_steps_with_the_new_skills():
    order = ["teal", "red"]
    cue = [track(i, f"{c} cube", (0.0, 0.0), 0.1 * i, 0.1 * i + 0.05) for i, c in enumerate(order)]
    now = [track(10 + i, f"{c} cube", (0.2, 0.1 * i), 0.6, 2.0) for i, c in enumerate(["red", "teal"])]
    button = track(30, "grey button", (-0.1, 0.0), 0.0, 2.0)
    plan = as_plan(plan_cued(CHAIN, snapshot(*cue, *now, button), cue_end=0.4), CHAIN)
    assert [(s.skill, s.target.track_id) for s in plan.steps] == [
        ("touch", "obj-11"), ("touch", "obj-10"), ("press", "obj-30")
    ]  # fmt: skip
    snap = snapshot(
        track(0, "green cube", (0.2, 0.0), 0.0, 2.0, moved_from=(0.0, 0.13)),
        {**track(1, "red region", (0.2, -0.02), 0.0, 2.0), "position": [0.2, -0.02, 0.0]},
    )
    pushes = as_plan(plan_cued(TAKE_BACK, snap)).steps
    assert [(s.skill, s.target.track_id, s.to.point) for s in pushes] == [
        ("push", "obj-0", [0.2, -0.02, 0.0]), ("push", "obj-0", [0.0, 0.13, 0.02])
    ]  # fmt: skip


def test_cue_nouns_say_what_the_cue_shows_and_whether_there_is_a_wait():
    assert "cube" in cue_nouns(CHAIN) and "button" not in cue_nouns(CHAIN)
    assert cue_nouns(TAKE_BACK) is None


def test_two_cue_colours_make_the_same_colour_ambiguous_and_no_verb_is_not_understood():
    snap = snapshot(
        track(0, "blue cube", (0.0, 0.0), 0.0, 0.2),
        track(1, "red cube", (0.0, 0.1), 0.0, 0.2),
        track(2, "blue cube", (0.2, 0.0), 0.5, 2.0),
    )
    with pytest.raises(AmbiguousMemory):
        plan_cued(REMEMBER, snap, cue_end=0.3)
    with pytest.raises(GoalNotUnderstood):
        plan_cued("Observe the cubes, wait.", snap, cue_end=0.3)
