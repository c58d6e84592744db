"""`plan(goal, snapshot)`: one planner call per episode (paper Section 2.3), whatever the backend."""

from __future__ import annotations

from occ4m import queries

# the modules that define backends: importing them registers "rules", "gemini" and "openai"
from occ4m.planner import llm, rules  # noqa: F401
from occ4m.planner.config import PlannerConfig
from occ4m.planner.errors import PlanningError, as_planning_error
from occ4m.planner.llm import ChatModel, plan_with_model
from occ4m.planner.registry import get_backend
from occ4m.schemas import MemorySnapshot, Plan


def plan(
    goal: str,
    snapshot: MemorySnapshot,
    backend: str | ChatModel | None = None,
    *,
    places: queries.Places | None = None,
    config: PlannerConfig | None = None,
) -> Plan:
    """Goal text + the JSON object history -> a validated Plan, or a PlanningError.

    `backend` is a registered backend's name ("rules", the default: offline, deterministic; "gemini",
    "openai"; see `occ4m.planner.registry`) or any `ChatModel` instance. `places` names fixed task geometry
    (tables, bins) as name -> [x, y, z], as the episode publishes it (`EpisodeMeta.places()`); the rules
    backend reads bin positions (T6) and table centres (T5) from it, a model sees it in its prompt.
    A malformed or empty model answer is a PlanningError; `config.retries` re-asks that many times.
    """
    cfg = config or PlannerConfig()
    chosen = cfg.backend if backend is None else backend
    try:
        if isinstance(chosen, str):
            return get_backend(chosen)(goal, snapshot, places=places, config=cfg)
        return plan_with_model(goal, snapshot, chosen, places=places, config=cfg)
    except PlanningError:
        raise
    except queries.MemoryQueryError as exc:  # a query with no single answer is a planning failure
        raise as_planning_error(exc) from exc
