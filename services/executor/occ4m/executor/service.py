"""`occ4m serve executor`: the robot controller. It runs the plan's skills itself against the live robot
over Zenoh, with no handle on the simulator (docs/DESIGN.md, "The acting loop").

    occ4m serve executor [--goal TEXT] [--plan PLAN.json] [--lockstep | --free-running]
                         [--hold-timeout 30] [--camera shoulder] [--chunk 0.8] [--episodes N] [--cue-only]
                         [--policy motion|pi05 --checkpoint PATH [--device cuda] [--policy-chunks 20]]

    subscribes   occ4m/<robot>/sim/episode              EpisodeStatus: waits for phase `acting` (goal from it)
                 occ4m/<robot>/robot/state              RobotState (validated; the newest is kept)
                 occ4m/<robot>/memory/snapshot          the live memory (validated; the newest is kept)
                 occ4m/<robot>/camera/<camera>/frame    only the CameraFrame header is read: time, calibration
                 occ4m/<robot>/@alive/*                 the perception and memory tokens (a hold when gone)
    queries      occ4m/<robot>/planner/plan             once per episode (unless --plan or resumed)
                 occ4m/<robot>/memory/history           when no snapshot of the episode's frame came in 2 s
                 occ4m/<robot>/sim/evaluate             at the end, the native criterion (logged, in the status)
    publishes    occ4m/<robot>/robot/command            one RobotCommand per control step, BLOCK
                 occ4m/<robot>/executor/cue             every cue update, BLOCK
                 occ4m/<robot>/executor/status          ExecutorStatus on every change and every 0.5 s
    liveliness   occ4m/<robot>/@alive/executor

One episode: wait for the robot's `acting` phase and for the memory's snapshot of the last observation
frame, ask the planner once (`--goal`, else the episode's goal), then run the plan's skills
(`occ4m.executor.core.Execution`) on `RemoteRobot` and `RemoteEyes` (`occ4m.executor.remote`): the same
skills code as the in-process evaluation. Status: `idle` → `running` (step i) ⇄ `holding` (an input went
stale: the robot holds its targets; the same step resumes when the inputs are fresh) → `done` (every step
succeeded) or `failed` (with the reason: a step that failed, a track the memory lacks, a hold longer than
`--hold-timeout`, no plan). Lockstep follows the robot's announced mode unless `--lockstep` /
`--free-running` says it. After an episode it waits for the next one (`--episodes N`: exits after N).

`--state-dir DIR` (env OCC4M_EXECUTOR_STATE_DIR; a volume in compose): the plan followed, its id, the step
under way and the robot's episode (`episode_id`, task, seed) are written atomically to
DIR/executor-plan.json at the start of every step and removed when the episode ends
(`occ4m.executor.planstate`). An executor restarted during the same episode resumes that plan at that step
(re-grounded from the live memory; the planner is not asked again) and its status carries
`resumed: {plan_id, step}`. A state file that is corrupt, another robot's or another episode's is set aside
(`.rejected`), counted in the status's `plan_state_errors` by kind and logged, and the episode is planned
afresh: it never drives the robot.

`--policy pi05 --checkpoint PATH`: pick and place run by a fine-tuned π0.5 checkpoint through lerobot's
`PI05Policy` (`occ4m.executor.pi05`: the live batch in, one action chunk of `--chunk` s out, `--policy-chunks`
chunks per skill; the robot must publish the wrist camera too); the other skills, and every skill by
default (`--policy motion`), are the motion-planning ones. The folder and lerobot are checked when the
arguments are parsed (one line, exit 2), the weights loaded before the service joins the fabric.

`--cue-only`: today's cue shell without a robot: the active plan step's cue bound against the live memory
at every camera frame (a replayed recording), planned once with `--goal` at `--plan-at-frame`.

API for the skills run elsewhere (`ExecutorService`): `follow(plan)` starts at step 0; `advance()` moves to
the next step (returns False after the last); `publish(cue)` sends a cue computed elsewhere (e.g. each cue
of `Executor.run()`); `on_cue` hooks see every cue published. The planner is never asked twice for one
plan (paper Section 2.3).
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from pydantic import ValidationError

from occ4m import arguments, transport
from occ4m.executor import pi05
from occ4m.executor.binding import CHUNK_S, BindingError, CueBinder
from occ4m.executor.config import ExecutorConfig
from occ4m.executor.core import Execution, StepResult
from occ4m.executor.planstate import PlanKeeper, PlanStore, steps_from
from occ4m.executor.remote import HOLD_TIMEOUT_S, WATCHED, Link, RemoteEyes, RemoteRobot
from occ4m.executor.robot import RobotError
from occ4m.executor.skills import Skill
from occ4m.geometry import Calibration
from occ4m.schemas import Cue, ExecutorStatus, MemorySnapshot, Plan, PlanStep

log = logging.getLogger("occ4m.executor.service")
JSON = zenoh.Encoding.APPLICATION_JSON
ENV_STATE_DIR = "OCC4M_EXECUTOR_STATE_DIR"
#: how long the executor waits for a live snapshot of the episode's frame before asking memory/history
SNAPSHOT_GRACE_S = 2.0


class ExecutorService:
    """Cue publisher: binds the active plan step against the live memory at every camera frame."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: transport.Keys,
        camera: str = "shoulder",
        chunk_s: float = CHUNK_S,
    ) -> None:
        self.session, self.keys, self.camera, self.chunk_s = session, keys, camera, chunk_s
        self.snapshot: MemorySnapshot | None = None
        self.plan: Plan | None = None
        self.step_index = -1
        self.published = 0
        self.counts: Counter[str] = Counter()
        self.on_cue: list[Callable[[Cue], None]] = []
        self.on_snapshot: list[Callable[[MemorySnapshot], None]] = []
        self._binder: CueBinder | None = None
        self._seq = 0
        self._lock = threading.Lock()
        self._publisher = transport.reliable_publisher(session, keys.cue)
        self._snapshots = session.declare_subscriber(keys.snapshot, self._on_snapshot)
        self._frames = session.declare_subscriber(keys.camera_frame(camera), self._on_frame)
        self._token: zenoh.LivelinessToken | None = None

    def declare_alive(self) -> None:
        self._token = transport.declare_alive(self.session, self.keys, "executor")

    # -- plan --------------------------------------------------------------------------------------------

    def follow(self, plan: Plan) -> None:
        """Start executing `plan` at its first step."""
        with self._lock:
            self.plan, self.step_index = plan, -1
        self.advance()

    def advance(self) -> bool:
        """Move to the next step with a target (reset has no cue); False once the plan is done."""
        with self._lock:
            if self.plan is None:
                return False
            self.step_index += 1
            while self.step_index < len(self.plan.steps) and self.plan.steps[self.step_index].target is None:
                self.step_index += 1
            if self.step_index >= len(self.plan.steps):
                self._binder = None
                return False
            step = self.plan.steps[self.step_index]
            self._binder = CueBinder(self.step_index, step, chunk_s=self.chunk_s, seq=self._seq)
            return True

    # -- Zenoh -------------------------------------------------------------------------------------------

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        try:
            snapshot = MemorySnapshot.model_validate_json(sample.payload.to_bytes())
        except ValidationError as exc:
            self.counts["invalid_snapshot"] += 1
            log.warning("invalid MemorySnapshot: %s", exc.errors()[:1])
            return
        self.snapshot = snapshot
        for hook in list(self.on_snapshot):
            hook(snapshot)

    def _on_frame(self, sample: zenoh.Sample) -> None:
        try:
            header = transport.decode_header(
                sample.attachment.to_bytes() if sample.attachment is not None else None
            )
        except transport.FrameError as exc:
            self.counts["invalid_frame"] += 1
            log.warning("%s", exc)
            return
        with self._lock:
            binder, snapshot = self._binder, self.snapshot
            if binder is None or snapshot is None:
                return
            try:
                cue = binder.cue(
                    header.t,
                    header.frame,
                    snapshot,
                    Calibration.from_camera(header.camera),
                    header.camera.name,
                )
            except BindingError as exc:
                self.counts["unbound"] += 1
                log.warning("%s", exc)
                return
            self._seq = binder.seq
        self.publish(cue)

    def publish(self, cue: Cue) -> None:
        self._publisher.put(cue.model_dump_json(), encoding=JSON)
        self.published += 1
        for hook in list(self.on_cue):
            hook(cue)

    def publish_all(self, cues: Iterable[Cue]) -> int:
        """Publish every cue of an executor run (`Executor.run()`), in order; returns how many."""
        n = 0
        for cue in cues:
            self.publish(cue)
            n += 1
        return n

    def request_plan(self, goal: str, timeout: float = 60.0) -> Plan:
        """Ask `planner/plan` once for `goal` (the planner reads the memory itself)."""
        payload = json.dumps({"goal": goal})
        self.counts["plan_requests"] += 1
        for reply in self.session.get(self.keys.plan, payload=payload, timeout=timeout):
            if reply.ok is not None:
                return Plan.model_validate_json(reply.ok.payload.to_bytes())
            reason = reply.err.payload.to_string() if reply.err is not None else "no reason"
            raise RuntimeError(f"planner refused: {reason}")
        raise RuntimeError(f"no planner answered {self.keys.plan} within {timeout:g} s")

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        self._frames.undeclare()
        self._snapshots.undeclare()
        self._publisher.undeclare()


STATUS_EVERY_S = 0.5


class StatusBoard:
    """`executor/status`: published on every change and every `every_s` (DESIGN: at least once a second).
    `update(**fields)` changes the status (extra fields beside ExecutorStatus's are kept: steps, counts)."""

    def __init__(self, session: zenoh.Session, keys: transport.Keys, every_s: float = STATUS_EVERY_S) -> None:
        self._pub = transport.reliable_publisher(session, keys.executor_status)
        self._lock = threading.Lock()
        self._fields: dict[str, Any] = {"state": "idle", "plan": None, "plan_id": None, "step": None}
        self._fields["reason"] = None
        self.history: list[str] = []  # the states in order (one entry per change of state)
        self.on_publish: list[Callable[[dict[str, Any]], None]] = []
        #: more fields read at every publish (the executor's refusal counts)
        self.extra: Callable[[], dict[str, Any]] = dict
        self._stop = threading.Event()
        self._every = every_s
        self._thread = threading.Thread(target=self._beat, name="occ4m-executor-status", daemon=True)
        self._thread.start()

    @property
    def state(self) -> str:
        with self._lock:
            return str(self._fields["state"])

    def update(self, **changes: Any) -> None:
        with self._lock:
            changed = any(self._fields.get(k) != v for k, v in changes.items())
            if changes.get("state", self._fields["state"]) != self._fields["state"] or not self.history:
                self.history.append(str(changes.get("state", self._fields["state"])))
            self._fields.update(changes)
        if changed:
            self.publish()

    def message(self) -> dict[str, Any]:
        extra = self.extra()  # outside the lock: it may take the link's
        with self._lock:
            fields = {**extra, **self._fields}
        plan = fields.get("plan")
        fields["plan"] = plan.model_dump(mode="json", exclude_none=True) if isinstance(plan, Plan) else plan
        fields["t"] = time.time()
        ExecutorStatus.model_validate(fields)  # what goes out is a valid ExecutorStatus (extra fields kept)
        return fields

    def publish(self) -> None:
        msg = self.message()
        with self._lock:
            if self._stop.is_set():
                return
            self._pub.put(json.dumps(msg, separators=(",", ":")), encoding=JSON)
        for hook in list(self.on_publish):
            hook(msg)

    def _beat(self) -> None:
        while not self._stop.wait(self._every):
            try:
                self.publish()
            except Exception:
                log.exception("executor status not published")

    def close(self) -> None:
        with self._lock:
            self._stop.set()
        self._thread.join(timeout=2)
        self._pub.undeclare()


@dataclass
class EpisodeRun:
    """What one driven episode did (also the status's extra fields at the end)."""

    task: str | None
    seed: int | None
    state: str = "failed"
    reason: str | None = None
    plan: Plan | None = None
    steps: list[dict[str, Any]] = field(default_factory=list)
    commands: int = 0
    hold_commands: int = 0
    holds: list[dict[str, Any]] = field(default_factory=list)
    cues: int = 0
    evaluation: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0


class Controller:
    """Drives the live robot through one episode after another (see the module docstring).

    `shell` publishes the cues and asks the planner; `plan` (a Plan to follow instead of asking) and `goal`
    (instead of the episode's) are optional; `lockstep` None follows the robot's announced mode.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: transport.Keys,
        shell: ExecutorService,
        *,
        goal: str = "",
        plan: Plan | None = None,
        lockstep: bool | None = None,
        hold_timeout: float = HOLD_TIMEOUT_S,
        config: ExecutorConfig | None = None,
        watch: Sequence[str] = WATCHED,
        plan_timeout: float = 60.0,
        memory_timeout: float = 30.0,
        skills: dict[str, Skill] | None = None,
        state_dir: Path | None = None,
    ) -> None:
        self.session, self.keys, self.shell = session, keys, shell
        self.skills = dict(skills or {})  # skills run instead of the registered ones (a learned policy's)
        self.goal, self.fixed_plan, self.lockstep = goal.strip(), plan, lockstep
        self.hold_timeout, self.watch = hold_timeout, tuple(watch)
        self.config = config or ExecutorConfig(camera=shell.camera, chunk_s=shell.chunk_s)
        self.plan_timeout, self.memory_timeout = plan_timeout, memory_timeout
        self.link = Link(session, keys, self.config.camera)
        self.status = StatusBoard(session, keys)
        self.plans = PlanKeeper(None if state_dir is None else PlanStore(state_dir, keys.robot))
        self.plans.on_error = self.status.publish
        self.status.extra = lambda: {
            "refused": self.link.refused(),
            **({"plan_state_errors": dict(self.plans.errors)} if self.plans.errors else {}),
        }
        self.runs: list[EpisodeRun] = []
        self.stop = threading.Event()
        self._seq = 0  # RobotCommand seq, increasing over every episode of this process
        self._last_key: tuple[Any, ...] | None = None
        self._saw_other_phase = True

    # -- one episode ------------------------------------------------------------------------------------

    def wait_for_episode(self, stop: threading.Event) -> dict[str, Any] | None:
        """The EpisodeStatus of the next episode in phase `acting` (None when stopped)."""
        link = self.link
        while not stop.is_set():
            with link.cond:
                episode = link.episode
                if episode is not None:
                    key = (episode.get("task"), episode.get("seed"))
                    if episode["phase"] != "acting":
                        self._saw_other_phase = self._saw_other_phase or episode["phase"] == "observing"
                    elif key != self._last_key or self._saw_other_phase:
                        self._last_key, self._saw_other_phase = key, False
                        return dict(episode)
                link.cond.wait(0.25)
        return None

    def run_episode(self, episode: dict[str, Any]) -> EpisodeRun:
        wall0 = time.monotonic()
        run = EpisodeRun(task=episode.get("task"), seed=episode.get("seed"))
        self.runs.append(run)
        self.status.update(
            state="idle",
            plan=None,
            plan_id=None,
            step=None,
            reason=None,
            task=run.task,
            seed=run.seed,
            steps=[],
            commands=0,
            holds=0,
            planner_queries=0,
            resumed=None,
        )
        try:
            self._drive(episode, run)
        except (RobotError, RuntimeError, ValueError, ValidationError) as exc:
            run.state, run.reason = "failed", str(exc)
            log.error("episode %s_%s failed: %s", run.task, run.seed, exc)
        except Exception as exc:  # a bug fails the episode, never leaves the robot moving unobserved
            log.exception("the executor failed")
            run.state, run.reason = "failed", f"{type(exc).__name__}: {exc}"
        self.plans.episode_over()  # its plan is never resumed
        run.wall_s = round(time.monotonic() - wall0, 3)
        self.status.update(
            state=run.state,
            reason=run.reason,
            steps=run.steps,
            commands=run.commands,
            holds=len(run.holds),
            hold_events=run.holds[-20:],
            cue_updates=run.cues,
        )
        log.info(
            "episode %s_%s %s after %.1f s: %d commands, %d holds%s",
            run.task,
            run.seed,
            run.state,
            run.wall_s,
            run.commands,
            len(run.holds),
            f" ({run.reason})" if run.reason else "",
        )
        return run

    def _drive(self, episode: dict[str, Any], run: EpisodeRun) -> None:
        link, status = self.link, self.status
        announced = episode.get("lockstep")
        lockstep = bool(announced) if self.lockstep is None else self.lockstep
        if isinstance(announced, bool) and announced != lockstep:
            raise RuntimeError(
                f"the executor runs {'lockstep' if lockstep else 'free-running'}, the robot "
                f"{'lockstep' if announced else 'free-running'} (--lockstep must match the robot's mode)"
            )
        # the memory has folded the observation phase in (lockstep: the robot waited for it already)
        last = episode.get("frame")
        want = int(last) if isinstance(last, int) else -1

        def fed() -> bool:
            return link.snapshot is not None and link.snapshot_frame >= want

        grace = min(SNAPSHOT_GRACE_S, self.memory_timeout)
        # joined mid-episode (a restart): in lockstep no new snapshot comes until this executor commands
        fetched = link.wait(fed, grace) or (link.fetch_snapshot() and fed())
        if not fetched and not link.wait(fed, self.memory_timeout - grace):
            raise RuntimeError(
                f"no memory/snapshot of frame {want} (the end of the observation phase) within "
                f"{self.memory_timeout:g} s: is the memory service fed by perception?"
            )
        resumed = self.plans.resumable(episode, self.fixed_plan)
        start = 0 if resumed is None else resumed.step
        if resumed is not None:
            plan, plan_id = resumed.plan, resumed.plan_id
            log.warning(
                "resumed plan %s at step %d after a restart (the planner is not asked)", plan_id, start
            )
            status.update(resumed={"plan_id": plan_id, "step": start})
            run.steps += [{"index": i, "skill": plan.steps[i].skill, "outcome": "before restart", "ok": True}
                          for i in range(start)]  # fmt: skip
        elif self.fixed_plan is not None:
            plan = self.fixed_plan
        else:
            goal = self.goal or str(episode.get("goal") or "")
            if not goal:
                raise RuntimeError("no goal: neither --goal nor the episode's EpisodeStatus gives one")
            plan = self.shell.request_plan(goal, timeout=self.plan_timeout)
        run.plan = plan
        if resumed is None:
            plan_id = uuid.uuid4().hex[:12]
        status.update(plan=plan, plan_id=plan_id, planner_queries=self.shell.counts["plan_requests"])
        log.info("plan %s: %s", plan_id, [s.skill for s in plan.steps])
        robot = RemoteRobot(
            link,
            lockstep=lockstep,
            scene=episode,
            first_seq=self._seq,
            hold_timeout=self.hold_timeout,
            watch=self.watch,
            stop=self.stop,
        )
        try:
            execution = Execution(robot, RemoteEyes(link, self.config.camera), plan, self.config)
            execution.skills.update(self.skills)
            current: dict[str, Any] = {"step": None}

            def on_start(index: int, step: PlanStep) -> None:
                current["step"] = index
                self.plans.persist(self.keys.robot, episode, plan_id, plan, index, execution.ledger.held)
                status.update(state="running", step=index, reason=None)

            def on_end(result: StepResult) -> None:
                run.steps.append(_step_entry(result))
                status.update(steps=list(run.steps), commands=robot.commands)

            def on_hold(reason: str) -> None:
                status.update(state="holding", reason=reason, holds=len(robot.holds))

            def on_resume() -> None:
                status.update(state="running", reason=None)

            execution.on_step_start.append(on_start)
            execution.on_step_end.append(on_end)
            robot.on_hold.append(on_hold)
            robot.on_resume.append(on_resume)
            if resumed is not None:
                robot.rejoin()  # a camera frame before the step's first look
                # the gripper as last commanded: a held cube's fingers stand wider than the guess from the
                # finger width that the loop starts with (open), and the cube would be let go
                execution.gripper_cmd = float(robot.current.gripper)
            for cue in steps_from(execution, start, None if resumed is None else resumed.held):
                self.shell.publish(cue)
                run.cues += 1
        finally:
            self._seq = robot.seq
            run.commands, run.hold_commands = robot.commands, robot.hold_commands
            run.holds = [
                {"reason": h.reason, "t": round(h.t, 3), "seconds": round(h.seconds, 3), "resumed": h.resumed}
                for h in robot.holds
            ]
            robot.close()
        failed = next((s for s in run.steps if not s["ok"]), None)
        for i in range(len(run.steps), len(plan.steps)):
            run.steps.append({"skill": plan.steps[i].skill, "outcome": "not run", "ok": False})
        run.evaluation = {
            k: v for k, v in robot.evaluate().items() if isinstance(v, bool | int | float | str)
        }
        if failed is None:
            run.state, run.reason = "done", None
        else:
            run.state = "failed"
            run.reason = f"step {failed['index']} ({failed['skill']}): {failed.get('error') or 'failed'}"

    def serve(self, stop: threading.Event, episodes: int | None = None) -> None:
        """Run episodes until `stop` (or after `episodes` of them)."""
        self.stop = stop
        self.status.publish()
        n = 0
        while not stop.is_set() and (episodes is None or n < episodes):
            episode = self.wait_for_episode(stop)
            if episode is None:
                return
            self.run_episode(episode)
            n += 1

    def close(self) -> None:
        self.status.close()
        self.link.close()


def _step_entry(result: StepResult) -> dict[str, Any]:
    return {
        "index": result.index,
        "skill": result.skill,
        "outcome": "ok" if result.ok else "failed",
        "ok": result.ok,
        "error": result.error,
        "cause": result.cause,
        "retries": result.retries,
        "checks": result.checks,
        "replans": result.replans,
        "cue_updates": result.cue_updates,
        "sim_s": round(result.sim_s, 3),
        "wall_s": round(result.wall_s, 3),
    }


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = arguments.ArgumentParser(prog="occ4m serve executor", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--plan", type=arguments.readable_file, help="a Plan JSON to follow instead of asking the planner"
    )
    parser.add_argument("--goal", default="", help="the goal to plan for (default: the episode's own)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--lockstep", dest="lockstep", action="store_true", default=None, help="the robot runs lockstep"
    )
    mode.add_argument(
        "--free-running", dest="lockstep", action="store_false", help="the robot runs at real time"
    )
    parser.add_argument(
        "--hold-timeout",
        type=arguments.positive_float,
        default=HOLD_TIMEOUT_S,
        help=f"fail the step after holding this long, s (default {HOLD_TIMEOUT_S:g})",
    )
    parser.add_argument(
        "--watch",
        default=",".join(WATCHED),
        help="services whose liveliness token gone holds the robot (comma-separated)",
    )
    parser.add_argument(
        "--episodes", type=arguments.positive_int, default=None, help="exit after this many episodes"
    )
    parser.add_argument(
        "--state-dir",
        type=arguments.output_dir,
        default=os.environ.get(ENV_STATE_DIR) or None,
        help=f"persist the plan and the step under way here: a restart mid-plan resumes it (env {ENV_STATE_DIR})",
    )
    parser.add_argument("--cue-only", action="store_true", help="no robot: publish cues only (a replay)")
    parser.add_argument(
        "--plan-at-frame",
        type=int,
        default=-1,
        help="--cue-only: plan when the memory has folded in this frame (default -1: once it holds a track)",
    )
    parser.add_argument("--camera", default="shoulder", help="camera whose view the cue is reprojected into")
    parser.add_argument(
        "--chunk", type=arguments.positive_float, default=CHUNK_S, help="re-grounding period, s (paper: 0.8)"
    )
    parser.add_argument(
        "--policy",
        choices=POLICIES,
        default="motion",
        help="who runs pick and place: motion planning (default) or a fine-tuned π0.5 checkpoint",
    )
    parser.add_argument(
        "--checkpoint", type=Path, help="--policy pi05: the lerobot checkpoint folder (…/pretrained_model)"
    )
    parser.add_argument("--device", default="cuda", help="--policy pi05: the torch device (default cuda)")
    parser.add_argument(
        "--policy-chunks",
        type=arguments.positive_int,
        default=pi05.MAX_CHUNKS,
        help=f"--policy pi05: action chunks per skill (default {pi05.MAX_CHUNKS})",
    )
    transport.add_arguments(parser)
    args = parser.parse_args(list(argv))
    _check_policy(parser, args)
    return args


POLICIES = ("motion", "pi05")


def _check_policy(parser: arguments.ArgumentParser, args: argparse.Namespace) -> None:
    """`--policy pi05` needs a π0.5 checkpoint folder and an importable lerobot; `--checkpoint` nothing else."""
    if args.policy != "pi05":
        if args.checkpoint is not None:
            parser.fail("--checkpoint", f"is for --policy pi05 (the policy is {args.policy})")
        return
    if args.checkpoint is None:
        parser.fail(
            "--checkpoint", "--policy pi05 needs a checkpoint folder (lerobot-train's …/pretrained_model)"
        )
    if args.cue_only:
        parser.fail("--policy", "pi05 drives the robot; --cue-only runs no skill")
    try:
        pi05.check_checkpoint(args.checkpoint)
    except pi05.CheckpointError as exc:
        parser.fail("--checkpoint", str(exc))
    try:
        pi05.import_pi05()
    except ImportError as exc:
        parser.fail("--policy", f"pi05: {' '.join(str(exc).split())}")


def _learned_skills(args: argparse.Namespace) -> dict[str, Skill] | None:
    """The π0.5 checkpoint's pick and place (`--policy pi05`); None when it cannot be loaded (logged)."""
    try:
        runner = pi05.Pi05Runner.load(args.checkpoint, device=args.device)
    except (pi05.CheckpointError, ImportError, OSError, RuntimeError, ValueError) as exc:
        log.error("cannot load the π0.5 checkpoint %s: %s", args.checkpoint, exc)
        return None
    log.info("π0.5 checkpoint %s on %s runs %s", args.checkpoint, args.device, ", ".join(pi05.LEARNED_SKILLS))
    return {s: pi05.learned_skill(s, runner.predict, args.policy_chunks) for s in pi05.LEARNED_SKILLS}


def main(argv: Sequence[str]) -> int:
    args = parse_args(argv)
    transport.configure_logging()
    plan = None
    if args.plan is not None:
        try:
            plan = Plan.model_validate_json(args.plan.read_bytes())
        except (OSError, ValidationError) as exc:
            log.error("cannot use plan %s: %s", args.plan, exc)
            return 2
    skills: dict[str, Skill] | None = {}
    if args.policy == "pi05":
        skills = _learned_skills(args)
        if skills is None:
            return 2
    joined = transport.join(args, log)
    if joined is None:
        return 1
    cfg, session = joined
    service = ExecutorService(session, cfg.keys(), args.camera, args.chunk)
    if args.cue_only:
        return _cue_only(args, plan, session, service)
    controller = Controller(
        session,
        cfg.keys(),
        service,
        goal=args.goal,
        plan=plan,
        lockstep=args.lockstep,
        hold_timeout=args.hold_timeout,
        watch=[w for w in args.watch.split(",") if w],
        skills=skills,
        state_dir=args.state_dir,
    )
    stop = threading.Event()
    # the arm planner's mplib (seconds to import) loads while the robot starts, not after the plan arrives
    threading.Thread(target=_preload, args=("mplib",), name="occ4m-executor-preload", daemon=True).start()

    def drive() -> None:
        try:
            controller.serve(stop, args.episodes)
        finally:
            stop.set()  # the last episode is over (--episodes): the process ends

    worker = threading.Thread(target=drive, name="occ4m-executor")
    service.declare_alive()
    worker.start()
    try:
        transport.wait_for_signal(stop)
    finally:
        stop.set()
        worker.join(timeout=10)
        controller.close()
        service.close()
        session.close()
    failed = [r for r in controller.runs if r.state != "done"]
    log.info("executor stopped after %d episode(s), %d failed", len(controller.runs), len(failed))
    return 0


def _preload(module: str) -> None:
    try:
        importlib.import_module(module)
    except ImportError as exc:  # the skills that need it will say so when they run
        log.warning("cannot preload %s: %s", module, exc)


def _cue_only(
    args: argparse.Namespace, plan: Plan | None, session: zenoh.Session, service: ExecutorService
) -> int:
    """Today's cue shell: no robot, cues bound against the live memory at every camera frame."""
    if plan is not None:
        service.follow(plan)
    elif args.goal.strip():
        asked = threading.Event()

        def plan_once(snapshot: MemorySnapshot) -> None:
            ready = (
                snapshot.objects if args.plan_at_frame < 0 else (snapshot.frame or 0) >= args.plan_at_frame
            )
            if ready and not asked.is_set():
                asked.set()
                threading.Thread(target=ask, daemon=True).start()

        def ask() -> None:
            try:
                service.follow(service.request_plan(args.goal))
                log.info("following a %d-step plan", len(service.plan.steps) if service.plan else 0)
            except (RuntimeError, ValidationError) as exc:
                log.error("planning failed: %s", exc)

        service.on_snapshot.append(plan_once)
    service.declare_alive()
    try:
        transport.wait_for_signal()
    finally:
        service.close()
        session.close()
    log.info("executor stopped after %d cues", service.published)
    return 0
