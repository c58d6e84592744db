"""The planner backends, by name: a backend registers itself where it is defined, and `plan(goal, snapshot,
"name")` finds it here. Adding a backend is adding one module (and importing it in `occ4m.planner.core`):

    @register_backend("mine")
    def plan_mine(goal, snapshot, *, places, config): ...  # -> Plan, or raise a PlanningError

A model behind a chat API registers with `occ4m.planner.llm.register_model` instead, which also makes it
a backend. The registered names are what `PlannerConfig.backend`, `occ4m plan --backend` and a plan request
accept.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, TypeVar

from occ4m.planner.errors import PlanningError
from occ4m.queries import Places
from occ4m.registry import Registry
from occ4m.schemas import MemorySnapshot, Plan

if TYPE_CHECKING:  # config.py validates backend names against this registry
    from occ4m.planner.config import PlannerConfig


class Backend(Protocol):
    """Goal text + memory (+ named places) -> a validated Plan, or a PlanningError."""

    def __call__(
        self, goal: str, snapshot: MemorySnapshot, *, places: Places | None, config: PlannerConfig
    ) -> Plan: ...


B = TypeVar("B", bound=Backend)

#: name -> backend, in registration order.
BACKENDS: Registry[Backend] = Registry("planner backend", PlanningError)


def register_backend(name: str) -> Callable[[B], B]:
    """Decorator: make `backend` the planner backend called `name`."""
    return BACKENDS.register(name)


def backend_names() -> str:
    """The registered names, for messages: "gemini, openai, rules"."""
    return ", ".join(sorted(BACKENDS))


def get_backend(name: str) -> Backend:
    """The backend registered as `name`; PlanningError naming the registered ones otherwise."""
    return BACKENDS.lookup(name)
