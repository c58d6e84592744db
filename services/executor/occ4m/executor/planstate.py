"""The executor's plan state: the plan it follows, persisted so that an executor restarted mid-plan resumes
that plan at the step it was on instead of asking the planner again against a memory that has changed.

    store = PlanStore(Path("/state"), robot="robot0")   # `occ4m serve executor --state-dir /state`
    store.save(PlanState(robot=..., episode_id=..., task=..., seed=..., plan_id=..., plan=..., step=k))
    state = store.load()        # None when there is none; PlanStateError (kind corrupt / foreign) when
                                # the file is not a plan state of this robot: never trusted, never a crash
    store.clear()               # the episode is over

One JSON file, `executor-plan.json` in the state folder, written atomically (a temporary file in the same
folder, flushed to disk, then renamed over the old one): a crash mid-write leaves the previous state whole.
Whether a loaded state belongs to the episode the robot runs now is the caller's to check
(`PlanState.matches`): a plan of another episode is stale and is discarded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from occ4m.executor.core import Execution
from occ4m.executor.objects import Transfer
from occ4m.schemas import Cue, Plan
from occ4m.schemas.types import Finite
from occ4m.validation import explain

log = logging.getLogger("occ4m.executor.planstate")

STATE_FILE = "executor-plan.json"
#: the largest state file read (a plan is at most 64 steps; anything far larger is not ours)
MAX_BYTES = 1 << 20

PlanStateKind = Literal["corrupt", "foreign", "stale"]


class PlanStateError(ValueError):
    """A plan state file that cannot be trusted: `kind` corrupt (unreadable, not JSON, not a PlanState),
    foreign (another robot's) or stale (another episode's)."""

    def __init__(self, kind: PlanStateKind, message: str) -> None:
        super().__init__(message)
        self.kind: PlanStateKind = kind


class Held(BaseModel):
    """The object in the hand when the step started (the executor's ledger: a pick's grasp), so that the
    resumed step carries it as the one that grasped it did (not as an obstacle in the hand)."""

    model_config = ConfigDict(strict=True, extra="forbid")

    track_id: str | None = Field(default=None, max_length=128)
    label: str = Field(max_length=200)
    origin: tuple[Finite, Finite, Finite]
    t: Finite


class PlanState(BaseModel):
    """What the executor persists at the start of every plan step."""

    model_config = ConfigDict(strict=True, extra="forbid")

    version: Literal[1] = 1
    robot: str = Field(min_length=1, max_length=128)
    #: the robot's announced episode (EpisodeStatus extra field `episode_id`) and its task and seed
    episode_id: str = Field(min_length=1, max_length=128)
    task: str = Field(min_length=1, max_length=64)
    seed: int = Field(ge=0)
    plan_id: str = Field(min_length=1, max_length=128)
    plan: Plan
    #: the index of the step under way (the steps before it succeeded)
    step: int = Field(ge=0)
    held: Held | None = None

    @model_validator(mode="after")
    def _step_in_plan(self) -> PlanState:
        if self.step >= len(self.plan.steps):
            raise ValueError(f"step {self.step} is beyond the plan's {len(self.plan.steps)} steps")
        return self

    def matches(self, episode: Mapping[str, Any]) -> str | None:
        """None when this state belongs to `episode` (an EpisodeStatus with its extras); else why not."""
        announced = (episode.get("episode_id"), episode.get("task"), episode.get("seed"))
        if announced[0] is None:
            return "the robot announces no episode_id, so the plan cannot be proven to be this episode's"
        if announced != (self.episode_id, self.task, self.seed):
            return (
                f"the plan was for episode {self.episode_id} ({self.task}_{self.seed}), the robot runs "
                f"{announced[0]} ({announced[1]}_{announced[2]})"
            )
        return None


class PlanStore:
    """The plan state file of one robot namespace in `directory` (created on the first save)."""

    def __init__(self, directory: Path, robot: str) -> None:
        self.directory, self.robot = Path(directory), robot
        self.path = self.directory / STATE_FILE

    def save(self, state: PlanState) -> None:
        """Replace the state file atomically (raises OSError when the folder cannot be written)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{STATE_FILE}.", dir=self.directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(state.model_dump_json())
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        with contextlib.suppress(OSError):  # the rename itself on disk (not every filesystem allows it)
            dirfd = os.open(self.directory, os.O_RDONLY)
            try:
                os.fsync(dirfd)
            finally:
                os.close(dirfd)

    def load(self) -> PlanState | None:
        """The saved state, None when there is none; PlanStateError when it cannot be trusted."""
        try:
            with self.path.open("rb") as f:
                raw = f.read(MAX_BYTES + 1)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise PlanStateError("corrupt", f"cannot read {self.path}: {exc.strerror}") from None
        if len(raw) > MAX_BYTES:
            raise PlanStateError("corrupt", f"{self.path} is over {MAX_BYTES} bytes: not a plan state")
        try:
            state = PlanState.model_validate_json(raw)
        except ValidationError as exc:
            raise PlanStateError(
                "corrupt", f"{self.path} is not a plan state: {explain(exc, limit=3)}"
            ) from None
        if state.robot != self.robot:
            raise PlanStateError(
                "foreign",
                f"{self.path} holds robot {state.robot!r}'s plan, this executor drives {self.robot!r}",
            )
        return state

    def clear(self) -> None:
        """Forget the state (the episode is over, or the file was not to be trusted)."""
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


class PlanKeeper:
    """The executor's use of a `PlanStore` (None: `--state-dir` not given, nothing persisted): which saved
    plan to resume for an episode, the step under way saved, errors counted by kind (`errors`: corrupt,
    foreign, stale, write, no_episode_id) and logged, never raised. `on_error` is called after each count
    (the service publishes its status)."""

    def __init__(self, store: PlanStore | None, on_error: Callable[[], None] | None = None) -> None:
        self.store = store
        self.errors: Counter[str] = Counter()
        self.on_error = on_error

    def resumable(self, episode: Mapping[str, Any], fixed_plan: Plan | None = None) -> PlanState | None:
        """The saved plan state of this very episode, or None (a state not to be trusted is set aside as
        `executor-plan.json.rejected`: it is never resumed)."""
        if self.store is None:
            return None
        try:
            state = self.store.load()
        except PlanStateError as exc:
            self._error(exc.kind, str(exc))
            return None
        if state is None:
            return None
        why = state.matches(episode)
        if why is None and fixed_plan is not None and state.plan != fixed_plan:
            why = "it is not the plan given with --plan"
        if why is not None:
            self._error("stale", f"plan {state.plan_id} of {self.store.path} not resumed: {why}")
            return None
        return state

    def persist(
        self,
        robot: str,
        episode: Mapping[str, Any],
        plan_id: str,
        plan: Plan,
        step: int,
        held: Transfer | None = None,
    ) -> None:
        """Save the step under way (and what the hand holds); a write that fails is counted, never fatal."""
        if self.store is None:
            return
        episode_id = episode.get("episode_id")
        if not isinstance(episode_id, str) or not episode_id:
            self._error("no_episode_id", "the robot announces no episode_id: the plan is not persisted")
            return
        try:
            self.store.save(
                PlanState(
                    robot=robot,
                    episode_id=episode_id,
                    task=str(episode.get("task")),
                    seed=int(episode.get("seed") or 0),
                    plan_id=plan_id,
                    plan=plan,
                    step=step,
                    held=None
                    if held is None
                    else Held(
                        track_id=held.track_id,
                        label=held.label,
                        origin=tuple(float(x) for x in held.origin[:3]),  # type: ignore[arg-type]
                        t=float(held.t_grasp),
                    ),
                )
            )
        except (OSError, ValidationError, TypeError, ValueError) as exc:
            self._error("write", f"plan state not saved to {self.store.path}: {exc}")

    def episode_over(self) -> None:
        if self.store is not None:
            self.store.clear()

    def _error(self, kind: str, message: str) -> None:
        first = not self.errors[kind]
        self.errors[kind] += 1
        if kind in ("corrupt", "foreign", "stale"):
            log.error("plan state %s: %s (set aside; the episode is planned afresh)", kind, message)
            assert self.store is not None
            try:
                os.replace(self.store.path, self.store.path.with_name(STATE_FILE + ".rejected"))
            except OSError as exc:
                log.error("cannot set %s aside: %s", self.store.path, exc.strerror)
                self.store.clear()
        elif first or kind == "write":
            log.error("%s", message)
        if self.on_error is not None:
            self.on_error()


def steps_from(execution: Execution, start: int, held: Held | None = None) -> Iterator[Cue]:
    """`execution.run()` from step `start` on (a resumed plan): every cue; a failed step stops it. `held`:
    the object the hand held when step `start` began, the ledger's again."""
    if held is not None:
        execution.ledger.grasped(held.track_id, held.label, np.asarray(held.origin, dtype=np.float64), held.t)
    steps = execution.plan.steps
    for i in range(start, len(steps)):
        if not (yield from execution.run_step(i, steps[i])):
            return
