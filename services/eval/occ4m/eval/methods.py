"""The methods and diagnostics the harness replays each recording to (paper Section 3.1).

- ``occ4m``: perception -> memory -> planner, over the recorded shoulder frames;
- ``oracle-memory``: the memory fed from simulator state (``occ4m.sim.oracle.oracle_frames``), same planner;
- ``oracle-plan`` (oracle memory+plan): the task's ground-truth plan;
- ``oracle-actions``: OCC4M's memory decision, executed from privileged state (only its end-to-end result
  differs from ``occ4m``);
- ``framesamp``: the raw-history VLM baseline (``occ4m.planner.framesamp``), when a VLM backend is set.

Every method turns one :class:`~occ4m.recording.Episode` into a :class:`MethodOutput`: the memory
decision, the plan behind it and the final memory snapshot (for execution and figures).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from occ4m.eval.metrics import Decision, PredictedTransfer
from occ4m.recording import Episode, EpisodeMeta
from occ4m.schemas import MemoryConfig, MemorySnapshot, Plan, PlanStep, Target

METHODS = ["occ4m", "oracle-actions", "oracle-memory", "oracle-plan", "framesamp"]
#: ``--oracle`` word -> method
ORACLES = {"memory": "oracle-memory", "plan": "oracle-plan", "actions": "oracle-actions"}
#: How the paper's tables name each method
PAPER_NAMES = {
    "occ4m": "OCC4M",
    "oracle-actions": "OCC4M + oracle actions",
    "oracle-memory": "OCC4M + oracle memory",
    "oracle-plan": "OCC4M + oracle memory+plan",
    "framesamp": "FrameSamp",
}


@dataclass
class MethodOutput:
    """``memory`` / ``perception``: the live objects behind the decision (for execution; not stored)."""

    decision: Decision
    plan: Plan | None = None
    snapshot: MemorySnapshot | None = None
    memory: Any = None
    perception: Any = None


@dataclass
class RunConfig:
    """What a method needs besides the episode."""

    planner: str = "rules"
    detector: str = "offline"
    framesamp_backend: str | None = None
    framesamp_k: int = 32


def decision_from_plan(plan: Plan, snapshot: MemorySnapshot) -> Decision:
    """The memory decision a plan commits to: each pick opens a transfer at its target's current location
    (a live track: its position or, hidden beneath a cover, the cover's), the next place/drop closes it."""
    from occ4m.executor.binding import BindingError, resolve

    labels = {o.id: o.label for o in snapshot.objects}
    transfers: list[PredictedTransfer] = []
    for step in plan.steps:
        if step.target is None or step.skill in ("navigate", "reset"):
            continue
        try:
            point = [float(v) for v in resolve(step.target, snapshot)]
        except BindingError as exc:
            return Decision(transfers, error=str(exc))
        if step.skill == "pick":
            tid = step.target.track_id
            transfers.append(PredictedTransfer(pick=point, pick_label=labels.get(tid or ""), pick_track=tid))
        elif step.skill in ("place", "drop"):
            if not transfers or transfers[-1].place is not None:
                transfers.append(PredictedTransfer(pick=None))
            transfers[-1].place = point
    return Decision(transfers)


def ground_truth_plan(meta: EpisodeMeta) -> Plan:
    """The task-specific ground-truth plan: pick each required object at its true place, place it at the
    true target (fixed points: the oracle needs no memory)."""
    steps: list[PlanStep] = []
    for tr in meta.ground_truth["transfers"]:
        steps.append(PlanStep(skill="pick", target=Target(point=tr["pick"]["position"])))
        if tr.get("place") is not None:
            steps.append(PlanStep(skill="place", target=Target(point=tr["place"]["position"])))
    return Plan(steps=steps, goal=meta.goal, backend="ground-truth")


def ground_truth_decision(meta: EpisodeMeta) -> Decision:
    return Decision(
        [
            PredictedTransfer(
                pick=tr["pick"]["position"],
                pick_label=tr["pick"]["label"],
                place=None if tr.get("place") is None else tr["place"]["position"],
            )
            for tr in meta.ground_truth["transfers"]
        ]
    )


def memory_config(meta: EpisodeMeta) -> MemoryConfig:
    """The paper's memory thresholds; the episode's covers are the containment candidates."""
    covers = sorted({o.label for o in meta.objects if o.kind == "cover"})
    return MemoryConfig(cover_labels=covers) if covers else MemoryConfig()


def _plan_over(memory: Any, perception: Any, meta: EpisodeMeta, cfg: RunConfig) -> MethodOutput:
    from occ4m.planner import PlanningError, plan

    snapshot = memory.snapshot()
    try:
        p = plan(meta.goal, snapshot, cfg.planner, places=meta.places())
    except PlanningError as exc:
        return MethodOutput(
            Decision(error=f"{type(exc).__name__}: {exc}"), None, snapshot, memory, perception
        )
    return MethodOutput(decision_from_plan(p, snapshot), p, snapshot, memory, perception)


def perceived_memory(episode: Episode, cfg: RunConfig) -> tuple[Any, Any]:
    """Perception over every recorded shoulder frame (``occ4m.perception.episodes``), folded into a fresh
    memory; returns (perception, memory)."""
    from occ4m.memory.tracker import Memory
    from occ4m.perception import PerceptionConfig
    from occ4m.perception.episodes import perceive_episode, perception_for

    perception = perception_for(episode, PerceptionConfig.model_validate({"detector": cfg.detector}))
    memory = Memory(memory_config(episode.meta))
    for frame in perceive_episode(episode, perception):
        memory.update(frame)
    return perception, memory


def oracle_memory(episode: Episode) -> Any:
    """A memory fed from simulator state (``occ4m.sim.oracle.oracle_frames``)."""
    from occ4m.memory.tracker import Memory
    from occ4m.sim.oracle import oracle_frames

    memory = Memory(memory_config(episode.meta))
    for frame in oracle_frames(episode):
        memory.update(frame)
    return memory


def run_occ4m(episode: Episode, cfg: RunConfig) -> MethodOutput:
    perception, memory = perceived_memory(episode, cfg)
    return _plan_over(memory, perception, episode.meta, cfg)


def run_oracle_memory(episode: Episode, cfg: RunConfig) -> MethodOutput:
    return _plan_over(oracle_memory(episode), None, episode.meta, cfg)


def run_oracle_plan(episode: Episode, cfg: RunConfig) -> MethodOutput:
    """The ground-truth decision; for execution, the ground-truth plan over the oracle memory (picks bound
    to the track nearest each true object, places at the true points: ``occ4m.eval.episode``)."""
    memory = oracle_memory(episode)
    snapshot = memory.snapshot()
    try:
        from occ4m.eval.episode import ground_truth_plan as executor_gt_plan

        p = executor_gt_plan(episode, snapshot)
    except (ImportError, LookupError):
        p = ground_truth_plan(episode.meta)
    return MethodOutput(ground_truth_decision(episode.meta), p, snapshot, memory, None)


def configured_vlm() -> str | None:
    """The VLM backend the environment configures (a Gemini key, or an OpenAI key or server), if any."""
    if os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY"):
        return "gemini"
    if os.environ.get("OPENAI_API_KEY") or os.environ.get("OPENAI_BASE_URL"):
        return "openai"
    return None


def framesamp_available(cfg: RunConfig) -> str | None:
    """None when FrameSamp can run, else why not."""
    if (cfg.framesamp_backend or configured_vlm()) is None:
        return (
            "no VLM backend configured (--framesamp-backend gemini|openai, or GEMINI_API_KEY / "
            "OPENAI_BASE_URL in the environment)"
        )
    try:
        import occ4m.planner.framesamp  # noqa: F401
    except ImportError:
        return "occ4m.planner.framesamp is not installed"
    return None


def run_framesamp(episode: Episode, cfg: RunConfig) -> MethodOutput:
    """FrameSamp (``occ4m.planner.framesamp``): K frames and the goal to a VLM, pixels back-projected with
    the named frame's calibration. A malformed or empty answer is a memory failure (Appendix C)."""
    from occ4m.planner import PlanningError
    from occ4m.planner.framesamp import FrameSampConfig, framesamp_episode
    from occ4m.planner.llm import make_model

    backend = cfg.framesamp_backend or configured_vlm() or "gemini"
    try:
        result = framesamp_episode(episode, make_model(backend), FrameSampConfig(k=cfg.framesamp_k))
    except PlanningError as exc:
        return MethodOutput(Decision(error=f"{type(exc).__name__}: {exc}"))
    transfers = [
        PredictedTransfer(
            pick=t.pick.world,
            pick_label=t.pick_label,
            place=None if t.place is None else t.place.world,
            pick_frame=t.pick.frame,
            place_frame=None if t.place is None else t.place.frame,
        )
        for t in result.transfers
    ]
    return MethodOutput(Decision(transfers), result.plan)


RUNNERS: dict[str, Callable[[Episode, RunConfig], MethodOutput]] = {
    "occ4m": run_occ4m,
    "oracle-actions": run_occ4m,
    "oracle-memory": run_oracle_memory,
    "oracle-plan": run_oracle_plan,
    "framesamp": run_framesamp,
}
