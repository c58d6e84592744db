"""The executor core: a plan, a robot and the live memory in; skills run, cues out (paper Section 2.3,
Appendix A).

    executor = Executor(env, plan, memory, perception)   # in this process: a ManiSkill env, a local memory
    for cue in executor.run():          # every cue update, in order (what the shell publishes)
        ...
    result = executor.result()          # native success (robot.evaluate()), per-step figures

    execution = Execution(robot, eyes, plan)              # any Robot and Eyes: e.g. the live robot over
    result = execution.execute()                          # Zenoh (occ4m.executor.remote), the same skills

`Execution` runs a plan's skills against a `Robot` (`occ4m.executor.robot`) and `Eyes`
(`occ4m.executor.eyes`); `Executor` is the in-process case: `SimRobot(env)` and `LocalEyes(env, memory,
perception)`, the loop's clock going on one control step after the memory's newest frame.

Closed loop (`occ4m.executor.loop`): every `frame_every` control steps the shoulder camera is rendered,
perceived and folded into the memory; a `track_id` target is re-resolved from the live memory at
action-chunk boundaries (`CueBinder`, 0.8 s) and, when it moved, the arm path is re-planned toward the new
place (mplib, not the task planner: the plan is never asked for again). A `point` target is a historical
place and never moves.

Skills (`occ4m.executor.skills`, one module each, chosen by the step's skill word; motion planning, as in
ManiSkill's own solutions): pick, place, drop, reset and navigate, written once against `Robot`. The env of
`Executor` is a task env of `occ4m.sim` (control mode `pd_joint_pos`) or anything with the members of
`occ4m.executor.protocols.RobotEnv`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occ4m.executor.binding import BindingError, CueBinder
from occ4m.executor.config import ExecutorConfig
from occ4m.executor.eyes import Eyes, LocalEyes
from occ4m.executor.loop import LiveLoop, SkillFailure, StepNotes
from occ4m.executor.motion import MotionPlanningError
from occ4m.executor.protocols import FramePerception, LiveMemory, RobotEnv
from occ4m.executor.robot import Robot, RobotError, SimRobot
from occ4m.executor.skills import Skill, get_skill
from occ4m.schemas import Cue, Plan, PlanStep

__all__ = ["Execution", "ExecutionResult", "Executor", "StepResult"]


@dataclass
class StepResult:
    index: int
    skill: str
    ok: bool
    sim_s: float
    wall_s: float
    cue_updates: int
    arm_plans: int
    replans: int
    error: str | None = None
    #: why it failed: grasp (nothing held after every retry), carry (the object lost on the way), place
    #: (not where it was let go, or no way down there), memory (the target is not in the memory), timeout
    #: (the robot's inputs stayed stale), motion (no arm or base motion for another skill); None when ok
    cause: str | None = None
    retries: list[dict[str, Any]] = field(default_factory=list)  # each retry: attempt, cause
    checks: dict[str, Any] = field(default_factory=dict)  # the skill's self-checks and their outcomes


@dataclass
class ExecutionResult:
    """What one plan's execution did. `success` is the task's native criterion (env.evaluate())."""

    success: bool
    steps: list[StepResult]
    cues: int
    cue_updates: int
    frames: int
    sim_s: float
    wall_s: float
    evaluation: dict[str, Any] = field(default_factory=dict)


class Execution(LiveLoop):
    """Runs one plan on a robot against the live memory its eyes see. `run()` yields every cue update.

    `on_step(execution)` is called after every control step (tests use it to perturb the scene);
    `on_step_start(index, step)` / `on_step_end(result)` around every plan step (the service's status).
    """

    def __init__(
        self,
        robot: Robot,
        eyes: Eyes,
        plan: Plan,
        config: ExecutorConfig | None = None,
        on_step: Callable[[Any], None] | None = None,
    ) -> None:
        super().__init__(robot, eyes, config or ExecutorConfig(), on_step)
        self.plan = plan
        self.t_start = self.t
        self.cue_updates = 0
        self.replans = 0
        self.step_results: list[StepResult] = []  # one per finished step
        self.on_step_start: list[Callable[[int, PlanStep], None]] = []
        self.on_step_end: list[Callable[[StepResult], None]] = []
        #: skills run instead of the registered ones, by name (a learned policy's: `occ4m.executor.pi05`)
        self.skills: dict[str, Skill] = {}
        self._wall = 0.0

    def run(self) -> Iterator[Cue]:
        """Execute every step of the plan in order; yields each cue as it is produced. A step that fails
        (no reachable pose, nothing grasped) stops the execution."""
        wall0 = time.perf_counter()
        try:
            for i, step in enumerate(self.plan.steps):
                ok = yield from self.run_step(i, step)
                if not ok:
                    break
        finally:
            self._wall += time.perf_counter() - wall0

    def run_step(self, index: int, step: PlanStep) -> Generator[Cue, None, bool]:
        """One skill; returns (as the generator's value) whether it succeeded."""
        t0, w0, plans0, replans0 = self.t, time.perf_counter(), self.arm.calls, self.replans
        for hook in list(self.on_step_start):
            hook(index, step)
        seq = len(self.cues)  # the cue seq counts on across steps (one per cue of the episode)
        self.binder = None
        if step.target:
            self.binder = CueBinder(index, step, chunk_s=self.config.chunk_s, seq=seq, resolver=self._resolve)
        self.notes = StepNotes()
        error: str | None = None
        try:
            if self.binder is not None:
                yield from self.observe(force=True)
            ok = bool((yield from (self.skills.get(step.skill) or get_skill(step.skill))(self)))
        except SkillFailure as exc:  # the skill's own check failed (after its retries)
            ok, error, self.notes.cause = False, str(exc), exc.cause
        except (MotionPlanningError, BindingError, RobotError) as exc:
            # unreachable, the track is not in memory, or the robot's inputs stayed stale too long
            ok, error = False, str(exc)
            self.notes.cause = _cause(step.skill, exc)
        result = StepResult(
            index=index,
            skill=step.skill,
            ok=ok,
            sim_s=self.t - t0,
            wall_s=time.perf_counter() - w0,
            cue_updates=self.binder.updates if self.binder else 0,
            arm_plans=self.arm.calls - plans0,
            replans=self.replans - replans0,
            error=error if error else (None if ok else f"{step.skill} failed"),
            cause=None if ok else (self.notes.cause or _cause(step.skill, None)),
            retries=list(self.notes.retries),
            checks=dict(self.notes.checks),
        )
        self.step_results.append(result)
        if self.binder is not None:
            self.cue_updates += self.binder.updates
        for end in list(self.on_step_end):
            end(result)
        return ok

    def _resolve(self, target: Any, snapshot: Any) -> np.ndarray:
        return self.ledger.where(target, snapshot)[0]

    def execute(self) -> ExecutionResult:
        """Run the whole plan, discarding the cues, and return the result."""
        for _ in self.run():
            pass
        return self.result()

    def result(self) -> ExecutionResult:
        evaluation = {k: _scalar(v) for k, v in self.robot.evaluate().items()}
        return ExecutionResult(
            success=bool(evaluation.get("success", False)),
            steps=list(self.step_results),
            cues=len(self.cues),
            cue_updates=self.cue_updates,
            frames=self.frames,
            sim_s=self.t - self.t_start,
            wall_s=self._wall,
            evaluation=evaluation,
        )


class Executor(Execution):
    """Runs one plan in a live env in this process against a local memory: `SimRobot(env)` and
    `LocalEyes(env, memory, perception)`.

    `perception` (an `occ4m.perception.Perception`, or anything with its `perceive_frame`) turns live
    frames into detections for the memory; None leaves the memory as it is (no live updates).
    `on_step(executor)` is called after every control step (tests use it to perturb the scene).
    """

    def __init__(
        self,
        env: RobotEnv,
        plan: Plan,
        memory: LiveMemory,
        perception: FramePerception | None = None,
        config: ExecutorConfig | None = None,
        on_step: Callable[[Executor], None] | None = None,
    ) -> None:
        config = config or ExecutorConfig()
        self.env = env
        self.u = env.unwrapped
        self.memory, self.perception = memory, perception
        last_t = memory.t
        t0 = 0.0 if last_t is None else float(last_t) + float(self.u.control_timestep)
        eyes = LocalEyes(env, memory, perception, config.camera, config.frame_every)
        super().__init__(SimRobot(env, t0), eyes, plan, config, on_step)


def _cause(skill: str, exc: Exception | None) -> str:
    """The failure cause of a step of `skill` that failed with `exc` (None: it returned False)."""
    if isinstance(exc, BindingError):
        return "memory"
    if isinstance(exc, RobotError):
        return "timeout"
    return {"pick": "grasp", "place": "place", "drop": "place"}.get(skill, "motion")


def _scalar(v: Any) -> Any:
    """A tensor or array of the env's evaluation as a plain number (one sub-scene) or list."""
    if hasattr(v, "cpu"):
        v = v.cpu().numpy()
    if isinstance(v, np.ndarray):
        return v.reshape(-1)[0].item() if v.size == 1 else v.tolist()
    return v
