"""Every way a planner call can fail. One episode gets one plan or one `PlanningError` (paper Section 2.3:
a malformed or empty answer is a planning failure, not a guess)."""

from __future__ import annotations


class PlanningError(Exception):
    """The planner could not produce a valid plan for this goal and memory."""


class GoalNotUnderstood(PlanningError):
    """The rules backend cannot compile the goal text into memory queries."""


class MemoryQueryError(PlanningError):
    """A memory query has no answer: nothing in memory matches it."""


class AmbiguousMemory(MemoryQueryError):
    """A memory query has several equally good answers; the planner refuses to guess between them."""


class BackendError(PlanningError):
    """A model backend failed: not installed, unreachable, refused the request, or answered malformed JSON."""
