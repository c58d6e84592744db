"""OCC4M planner: goal + memory -> skill plan (paper Section 2.3). One call per episode; every failure is a
`PlanningError`.

Examples
--------
>>> from occ4m.planner import PlannerConfig, plan
>>> goal = "Take the red cube from table B and place it where the red sign was on table A."
>>> plan(goal, snapshot, places=episode.meta.places())   # rules backend: offline, deterministic
>>> plan(goal, snapshot, "gemini", places=places)        # or "openai", or any ChatModel
>>> plan(goal, snapshot, config=PlannerConfig.model_validate_json(text))

Backends are registered by name (`BACKENDS`): `rules` (`occ4m.planner.rules`), `gemini` and `openai`
(`occ4m.planner.llm`); a new one is one module with `@register_backend("name")` (or `@register_model` for a
chat model). The FrameSamp baseline over raw frames is `occ4m.planner.framesamp`.
"""

from occ4m.planner.config import GeminiConfig, OpenAIConfig, PlannerConfig
from occ4m.planner.core import plan
from occ4m.planner.errors import (
    AmbiguousMemory,
    BackendError,
    GoalNotUnderstood,
    MemoryQueryError,
    PlanningError,
)
from occ4m.planner.llm import MODELS, ChatModel, Image, make_model, plan_with_model, register_model
from occ4m.planner.registry import BACKENDS, Backend, register_backend

__all__ = [
    "BACKENDS",
    "MODELS",
    "AmbiguousMemory",
    "Backend",
    "BackendError",
    "ChatModel",
    "GeminiConfig",
    "GoalNotUnderstood",
    "Image",
    "MemoryQueryError",
    "OpenAIConfig",
    "PlannerConfig",
    "PlanningError",
    "make_model",
    "plan",
    "plan_with_model",
    "register_backend",
    "register_model",
]
