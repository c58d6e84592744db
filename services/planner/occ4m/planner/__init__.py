"""OCC4M planner: goal + memory -> skill plan (paper Section 2.3).

    from occ4m.planner import plan
    plan("place the red cube where the green cube was", snapshot)            # rules, offline
    plan(goal, snapshot, "gemini")                                            # or "openai"

Backends: `rules` (default; `occ4m.planner.rules`), `gemini` and `openai` (`occ4m.planner.llm`). The
FrameSamp baseline over raw frames is `occ4m.planner.framesamp`. Every failure is a `PlanningError`.
"""

from occ4m.planner.config import BACKENDS, GeminiConfig, OpenAIConfig, PlannerConfig
from occ4m.planner.core import plan, plan_with_model
from occ4m.planner.errors import (
    AmbiguousMemory,
    BackendError,
    GoalNotUnderstood,
    MemoryQueryError,
    PlanningError,
)

__all__ = [
    "BACKENDS",
    "AmbiguousMemory",
    "BackendError",
    "GeminiConfig",
    "GoalNotUnderstood",
    "MemoryQueryError",
    "OpenAIConfig",
    "PlannerConfig",
    "PlanningError",
    "plan",
    "plan_with_model",
]
