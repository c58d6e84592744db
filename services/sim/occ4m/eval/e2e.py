"""End-to-end execution of a method's plan from each episode's recorded end state (paper Section 3.1).

Success is the environment's native criterion (``BaseTaskEnv.evaluate``: 8 cm for T1/T1c/T3, 12 cm for
T2/T5/T6 with resting height, T4 a grasp of the right cover). It needs the executor's core
(``occ4m.executor.core``); until that exists ``run_e2e`` returns None and ``e2e_success`` is null.
"""

from __future__ import annotations

from typing import Any

from occ4m.eval.methods import MethodOutput
from occ4m.sim.recording import Episode


def executor_available() -> str | None:
    """None when the executor core can run here, else why not."""
    try:
        import occ4m.executor.core  # noqa: F401
    except ImportError as exc:
        return f"no executor core ({exc})"
    return None


def run_e2e(episode: Episode, method: str, output: MethodOutput) -> dict[str, Any] | None:
    """Execute ``output.plan`` from the episode's end state; None when it cannot run here."""
    if executor_available() is not None or output.plan is None:
        return None
    return None
