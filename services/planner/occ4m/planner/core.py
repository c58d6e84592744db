"""`plan(goal, snapshot)`: one planner call per episode (paper Section 2.3), whatever the backend."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from occ4m import queries
from occ4m.planner.config import BACKENDS, PlannerConfig
from occ4m.planner.errors import BackendError, PlanningError, as_planning_error
from occ4m.planner.llm import ChatModel, make_model, parse_json
from occ4m.planner.prompt import PLAN_RESPONSE_SCHEMA, SYSTEM_PROMPT, user_prompt, validate_plan
from occ4m.planner.rules import plan_rules
from occ4m.schemas import MemorySnapshot, Plan


def plan(
    goal: str,
    snapshot: MemorySnapshot,
    backend: str | ChatModel | None = None,
    *,
    places: Mapping[str, Sequence[float]] | None = None,
    config: PlannerConfig | None = None,
) -> Plan:
    """Goal text + the JSON object history -> a validated Plan, or a PlanningError.

    `backend` is "rules" (default: offline, deterministic), "gemini", "openai", or any `ChatModel`
    instance. `places` names fixed task geometry (tables, bins) as name -> [x, y, z]; the rules backend
    reads bin positions (T6) and table centres (T5) from it, a model sees it in its prompt.
    A malformed or empty model answer is a PlanningError; `config.retries` re-asks that many times.
    """
    cfg = config or PlannerConfig()
    chosen = cfg.backend if backend is None else backend
    if isinstance(chosen, str):
        if chosen == "rules":
            try:
                return plan_rules(goal, snapshot, places, navigate=cfg.navigate)
            except queries.MemoryQueryError as exc:
                raise as_planning_error(exc) from exc
        if chosen not in BACKENDS:
            raise PlanningError(f"unknown planner backend {chosen!r}; choose one of {', '.join(BACKENDS)}")
        model = make_model(chosen, cfg.gemini, cfg.openai)
    else:
        model = chosen
    return plan_with_model(goal, snapshot, model, places=places, config=cfg)


def plan_with_model(
    goal: str,
    snapshot: MemorySnapshot,
    model: ChatModel,
    *,
    places: Mapping[str, Sequence[float]] | None = None,
    config: PlannerConfig | None = None,
) -> Plan:
    cfg = config or PlannerConfig()
    if not goal or not goal.strip():
        raise PlanningError("the goal is empty")
    prompt = user_prompt(goal, snapshot, places)
    failure: PlanningError | None = None
    for _ in range(cfg.retries + 1):
        try:
            text = model.generate(SYSTEM_PROMPT, [prompt], PLAN_RESPONSE_SCHEMA)
            data = parse_json(text, model.name)
            return validate_plan(
                data,
                snapshot,
                who=model.name,
                goal=goal,
                places=places,
                copy_tolerance_m=cfg.copy_tolerance_m,
            )
        except PlanningError as exc:
            failure = exc
    assert failure is not None
    if cfg.retries:
        raise BackendError(f"{failure} (after {cfg.retries + 1} attempts)") from failure
    raise failure
