"""The memory-to-action prompt (paper Section 2.3) and the validation of a model's plan at the boundary.

The model reads the JSON object history and the goal, selects object identities, copies coordinates that
are already in memory (or in the given places) and returns an ordered skill plan; it never estimates metric
geometry. Its answer is checked here before anything else sees it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

from pydantic import ValidationError

from occ4m.planner.errors import BackendError, PlanningError
from occ4m.schemas import SKILLS, MemorySnapshot, Plan, Target

SYSTEM_PROMPT = """\
You are the task planner of a mobile manipulation robot. You are called once per episode.
You receive a goal and the robot's object-centric memory: a JSON history of persistent object tracks in a
shared world frame (metres, z up). Each object has:
- id: a persistent identifier, never reused; label: its semantic class (several objects may share a label);
- position: its last independently detected pose [x, y, z];
- state: "visible" (seen in the latest frame), "missing" (not seen although in view) or "out_of_view";
- first_seen / last_seen: first and last observation times (seconds): first_seen gives appearance order;
- motion_events: each with start (onset time), pre_motion_position (the rest pose it left) and position;
- contained_in: the id of the cover it vanished beneath, with inferred_position that cover's pose.
Named places (fixed task geometry such as tables or bins) may be given as name -> [x, y, z].

Select the object identities relevant to the goal and copy coordinates that are already present in the
memory or the places. Never estimate, average, offset or compute metric geometry yourself.
Return an ordered plan over the skills navigate, pick, place, drop, reset, touch, press, push. Each step
other than reset has a target, exactly one of:
- {"track_id": "<id>"} to act on an object: the executor follows that object's live track;
- {"point": [x, y, z]} for a fixed historical place, copied exactly from the memory or the places.
Pick objects by track_id. Place at points. Use navigate only to drive the base to another table.
touch contacts an object's top and holds still; press pushes a button down; push slides an object along the
table to the step's "to" (a target of the same two kinds; only a push has one).
Answer with JSON only: {"steps": [{"skill": ..., "target": {...}}, ...]}."""

#: The Plan schema as a model's structured-output schema (no $refs: Gemini and OpenAI-compatible servers
#: accept it alike). The answer is validated against `occ4m.schemas.Plan` afterwards in any case.
_TARGET_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "track_id": {"type": "string"},
        "point": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
    },
}
PLAN_RESPONSE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "steps": {
            "type": "array",
            "minItems": 1,
            "items": {
                "type": "object",
                "properties": {
                    "skill": {"type": "string", "enum": list(SKILLS)},
                    "target": _TARGET_SCHEMA,
                    "to": _TARGET_SCHEMA,
                },
                "required": ["skill"],
            },
        }
    },
    "required": ["steps"],
}


def user_prompt(goal: str, snapshot: MemorySnapshot, places: Mapping[str, Sequence[float]] | None) -> str:
    lines = [f"Goal: {goal}"]
    if places:
        lines.append("Places: " + json.dumps({k: [float(x) for x in v] for k, v in places.items()}))
    lines.append("Memory: " + snapshot.model_dump_json(exclude_none=False))
    return "\n".join(lines)


def _coordinates(
    snapshot: MemorySnapshot, places: Mapping[str, Sequence[float]] | None
) -> Iterator[list[float]]:
    for o in snapshot.objects:
        yield list(o.position)
        if o.inferred_position is not None:
            yield list(o.inferred_position)
        for ev in o.motion_events:
            yield list(ev.pre_motion_position)
            yield list(ev.position)
    for v in (places or {}).values():
        yield [float(x) for x in v]


def validate_plan(
    data: Any,
    snapshot: MemorySnapshot,
    *,
    who: str,
    goal: str,
    places: Mapping[str, Sequence[float]] | None = None,
    copy_tolerance_m: float | None = 0.005,
) -> Plan:
    """A model's parsed answer as a Plan, or a PlanningError saying exactly what is wrong with it."""
    if isinstance(data, list):  # a bare step list is unambiguous enough
        data = {"steps": data}
    if not isinstance(data, dict):
        raise BackendError(f"{who} answered {type(data).__name__}, not a plan object")
    data = {k: v for k, v in data.items() if k == "steps"}
    if not data.get("steps"):
        raise BackendError(f"{who} answered an empty plan")
    for step in data["steps"]:  # models often emit both target keys, one of them null
        for key in ("target", "to"):
            target = step.get(key) if isinstance(step, dict) else None
            if isinstance(target, dict):
                step[key] = {k: v for k, v in target.items() if v is not None}
        if isinstance(step, dict) and step.get("target") == {} and step.get("skill") == "reset":
            step["target"] = None
        if isinstance(step, dict) and step.get("skill") != "push" and step.get("to") in ({}, None):
            step.pop("to", None)
    try:
        plan = Plan.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()[:5])
        raise BackendError(f"{who} answered a plan that does not validate: {problems}") from None
    known = snapshot.by_id()
    coords = list(_coordinates(snapshot, places))
    for i, step in enumerate(plan.steps):
        for target in (step.target, step.to):
            if target is not None:
                _check_target(target, i, step.skill, known, coords, who, copy_tolerance_m)
    return plan.model_copy(update={"goal": goal, "backend": who})


def _check_target(
    target: Target,
    i: int,
    skill: str,
    known: Mapping[str, Any],
    coords: list[list[float]],
    who: str,
    copy_tolerance_m: float | None,
) -> None:
    """A PlanningError where a step's target names a track the memory lacks or a point it did not copy."""
    if target.track_id is not None and target.track_id not in known:
        raise PlanningError(f"{who}: step {i} ({skill}) names track {target.track_id!r}, not in memory")
    if target.point is not None and copy_tolerance_m is not None:
        p = target.point
        if not any(math.dist(p, c) <= copy_tolerance_m for c in coords):
            raise PlanningError(
                f"{who}: step {i} ({skill}) point {p} is not a coordinate from memory or the places "
                f"(within {copy_tolerance_m} m): the planner must copy coordinates, not estimate them"
            )
