"""The executor core: a plan, a live ManiSkill env and the memory in; skills run, cues out (paper Section
2.3, Appendix A).

    executor = Executor(env, plan, memory, perception)
    for cue in executor.run():          # every cue update, in order (what the shell publishes)
        ...
    result = executor.result()          # native success (env.evaluate()), per-step figures

Closed loop: every `frame_every` control steps the shoulder camera is rendered, perceived and folded into
the memory; a `track_id` target is re-resolved from the live memory at action-chunk boundaries
(`CueBinder`, 0.8 s) and, when it moved, the arm path is re-planned toward the new place (mplib, not the
task planner: the plan is never asked for again). A `point` target is a historical place and never moves.

Skills (motion planning, as in ManiSkill's own solutions): pick (pre-grasp above the cued point, descend,
close, lift), place (above the point, descend, open, retreat), drop (open above the point), reset (arm
tucked, gripper open) and navigate (ramped straight-line base trajectory that brings the point to
`standoff` ahead of the base). The env must be a task env of `occ4m.sim` (control mode `pd_joint_pos`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occ4m.executor.base import BaseTrajectory
from occ4m.executor.binding import CHUNK_S, BindingError, CueBinder, resolve
from occ4m.executor.motion import (
    CLOSED,
    N_ARM,
    N_BASE,
    OPEN,
    ArmPath,
    ArmPlanner,
    FloatArray,
    MotionPlanningError,
    top_down_grasp,
)
from occ4m.executor.render import draw_ring
from occ4m.geometry import Calibration
from occ4m.schemas import CameraInfo, Cue, MemorySnapshot, Plan, PlanStep

#: The arm above the table in front of the base, fingers down: where picks and places start from.
READY_ARM_QPOS = (0.0, 0.1, 0.0, -2.2, 0.0, 2.3, 0.785)


@dataclass(frozen=True)
class ExecutorConfig:
    """Executor settings; the paper's values are the defaults where it gives one."""

    chunk_s: float = CHUNK_S  # paper Appendix A: the cue is re-grounded at 0.8 s action-chunk boundaries
    frame_every: int = 2  # control steps between live frames (20 Hz control -> 10 Hz, the recording rate)
    camera: str = "shoulder"
    replan_tol_m: float = 0.01  # re-plan the arm when the re-grounded target moved farther than this
    pregrasp_m: float = 0.10  # approach height above the target
    lift_m: float = 0.15  # lift height after a grasp, above the table
    min_hold_z: float = 0.025  # a held object's centre never goes below this (a cube's half size)
    place_clear_m: float = 0.008  # released this far above its resting height
    drop_m: float = 0.10  # drop: released this far above the target
    gripper_steps: int = 10
    settle_steps: int = 10
    held_min_width: float = 0.004  # finger joint (m) above which something is between the fingers
    base_speed: float = 0.3  # m/s, navigate (paper Section 2.3: straight line with a velocity ramp)
    base_accel: float = 0.6  # m/s^2
    standoff: tuple[float, float] = (0.65, 0.0)  # navigate: the target ends this far ahead of the base
    max_advance_m: float = 0.0  # navigate never drives the base farther forward than this (table edges)
    max_reach_m: float = 0.70  # planar reach from the arm mount; farther targets shift the base first
    ready_arm_qpos: tuple[float, ...] = READY_ARM_QPOS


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


class Executor:
    """Runs one plan in a live env against a live memory. `run()` yields every cue update.

    `perception` (an `occ4m.perception.pipeline.Perception`, or anything with its `perceive_frame`) turns
    live frames into detections for the memory; None leaves the memory as it is (no live updates).
    `on_step(executor)` is called after every control step (tests use it to perturb the scene).
    """

    def __init__(
        self,
        env: Any,
        plan: Plan,
        memory: Any,
        perception: Any = None,
        config: ExecutorConfig | None = None,
        on_step: Callable[[Executor], None] | None = None,
    ) -> None:
        self.env = env
        self.u = env.unwrapped
        self.plan = plan
        self.memory = memory
        self.perception = perception
        self.config = config or ExecutorConfig()
        self.on_step = on_step
        self.arm = ArmPlanner(self.u)
        self.dt = float(self.u.control_timestep)
        last_t = memory.t if getattr(memory, "t", None) is not None else None
        self.t: float = 0.0 if last_t is None else float(last_t) + self.dt
        self.t_start = self.t
        self.frame = int(memory.snapshot().frame + 1) if last_t is not None else 0
        self.control_steps = 0
        q = self.arm.qpos()
        self._base_cmd = q[:N_BASE].copy()
        self._arm_cmd = q[N_BASE : N_BASE + N_ARM].copy()
        self._gripper = OPEN if q[N_BASE + N_ARM] > 0.02 else CLOSED
        self.binder: CueBinder | None = None
        self.cues: list[Cue] = []
        self.cue_updates = 0
        self.frames = 0
        self.replans = 0
        self.last_rgb: np.ndarray | None = None
        self.last_camera: CameraInfo | None = None
        self._snapshot: MemorySnapshot | None = None
        self.step_results: list[StepResult] = []  # one per finished step
        self._wall = 0.0

    # -- public --------------------------------------------------------------------------------------------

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
        seq = len(self.cues)  # the cue seq counts on across steps (one per cue of the episode)
        self.binder = CueBinder(index, step, chunk_s=self.config.chunk_s, seq=seq) if step.target else None
        error: str | None = None
        try:
            if self.binder is not None:
                yield from self._observe(force=True)
            skill = getattr(self, f"_{step.skill}")
            ok = bool((yield from skill()))
        except (MotionPlanningError, BindingError) as exc:  # unreachable, or the track is not in memory
            ok, error = False, str(exc)
        self.step_results.append(
            StepResult(
                index=index,
                skill=step.skill,
                ok=ok,
                sim_s=self.t - t0,
                wall_s=time.perf_counter() - w0,
                cue_updates=self.binder.updates if self.binder else 0,
                arm_plans=self.arm.calls - plans0,
                replans=self.replans - replans0,
                error=error if error else (None if ok else f"{step.skill} failed"),
            )
        )
        if self.binder is not None:
            self.cue_updates += self.binder.updates
        return ok

    def execute(self) -> ExecutionResult:
        """Run the whole plan, discarding the cues, and return the result."""
        for _ in self.run():
            pass
        return self.result()

    def result(self) -> ExecutionResult:
        info = self.u.evaluate()
        evaluation = {k: _scalar(v) for k, v in info.items()}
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

    def cue_image(self) -> np.ndarray | None:
        """The last shoulder image with the current cue drawn as a ring (what a policy would receive)."""
        if self.last_rgb is None:
            return None
        pixel = self.cues[-1].pixel if self.cues else None
        return draw_ring(self.last_rgb, pixel)

    def target_point(self) -> FloatArray:
        """The cued target's world point now (re-grounded at chunk boundaries)."""
        assert self.binder is not None and self.binder.world_point is not None
        return np.asarray(self.binder.world_point, dtype=np.float64)

    @property
    def base_command(self) -> FloatArray:
        """The base pose (x, y, yaw) being commanded now."""
        return self._base_cmd.copy()

    def holding(self) -> bool:
        return bool(self.arm.qpos()[N_BASE + N_ARM] > self.config.held_min_width)

    # -- the live loop -------------------------------------------------------------------------------------

    def _act(self) -> Iterator[Cue]:
        """One control step with the current base, arm and gripper commands, then the live updates."""
        action = np.concatenate([self._base_cmd, self._arm_cmd, [self._gripper]]).astype(np.float32)
        self.u.step(action)
        self.control_steps += 1
        self.t += self.dt
        if self.on_step is not None:
            self.on_step(self)
        if self.control_steps % self.config.frame_every == 0:
            yield from self._observe()

    def _observe(self, force: bool = False) -> Iterator[Cue]:
        """Render the camera, update the memory from it, and re-ground / reproject the cue."""
        camera, rgb = self._render()
        self.frame += 1
        self.frames += 1
        if self.perception is not None:
            detections = self.perception.perceive_frame(rgb, camera, t=self.t, frame=self.frame)
            self.memory.step(detections)
            self._snapshot = None
        if self.binder is None:
            return
        if self._snapshot is None or self.binder.due(self.t) or force:
            self._snapshot = self.memory.snapshot()
        cue = self.binder.cue(
            self.t, self.frame, self._snapshot, Calibration.from_camera(camera), camera.name
        )
        self.cues.append(cue)
        yield cue

    def _render(self, name: str | None = None, keep: bool = True) -> tuple[CameraInfo, np.ndarray]:
        name = name or self.config.camera
        scene = self.u.scene
        scene.update_render(update_sensors=True, update_human_render_cameras=False)
        sensor = scene.sensors[name]
        sensor.capture()
        obs = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=False)
        params = sensor.get_params()
        rgb = obs["rgb"][0].cpu().numpy().astype(np.uint8)
        camera = CameraInfo(
            name=name,
            width=int(rgb.shape[1]),
            height=int(rgb.shape[0]),
            K=params["intrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
            world_to_camera=params["extrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
        )
        if keep:
            self.last_rgb, self.last_camera = rgb, camera
        return camera, rgb

    def run_actions(self, actions: np.ndarray) -> Iterator[Cue]:
        """Execute sim actions [T, 11] (base x, y, yaw; 7 arm joints; gripper), one per control step, with
        the live updates: how a learned policy's action chunk runs (`occ4m.executor.pi05`)."""
        a = np.asarray(actions, dtype=np.float64).reshape(-1, N_BASE + N_ARM + 1)
        for row in a:
            self._base_cmd = row[:N_BASE].copy()
            self._arm_cmd = row[N_BASE : N_BASE + N_ARM].copy()
            self._gripper = float(row[-1])
            yield from self._act()

    def render(self, camera: str) -> tuple[CameraInfo, np.ndarray]:
        """The current image and calibration of one robot camera (not fed to perception)."""
        return self._render(camera, keep=False)

    def _hold(self, steps: int) -> Iterator[Cue]:
        for _ in range(steps):
            yield from self._act()

    def _follow(self, path: ArmPath) -> Iterator[Cue]:
        for q in path.position:
            self._arm_cmd = q.copy()
            yield from self._act()

    def _reach(self, pose_of: Callable[[FloatArray], FloatArray], track: bool = True) -> Iterator[Cue]:
        """Move the TCP to `pose_of(target point)`; with `track`, a re-grounded target that moved farther
        than `replan_tol_m` re-plans the rest of the way from where the arm is."""
        aim = self.target_point()
        path = self.arm.plan_to_pose(pose_of(aim))
        k = 0
        while k < len(path):
            self._arm_cmd = path.position[k].copy()
            k += 1
            yield from self._act()
            if track and self.binder is not None:
                now = self.target_point()
                if np.linalg.norm(now - aim) > self.config.replan_tol_m:
                    aim = now
                    path, k = self.arm.plan_to_pose(pose_of(aim)), 0
                    self.replans += 1
        yield from self._hold(self.config.settle_steps // 2)

    def _move_base(
        self, goal_xy: FloatArray, goal_of: Callable[[FloatArray], FloatArray] | None = None
    ) -> Iterator[Cue]:
        """Ramped straight-line base motion to `goal_xy` (heading kept). With `goal_of`, the goal is
        re-derived from the re-grounded target when it moved, and the ramp restarts from here."""
        cfg = self.config
        start = self.arm.qpos()[:2]
        traj = BaseTrajectory(tuple(start), tuple(goal_xy), cfg.base_speed, cfg.base_accel)
        aim = self.target_point() if self.binder is not None else None
        s = 0.0
        while s < traj.duration:
            s += self.dt
            self._base_cmd[:2] = traj.position(s)
            yield from self._act()
            if goal_of is not None and aim is not None:
                now = self.target_point()
                if np.linalg.norm(now - aim) > cfg.replan_tol_m:
                    aim = now
                    goal = goal_of(now)
                    traj = BaseTrajectory(
                        tuple(self._base_cmd[:2]), tuple(goal), cfg.base_speed, cfg.base_accel
                    )
                    s = 0.0
                    self.replans += 1
        yield from self._hold(cfg.settle_steps)

    def _ready(self) -> Iterator[Cue]:
        ready = np.asarray(self.config.ready_arm_qpos, dtype=np.float64)
        if np.abs(self.arm.qpos()[N_BASE : N_BASE + N_ARM] - ready).max() > 0.05:
            yield from self._follow(self.arm.interpolate(ready))

    def _grip(self, state: float) -> Iterator[Cue]:
        self._gripper = state
        yield from self._hold(self.config.gripper_steps)

    def _yaw(self) -> float:
        """Grasp yaw: fingers closing across the base's heading (the cubes are axis-aligned)."""
        return float(self._base_cmd[2])

    def _bring_in_reach(self) -> Iterator[Cue]:
        """Shift the base sideways when the target is beyond the arm's comfortable planar reach."""
        mount = self.arm.mount_pose()[:2]
        aim = self.target_point()[:2]
        d = aim - mount
        if np.hypot(*d) <= self.config.max_reach_m:
            return
        yaw = float(self._base_cmd[2])
        side = np.array([-math.sin(yaw), math.cos(yaw)])
        shift = float(d @ side)
        yield from self._move_base(self.arm.qpos()[:2] + side * shift)

    # -- skills (each returns whether it succeeded) -------------------------------------------------------

    def _pick(self) -> Generator[Cue, None, bool]:
        cfg = self.config
        if self._gripper != OPEN:
            yield from self._grip(OPEN)
        yield from self._bring_in_reach()
        yield from self._ready()
        yaw = self._yaw()
        yield from self._reach(lambda p: top_down_grasp(p + [0, 0, cfg.pregrasp_m], yaw))
        yield from self._reach(lambda p: top_down_grasp(p, yaw))
        yield from self._grip(CLOSED)
        here = self.target_point()
        lift = np.array([here[0], here[1], max(here[2], cfg.min_hold_z) + cfg.lift_m])
        yield from self._reach(lambda _: top_down_grasp(lift, yaw), track=False)
        return self.holding()

    def _place(self) -> Generator[Cue, None, bool]:
        cfg = self.config
        yield from self._bring_in_reach()
        yaw = self._yaw()

        def rest(p: FloatArray) -> FloatArray:
            return np.array([p[0], p[1], max(p[2], cfg.min_hold_z)])

        yield from self._reach(lambda p: top_down_grasp(rest(p) + [0, 0, cfg.lift_m], yaw))
        yield from self._reach(lambda p: top_down_grasp(rest(p) + [0, 0, cfg.place_clear_m], yaw))
        yield from self._grip(OPEN)
        up = rest(self.target_point()) + [0, 0, cfg.pregrasp_m]
        yield from self._reach(lambda _: top_down_grasp(up, yaw), track=False)
        return True

    def _drop(self) -> Generator[Cue, None, bool]:
        cfg = self.config
        yield from self._bring_in_reach()
        yaw = self._yaw()
        yield from self._reach(lambda p: top_down_grasp(p + [0, 0, max(cfg.drop_m, cfg.min_hold_z)], yaw))
        yield from self._grip(OPEN)
        yield from self._hold(cfg.settle_steps)
        return True

    def _reset(self) -> Generator[Cue, None, bool]:
        # the robot's own rest keyframe (ManiSkill `BaseAgent.keyframes`): arm tucked out of the view
        rest = np.asarray(self.env.unwrapped.agent.keyframes["rest"].qpos, dtype=np.float64)
        if self._gripper != OPEN:
            yield from self._grip(OPEN)
        yield from self._ready()
        yield from self._follow(self.arm.interpolate(rest[N_BASE : N_BASE + N_ARM]))
        yield from self._hold(self.config.settle_steps)
        return True

    def _navigate(self) -> Generator[Cue, None, bool]:
        yaw = float(self._base_cmd[2])
        c, s = math.cos(yaw), math.sin(yaw)
        forward, left = np.array([c, s]), np.array([-s, c])
        stand = np.asarray(self.config.standoff, dtype=np.float64)
        target = self.binder.step.target if self.binder is not None else None
        here = np.asarray(self._base_cmd[:2], dtype=np.float64)

        def goal_of(point: FloatArray) -> FloatArray:
            # the point `standoff` ahead of the base, sliding along the heading no farther forward than
            # `max_advance_m` (tables stand in front of the base: it moves beside them, not into them)
            d = np.asarray(point[:2], dtype=np.float64) - here
            ahead = min(float(d @ forward) - stand[0], self.config.max_advance_m)
            side = float(d @ left) - stand[1]
            return np.asarray(here + ahead * forward + side * left, dtype=np.float64)

        goal = goal_of(self.target_point())
        track = target is not None and target.track_id is not None
        yield from self._move_base(goal, goal_of=goal_of if track else None)
        return True


def _scalar(v: Any) -> Any:
    if hasattr(v, "cpu"):
        v = v.cpu().numpy()
    if isinstance(v, np.ndarray):
        return v.reshape(-1)[0].item() if v.size == 1 else v.tolist()
    return v


def world_point(step: PlanStep, snapshot: MemorySnapshot) -> FloatArray:
    """Where a plan step's target is in `snapshot` (re-exported for shells)."""
    assert step.target is not None
    return resolve(step.target, snapshot)
