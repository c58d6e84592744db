"""Every way a planner call can fail. One episode gets one plan or one `PlanningError` (paper Section 2.3:
a malformed or empty answer is a planning failure, not a guess)."""

from __future__ import annotations

from occ4m import queries


class PlanningError(Exception):
    """The planner could not produce a valid plan for this goal and memory."""


class GoalNotUnderstood(PlanningError):
    """The rules backend cannot compile the goal text into memory queries."""


class MemoryQueryError(PlanningError, queries.MemoryQueryError):
    """A memory query has no answer: nothing in memory matches it (`plan` raises it for the query's
    own `occ4m.queries.MemoryQueryError`, so it is both a planning failure and a query failure)."""


class AmbiguousMemory(MemoryQueryError, queries.AmbiguousMemory):
    """A memory query has several equally good answers; the planner refuses to guess between them."""


def as_planning_error(exc: queries.MemoryQueryError) -> MemoryQueryError:
    """The planning failure for a memory query that had no single answer (same message)."""
    if isinstance(exc, MemoryQueryError):
        return exc
    cls = AmbiguousMemory if isinstance(exc, queries.AmbiguousMemory) else MemoryQueryError
    return cls(str(exc))


class BackendError(PlanningError):
    """A model backend failed: not installed, unreachable, refused the request, or answered malformed JSON."""
