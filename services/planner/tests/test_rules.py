"""The rules backend on hand-made memories (scripted detection streams folded by the real memory core): every
task family's goal, paraphrases with other colours and labels, ambiguity and goals it cannot compile."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pydantic import ValidationError

from occ4m.planner import (
    AmbiguousMemory,
    GoalNotUnderstood,
    MemoryQueryError,
    PlannerConfig,
    PlanningError,
    plan,
)
from occ4m.queries import QueryConfig
from occ4m.schemas import MemorySnapshot, ObjectRecord

T1 = "Put the {a} cube where the {b} cube was."
T2 = (
    "Put the blue cube on the first marker that appeared and the red cube on the second marker that appeared."
)
T3 = "Pick up the cube that moved second and place it where the cube that moved first was before it moved."
T4 = "Pick up the cover that is hiding the red cube."
T5 = "Take the {c} cube from table B and place it where the {c} sign was on table A."
T6 = (
    "The cubes were red or green before they all turned blue. Put the cubes that were red in the left bin and "
    "the cubes that were green in the right bin."
)


def same_steps(got: list[dict[str, Any]], want: list[dict[str, Any]], tol: float = 1e-3) -> bool:
    if len(got) != len(want):
        return False
    for g, w in zip(got, want, strict=True):
        if g["skill"] != w["skill"]:
            return False
        if "track_id" in w["target"]:
            if g["target"] != w["target"]:
                return False
        elif "point" not in g["target"] or math.dist(g["target"]["point"], w["target"]["point"]) > w.get(
            "within", tol
        ):
            return False
    return True


def check(goal: str, case: tuple[MemorySnapshot, list[dict[str, Any]]], steps_of: Any, **kw: Any) -> None:
    snapshot, want = case
    result = plan(goal, snapshot, **kw)
    assert result.backend == "rules" and result.goal == goal
    assert same_steps(steps_of(result), want), (steps_of(result), want)


@pytest.mark.parametrize("colours", [("red", "green"), ("orange", "magenta"), ("green", "red")])
def test_t1_last_location(scenes: Any, steps_of: Any, colours: tuple[str, str]) -> None:
    check(T1.format(a=colours[0], b=colours[1]), scenes.t1(colours), steps_of)


#: (scene, goal): T1 last locations (orange and cyan cubes), T2 appearance order, T3 movers.
PHRASINGS = [
    *(
        ("t1", goal.format(a="orange", b="cyan"))
        for goal in (
            "Place the {a} cube at the last location of the {b} cube",
            "move the {a} block to where the {b} block used to be",
            "Pick up the {a} cube and put it where the {b} cube was",
            "put the {a} cube at the {b} cube's old spot.",
            "Put the {a} cube back where the {b} cube was last seen",
            "First pick up the {a} cube, then put it where the {b} cube was",
        )
    ),
    ("t2", T2),
    ("t2", "Put the blue cube on the marker that appeared first and the red cube on the marker that appeared second"),
    ("t2", "place the blue cube onto the first marker to appear, then the red cube onto the second one"),
    ("t2", "Put the blue cube on the first green marker and the red cube on the second"),
    ("t2", "Please put the blue cube on the first marker, and then finally the red cube on the second marker"),
    ("t3", T3),
    ("t3", "Pick the second cube that moved and put it at the first mover's pre-motion pose"),
    ("t3", "take the cube that moved second and place it where the first cube to move started"),
    ("t3", "Pick up the second mover and place it at the pre-motion position of the first cube that moved"),
]  # fmt: skip


@pytest.mark.parametrize(("scene", "goal"), PHRASINGS)
def test_phrasings(scenes: Any, steps_of: Any, scene: str, goal: str) -> None:
    case = scenes.t1(("orange", "cyan")) if scene == "t1" else getattr(scenes, scene)()
    check(goal, case, steps_of)


@pytest.mark.parametrize("turns", [1, 2])
@pytest.mark.parametrize(
    "goal",
    [T4, "pick up the grey cup containing the red cube", "Lift the cover under which the red cube is hidden"],
)
def test_t4_containment(scenes: Any, steps_of: Any, goal: str, turns: int) -> None:
    check(goal, scenes.t4(turns), steps_of)


@pytest.mark.parametrize("colour", ["red", "magenta", "blue"])
def test_t5_sign_on_table_a(scenes: Any, steps_of: Any, colour: str) -> None:
    check(T5.format(c=colour), scenes.t5(colour), steps_of, places=scenes.T5_PLACES)


def test_t5_sign_of_the_colour_on_table_b_is_not_the_one(scenes: Any, steps_of: Any) -> None:
    check(T5.format(c="red"), scenes.t5("red", distractor=True), steps_of, places=scenes.T5_PLACES)


def test_t5_paraphrase(scenes: Any, steps_of: Any) -> None:
    goal = "Grab the green cube on table B and put it at the remembered location of the green sign on table A"
    check(goal, scenes.t5("green"), steps_of, places=scenes.T5_PLACES)


def test_t5_tables_come_from_the_caller(scenes: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t5("red")
    with pytest.raises(MemoryQueryError, match=r"'table B', but no table positions were given"):
        plan(T5.format(c="red"), snapshot)
    with pytest.raises(MemoryQueryError, match=r"no place named 'table B'"):
        plan(T5.format(c="red"), snapshot, places={"table A": [0.0, 0.0, 0.0], "left bin": [0.1, 1.6, 0.0]})
    # tables elsewhere: the cubes (y ~ 1.5-1.7) are now nearer table A, so table B has no red cube
    moved = {"table A": [0.0, 1.6, 0.0], "table B": [0.0, 4.0, 0.0]}
    with pytest.raises(MemoryQueryError, match="no red cube on table B"):
        plan(T5.format(c="red"), snapshot, places=moved)
    # bins among the places do not count as tables
    check(T5.format(c="red"), (snapshot, want), steps_of, places={**scenes.T5_PLACES, "red bin": [0, 1.7, 0]})


def _t6_places(scenes: Any) -> dict[str, list[float]]:
    return {"left bin": scenes.T6_PLACES["red bin"], "right bin": scenes.T6_PLACES["green bin"]}


@pytest.mark.parametrize(
    "goal",
    [
        T6,
        "Sort the cubes into the bins by their original colour: red in the left bin, green in the right bin",
        "Put the originally red cubes in the left bin and the originally green ones in the right bin.",
    ],
)
def test_t6_sort_by_original_colour(scenes: Any, steps_of: Any, goal: str) -> None:
    check(goal, scenes.t6(), steps_of, places=_t6_places(scenes))


def test_t6_bins_by_colour_name(scenes: Any, steps_of: Any) -> None:
    goal = "Sort the cubes into the bins by their original colour"
    check(goal, scenes.t6(), steps_of, places=scenes.T6_PLACES)


@pytest.mark.parametrize("slot_m", [0.02, 0.034, 0.05])
def test_t6_bin_slots_follow_the_config(scenes: Any, slot_m: float) -> None:
    snapshot, _ = scenes.t6()
    steps = plan(T6, snapshot, places=_t6_places(scenes), config=PlannerConfig(bin_slot_m=slot_m)).steps
    offsets = sorted(
        (round(abs(s.target.point[0] - c[0]), 6), round(abs(s.target.point[1] - c[1]), 6))
        for s in steps
        if s.skill == "place"
        for c in scenes.T6_PLACES.values()
        if math.dist(s.target.point, c) < 0.1
    )
    assert offsets == [(slot_m, slot_m)] * 4


def test_t6_recoloured_within_the_configured_radius(scenes: Any) -> None:
    snapshot = scenes.t6_shifted(0.03)  # the blue tracks 3 cm off the originals' last poses
    blue = {o.id for o in snapshot.objects if o.label == "blue cube"}

    def picked(config: PlannerConfig) -> set[str | None]:
        steps = plan(T6, snapshot, places=_t6_places(scenes), config=config).steps
        return {s.target.track_id for s in steps if s.skill == "pick"}

    assert picked(PlannerConfig()) == blue  # within the paper-default 5 cm
    assert not picked(PlannerConfig(queries=QueryConfig(colocated_radius_m=0.02))) & blue  # the originals


@pytest.mark.parametrize("bad", [{"bin_slot_m": 0}, {"bin_slot_m": -0.01}, {"queries": {"colocated_radius_m": 0}},
                                 {"queries": {"colocated_radius_m": float("inf")}}, {"queries": {"radius": 0.05}}])  # fmt: skip
def test_thresholds_are_validated(bad: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        PlannerConfig.model_validate(bad)


def test_t6_cubes_sharing_a_bin_are_set_beside_each_other(scenes: Any) -> None:
    snapshot, _ = scenes.t6()
    steps = plan(T6, snapshot, places=_t6_places(scenes)).steps
    for centre in scenes.T6_PLACES.values():
        points = [
            s.target.point for s in steps if s.skill == "place" and math.dist(s.target.point, centre) < 0.1
        ]
        assert len(points) == 2
        gap = max(abs(points[0][0] - points[1][0]), abs(points[0][1] - points[1][1])) - 0.05
        assert gap > 0.01  # two 5 cm cubes side by side, not stacked
        inner = 0.074  # half the inside width of the square bin
        assert all(max(abs(p[0] - centre[0]), abs(p[1] - centre[1])) + 0.025 < inner for p in points)


def test_t6_without_bins_is_a_clear_failure(scenes: Any) -> None:
    snapshot, _ = scenes.t6()
    with pytest.raises(PlanningError, match="no bin for the originally red"):
        plan(T6, snapshot)


def test_unknown_goal_names_the_llm_backends(scenes: Any) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(GoalNotUnderstood, match=r"gemini.*openai"):
        plan("Stack every cube into a tower, tallest first", snapshot)
    with pytest.raises(GoalNotUnderstood):
        plan("   ", snapshot)


@pytest.mark.parametrize(
    "goal",
    [
        "Put the red cube next to the blue cube",
        "Put the red cube to the left of the blue cube",
        "place the red cube behind the blue cube",
        "Put the red cube where the green cube was not",
        "Don't put the red cube where the green cube was",
        "Pick up every cube except the red cube",
    ],
)
def test_relations_and_negations_are_refused_not_misread(scenes: Any, goal: str) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(GoalNotUnderstood, match="--backend gemini"):
        plan(goal, snapshot)


def test_current_place_of_a_mover(scenes: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t3()
    goal = "Pick up the cube that moved second and place it where the cube that moved first is now"
    first = min((o for o in snapshot.objects if o.motion_events), key=lambda o: o.motion_events[0].start)
    check(
        goal, (snapshot, [want[0], {"skill": "place", "target": {"point": list(first.position)}}]), steps_of
    )


def test_missing_object_is_a_query_error(scenes: Any) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(MemoryQueryError, match="yellow cube"):
        plan("Put the red cube where the yellow cube was", snapshot)


def test_too_few_markers(scenes: Any) -> None:
    snapshot, _ = scenes.t2()
    with pytest.raises(MemoryQueryError, match="third"):
        plan("Put the blue cube on the third marker that appeared", snapshot)


def _duplicate(snapshot: MemorySnapshot, of: str, **changes: Any) -> MemorySnapshot:
    """A copy with a second track identical to the one labelled `of` but for `changes`."""
    (orig,) = [o for o in snapshot.objects if o.label == of]
    twin = ObjectRecord.model_validate({**orig.model_dump(), "id": "obj-twin", **changes})
    return snapshot.model_copy(update={"objects": [*snapshot.objects, twin]})


def test_two_vanished_green_cubes_are_ambiguous(scenes: Any) -> None:
    snapshot, _ = scenes.t1()
    snapshot = _duplicate(snapshot, "green cube", position=[-0.2, 0.1, 0.02])
    with pytest.raises(AmbiguousMemory, match="green cube"):
        plan(T1.format(a="red", b="green"), snapshot)


def test_markers_appearing_together_are_ambiguous(scenes: Any) -> None:
    snapshot, _ = scenes.t2()
    first = min((o for o in snapshot.objects if o.label == "green marker"), key=lambda o: o.first_seen)
    snapshot = _duplicate(
        snapshot, "blue cube", id="obj-m", label="green marker", first_seen=first.first_seen
    )
    with pytest.raises(AmbiguousMemory, match="first"):
        plan(T2, snapshot)


def test_simultaneous_movers_are_ambiguous(scenes: Any) -> None:
    snapshot, _ = scenes.t3()
    movers = sorted((o for o in snapshot.objects if o.motion_events), key=lambda o: o.motion_events[0].start)
    second = movers[1]
    twin_events = [
        e.model_copy(update={"pre_motion_position": [0.3, 0.3, 0.02]}) for e in second.motion_events
    ]
    snapshot = _duplicate(snapshot, second.label, label="yellow cube", motion_events=twin_events)
    with pytest.raises(AmbiguousMemory, match="second"):
        plan(T3, snapshot)


def test_two_covers_claiming_the_cube_are_ambiguous(scenes: Any) -> None:
    snapshot, _ = scenes.t4()
    (red,) = [o for o in snapshot.objects if o.label == "red cube"]
    other_cover = next(o for o in snapshot.objects if o.label == "grey cover" and o.id != red.contained_in)
    snapshot = _duplicate(
        snapshot,
        "red cube",
        contained_in=other_cover.id,
        inferred_position=other_cover.position,
        containment=[{"cover_id": other_cover.id, "p": 1.0}],
    )
    with pytest.raises(AmbiguousMemory, match="several covers"):
        plan(T4, snapshot)


def test_two_red_cubes_on_table_b_are_ambiguous(scenes: Any) -> None:
    snapshot, _ = scenes.t5("red")
    snapshot = _duplicate(snapshot, "red cube", position=[-0.1, 1.7, 0.02])
    with pytest.raises(AmbiguousMemory, match="red cube"):
        plan(T5.format(c="red"), snapshot, places=scenes.T5_PLACES)


def test_navigation_only_when_tables_are_named(scenes: Any, steps_of: Any) -> None:
    snapshot, _ = scenes.t1()
    goal = T1.format(a="red", b="green")
    assert [s["skill"] for s in steps_of(plan(goal, snapshot))] == ["pick", "place"]
    forced = steps_of(plan(goal, snapshot, config=PlannerConfig(navigate=True)))
    assert [s["skill"] for s in forced] == ["navigate", "pick", "navigate", "place"]
    assert forced[0]["target"] == forced[1]["target"] and forced[2]["target"] == forced[3]["target"]


#: A snapshot written by hand in the DESIGN.md format (no tracker involved): a vanished green cube, two movers,
#: a marker history and a cube under one of two covers.
HAND = {
    "t": 4.0,
    "frame": 40,
    "objects": [
        {"id": "obj-1", "label": "red cube", "position": [0.1, 0.1, 0.02], "state": "visible", "first_seen": 0.0,
         "last_seen": 4.0, "misses": 0,
         "motion_events": [{"start": 2.0, "pre_motion_position": [0.0, 0.1, 0.02], "position": [0.1, 0.1, 0.02]}]},
        {"id": "obj-2", "label": "green cube", "position": [0.2, -0.1, 0.02], "state": "missing", "first_seen": 0.0,
         "last_seen": 1.0, "misses": 30},
        {"id": "obj-3", "label": "blue cube", "position": [-0.1, 0.0, 0.02], "state": "visible", "first_seen": 0.0,
         "last_seen": 4.0, "misses": 0,
         "motion_events": [{"start": 1.5, "pre_motion_position": [-0.2, 0.0, 0.02], "position": [-0.1, 0.0, 0.02]}]},
        {"id": "obj-4", "label": "yellow marker", "position": [0.3, 0.3, 0.0], "state": "out_of_view",
         "first_seen": 0.5, "last_seen": 0.9, "misses": 31},
        {"id": "obj-5", "label": "yellow marker", "position": [0.3, -0.3, 0.0], "state": "missing",
         "first_seen": 1.1, "last_seen": 1.4, "misses": 26},
        {"id": "obj-6", "label": "grey cover", "position": [0.0, -0.3, 0.04], "state": "visible",
         "first_seen": 2.5, "last_seen": 4.0, "misses": 0},
        {"id": "obj-7", "label": "grey cover", "position": [0.0, 0.3, 0.04], "state": "visible",
         "first_seen": 2.5, "last_seen": 4.0, "misses": 0},
        {"id": "obj-8", "label": "purple cube", "position": [0.0, 0.25, 0.02], "state": "missing",
         "first_seen": 0.0, "last_seen": 3.0, "misses": 10, "contained_in": "obj-7",
         "inferred_position": [0.0, 0.3, 0.04]},
    ],
}  # fmt: skip


@pytest.mark.parametrize(
    ("goal", "want"),
    [
        ("Put the red cube where the green cube was.",
         [("pick", "obj-1"), ("place", [0.2, -0.1, 0.02])]),
        ("Pick up the cube that moved second and place it where the cube that moved first was before it moved.",
         [("pick", "obj-1"), ("place", [-0.2, 0.0, 0.02])]),
        ("Put the blue cube on the first marker that appeared and the red cube on the second marker that appeared.",
         [("pick", "obj-3"), ("place", [0.3, 0.3, 0.0]), ("pick", "obj-1"), ("place", [0.3, -0.3, 0.0])]),
        ("Pick up the cover that is hiding the purple cube.", [("pick", "obj-7")]),
    ],
)  # fmt: skip
def test_hand_written_snapshot(goal: str, want: list[tuple[str, Any]], steps_of: Any) -> None:
    snapshot = MemorySnapshot.model_validate(HAND)
    got = [
        (s["skill"], s["target"].get("track_id", s["target"].get("point")))
        for s in steps_of(plan(goal, snapshot))
    ]
    assert got == want
