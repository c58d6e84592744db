"""`occ4m serve sim --live`: the live robot of the loop (docs/DESIGN.md, "The acting loop").

    occ4m serve sim --live --task T --seed S [--lockstep] [--allow-perturb] [--cameras shoulder,wrist]
                    [--camera-hz HZ] [--max-seconds N] [--wait-for perception,memory] [--snapshot-timeout 60]

    publishes    occ4m/<robot>/camera/<camera>/frame   rgb8 payload + CameraFrame header: 10 Hz while
                                                        observing; acting at --camera-hz
                 occ4m/<robot>/robot/state              RobotState after every control step (acting)
                 occ4m/<robot>/sim/episode              EpisodeStatus on every phase change and once a second
    subscribes   occ4m/<robot>/robot/command            RobotCommand (validated; refusals counted)
                 occ4m/<robot>/memory/snapshot          lockstep: frame i+1 only once the snapshot of i arrived
                 occ4m/<robot>/executor/status          `done` / `failed` ends the episode (judged then)
    queryables   occ4m/<robot>/sim/evaluate             {"success": bool, ...} the task's criterion now
                 occ4m/<robot>/sim/perturb              only with --allow-perturb: move an object by name
                 occ4m/<robot>/sim/reset                {"task", "seed"}: the next episode, once this one is done
    liveliness   occ4m/<robot>/@alive/sim

One ManiSkill env of the task (`occ4m.sim.record.make_env`, observation mode "none": the cameras are
rendered only when a frame is due). After the tokens of `--wait-for` are alive:

- observing: the task's scripted frames (`set_frame(i)`, i < num_frames) go out with the calibration, time
  (i * DT) and frame index a recording of the seed holds; free-running at DT (10 Hz), lockstep frame i+1 only
  after the memory's snapshot with `frame >= i` (`--snapshot-timeout`: a clear error, exit status 1).
- acting: physics runs on from the end of the script (the state `restore_end_state` gives for the
  recording; services/sim/tests/test_live.py checks it). One control step (`control_dt`, 0.05 s) sends the
  action [base x, y, yaw, 7 arm joints, gripper] (`pd_joint_pos`, absolute targets) of the newest valid
  command; the cameras are rendered and published on the control step where the camera clock (`--camera-hz`:
  free-running 15 Hz by default, lockstep the recording rate 1 / DT = 10 Hz, as the in-process evaluation
  sees it; at most the control rate) ticks, the frame index going on from the observation phase, t the
  episode time (the robot's clock: DT per frame while observing, control_dt per step while acting). Free-running: a real-time loop at control_dt; no valid command
  for `HOLD_S` (0.25 s, robot clock) -> the watchdog holds: base target = the base where it is, arm and
  gripper at their last targets, `holding: true` (also before the first valid command). Lockstep: one step per
  valid command answering the state just published (the initial state, seq 0, goes out when acting starts).
- done: when `executor/status` reports `done` or `failed` the criterion is judged and `EpisodeStatus` says
  `done` with `success`; no more steps, the last state is re-published once a second and `sim/evaluate`
  answers until SIGINT/SIGTERM. `--max-seconds N` (counted from the first frame) ends the episode the same
  way when it has not ended by then, and then exits (status 0).
- next: a `sim/reset` query `{"task", "seed"}` on a done episode starts the next one in the same process: its
  env is built (about 2 s; ManiSkill's import and the renderer's first picture, the slow part of a start,
  are not paid again), the token is declared again and the phases run as above. Refused (an error reply, the
  done episode untouched) while an episode is under way or for a bad request.

Refused commands (never stepped with) are counted by reason in every RobotState's `rejected` field, in
EpisodeStatus's and `sim/evaluate`'s extra field `rejected` (beside `commands_accepted`), and logged at most once a second per reason: `malformed` (not JSON),
`invalid` (schema), `replayed` (seq not above the last accepted), `arm_length`, `joint_limits` (outside the
articulation's limits), `base_missing` (the base is mobile), `base_limits`, `unknown_state` (state_seq/state_t
not a state this robot published), `stale` (free-running: the state is older than 0.25 s of the robot's
clock; lockstep: not the state just published), `not_acting` (while observing), `done` (after the end).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import signal
import threading
import time
import uuid
from collections import Counter, OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from pydantic import ValidationError

from occ4m import transport
from occ4m.schemas import (
    EpisodePhase,
    EpisodeStatus,
    ExecutorStatus,
    MemorySnapshot,
    RobotCommand,
    RobotState,
)
from occ4m.sim.layout import DT
from occ4m.validation import RateLimitedLog, explain

log = logging.getLogger("occ4m.sim.live")
JSON = zenoh.Encoding.APPLICATION_JSON

#: no valid command for this long (robot clock) -> the watchdog holds; a state older than this is stale
HOLD_S = 0.25
STALE_S = 0.25
#: EpisodeStatus at least this often
STATUS_EVERY_S = 1.0
#: camera rate while acting, free-running (a robot's camera is not paced by the recording rate)
FREE_CAMERA_HZ = 15.0
REASONS = (
    "malformed",
    "invalid",
    "replayed",
    "arm_length",
    "joint_limits",
    "base_missing",
    "base_limits",
    "unknown_state",
    "stale",
    "not_acting",
    "done",
)
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
BASE_JOINTS = ["root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]


def json_safe(value: Any) -> Any:
    """Tensors, arrays and numpy scalars as plain JSON values (one sub-scene: a length-1 batch unwrapped)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "cpu"):
        value = value.cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.ndim >= 1 and value.shape[0] == 1:
            value = value[0]
        value = value.tolist()
        return json_safe(value) if isinstance(value, list) else _scalar(value)
    return _scalar(value)


def _scalar(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# -- validation --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Rejection:
    reason: str
    message: str


class CommandGate:
    """Validates RobotCommands against the robot's limits and the states it published; counts refusals.

    `published(seq, t)` records each RobotState sent; `check(raw, now)` returns the RobotCommand to execute
    or a Rejection (counted in `rejected`). Free-running, a command is stale when the state it answers is
    older than `stale_s` on the robot's clock (`now`); in lockstep when it is not the state just published.
    """

    def __init__(
        self,
        arm_limits: np.ndarray,
        base_limits: np.ndarray | None,
        *,
        lockstep: bool = False,
        stale_s: float = STALE_S,
        history: int = 512,
    ) -> None:
        self.arm_limits = np.asarray(arm_limits, dtype=np.float64)
        self.base_limits = None if base_limits is None else np.asarray(base_limits, dtype=np.float64)
        self.lockstep, self.stale_s, self.history = lockstep, stale_s, history
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.last_seq: int | None = None
        self._states: OrderedDict[int, float] = OrderedDict()

    def published(self, seq: int, t: float) -> None:
        self._states[seq] = t
        while len(self._states) > self.history:
            self._states.popitem(last=False)

    @property
    def last_state(self) -> int | None:
        return next(reversed(self._states)) if self._states else None

    def reject(self, reason: str, message: str) -> Rejection:
        self.rejected[reason] += 1
        return Rejection(reason, message)

    def check(self, raw: bytes, now: float) -> RobotCommand | Rejection:
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            return self.reject("malformed", f"not JSON: {exc}")
        if not isinstance(data, dict):
            return self.reject("malformed", f"not a JSON object but {type(data).__name__}")
        try:
            cmd = RobotCommand.model_validate(data)
        except ValidationError as exc:
            return self.reject("invalid", explain(exc, limit=5))
        if self.last_seq is not None and cmd.seq <= self.last_seq:
            return self.reject("replayed", f"seq {cmd.seq} does not increase (last accepted {self.last_seq})")
        n = len(self.arm_limits)
        if len(cmd.arm) != n:
            return self.reject("arm_length", f"arm has {len(cmd.arm)} joints, the robot {n}")
        arm = np.asarray(cmd.arm)
        out = np.flatnonzero((arm < self.arm_limits[:, 0]) | (arm > self.arm_limits[:, 1]))
        if out.size:
            j = int(out[0])
            lo, hi = self.arm_limits[j]
            return self.reject(
                "joint_limits", f"arm joint {j + 1} = {arm[j]:.4f} outside [{lo:.4f}, {hi:.4f}]"
            )
        if self.base_limits is not None:
            if cmd.base is None:
                return self.reject("base_missing", "the base is mobile: a command must give base [x, y, yaw]")
            base = np.asarray(cmd.base)
            bad = np.flatnonzero((base < self.base_limits[:, 0]) | (base > self.base_limits[:, 1]))
            if bad.size:
                return self.reject("base_limits", f"base {cmd.base} outside {self.base_limits.tolist()}")
        state_t = self._states.get(cmd.state_seq)
        if state_t is None or abs(state_t - cmd.state_t) > 1e-6:
            return self.reject(
                "unknown_state", f"state_seq {cmd.state_seq} / state_t {cmd.state_t} is no state published"
            )
        if self.lockstep:
            if cmd.state_seq != self.last_state:
                return self.reject(
                    "stale",
                    f"answers state {cmd.state_seq}, not the state just published ({self.last_state})",
                )
        elif now - state_t > self.stale_s + 1e-9:
            return self.reject(
                "stale",
                f"answers the state of t={state_t:.3f}, {now - state_t:.3f} s old (limit {self.stale_s})",
            )
        self.last_seq = cmd.seq
        self.accepted += 1
        return cmd


# -- the env side ------------------------------------------------------------------------------------------


class LiveEpisode:
    """One ManiSkill episode of a task: the scripted observation frames, then physics under joint targets.

    No transport here: `LiveRobot` drives it from one thread (ManiSkill is not thread-safe)."""

    def __init__(self, task: str, seed: int, cameras: Sequence[str] = ("shoulder",), lowpoly: bool = True):
        from occ4m.sim.record import make_env  # ManiSkill loads here
        from occ4m.sim.tasks import TASKS

        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
        self.task, self.seed = task, seed
        self.env = make_env(task, lowpoly, obs_mode="none")
        self.env.reset(seed=seed)
        self.u = self.env.unwrapped
        sensors = self.u.scene.sensors
        self.cameras = list(cameras)
        missing = [c for c in self.cameras if c not in sensors]
        if missing or not self.cameras:
            self.env.close()
            raise ValueError(f"no camera {missing or '(none given)'}; the robot has {sorted(sensors)}")
        meta = self.u.episode_meta()
        self.goal: str = meta["goal"]
        self.vocabulary = list(dict.fromkeys(o["label"] for o in meta["objects"]))
        self.objects = list(self.u.script.objects)
        self.num_frames = int(self.u.num_frames)
        self.control_dt = float(self.u.control_timestep)
        robot = self.u.agent.robot
        self.robot = robot
        names = [j.name for j in robot.get_active_joints()]
        limits = robot.get_qlimits()[0].cpu().numpy().astype(np.float64)
        self.base_index = [names.index(n) for n in BASE_JOINTS]
        self.arm_index = [names.index(n) for n in ARM_JOINTS]
        self.finger_index = [names.index(n) for n in FINGER_JOINTS]
        self.arm_limits = limits[self.arm_index]
        self.base_limits = limits[self.base_index]  # yaw is continuous: (-inf, inf)
        self._mount = next(link for link in robot.get_links() if link.get_name() == "panda_link0")
        # what the executor plans with beside the states (EpisodeStatus extras): the static scene's boxes
        # (pose [x, y, z, qw, qx, qy, qz], half size) and the rest keyframe (the reset skill's goal)
        self.collision_boxes = [[p.tolist(), h.tolist()] for p, h in self.u.collision_boxes()]
        self.rest_qpos = [float(x) for x in np.asarray(self.u.agent.keyframes["rest"].qpos).reshape(-1)]

    # observation phase
    def show(self, i: int) -> None:
        self.u.set_frame(i)

    def capture(self) -> dict[str, tuple[np.ndarray, dict[str, Any]]]:
        """RGB and calibration (CameraInfo fields, as a recording stores them) of every published camera."""
        from occ4m.sim.envs.render import read_camera

        scene = self.u.scene
        scene.update_render(update_sensors=True, update_human_render_cameras=False)
        out = {}
        for name in self.cameras:
            sensor = scene.sensors[name]
            sensor.capture()
            rgb, _ = read_camera(scene, sensor, False)
            params = sensor.get_params()
            out[name] = (
                rgb,
                {
                    "name": name,
                    "width": int(rgb.shape[1]),
                    "height": int(rgb.shape[0]),
                    "K": params["intrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
                    "world_to_camera": params["extrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
                },
            )
        return out

    # acting
    def start_acting(self) -> None:
        """Physics from the end of the script: the controller's targets are the joints where they are (as
        `restore_end_state` leaves them)."""
        self.u.frame_index = self.num_frames - 1
        self.u.agent.controller.reset()

    def qpos(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos()[0].cpu().numpy(), dtype=np.float64)

    def mount_pose(self) -> list[float]:
        return [float(x) for x in self._mount.pose.raw_pose[0].cpu().numpy()]

    def step(self, base: np.ndarray, arm: np.ndarray, gripper: float) -> None:
        action = np.concatenate([base, arm, [gripper]]).astype(np.float32)
        self.env.step(action)

    def evaluate(self) -> dict[str, Any]:
        out = json_safe(self.u.evaluate())
        out["success"] = bool(out.get("success"))
        return out

    def perturb(self, request: Any) -> dict[str, Any]:
        """Move an object's actor: `{"object", "position": [x, y, z]}` or `{"object", "delta": [dx, dy, dz]}`;
        ValueError names what is wrong."""
        import torch
        from mani_skill.utils.structs import Pose

        if not isinstance(request, dict):
            raise ValueError("a perturbation is a JSON object {object, position | delta}")
        name = request.get("object")
        if name not in self.u.actors:
            raise ValueError(f"unknown object {name!r}; objects: {sorted(self.u.actors)}")
        keys = [k for k in ("position", "delta") if k in request]
        if len(keys) != 1:
            raise ValueError("give exactly one of position [x, y, z] or delta [dx, dy, dz]")
        vec = request[keys[0]]
        if (
            not isinstance(vec, list)
            or len(vec) != 3
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in vec
            )
        ):
            raise ValueError(f"{keys[0]} must be 3 finite numbers, got {vec!r}")
        actor = self.u.actors[name]
        raw = actor.pose.raw_pose[0].cpu().numpy().astype(np.float64)
        target = np.asarray(vec, dtype=np.float64) + (raw[:3] if keys[0] == "delta" else 0.0)
        if np.abs(target).max() > 20.0:
            raise ValueError(f"position {target.tolist()} is outside the world (|coordinate| <= 20 m)")
        actor.set_pose(
            Pose.create_from_pq(
                p=torch.as_tensor(target, dtype=torch.float32)[None],
                q=torch.as_tensor(raw[3:], dtype=torch.float32)[None],
            )
        )
        actor.set_linear_velocity(torch.zeros((1, 3)))
        actor.set_angular_velocity(torch.zeros((1, 3)))
        return {"ok": True, "object": name, "position": [float(x) for x in target]}

    def close(self) -> None:
        self.env.close()


# -- the robot on the fabric -------------------------------------------------------------------------------


class SnapshotTimeout(RuntimeError):
    pass


class LiveRobot:
    """The live episode on Zenoh: one thread (`run`) owns the env; callbacks only queue what arrives."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: transport.Keys,
        sim: LiveEpisode,
        *,
        lockstep: bool = False,
        allow_perturb: bool = False,
        snapshot_timeout: float = 60.0,
        max_seconds: float | None = None,
        camera_hz: float | None = None,
    ) -> None:
        self.session, self.keys, self.sim = session, keys, sim
        self.lockstep, self.allow_perturb = lockstep, allow_perturb
        hz = camera_hz if camera_hz is not None else (1.0 / DT if lockstep else FREE_CAMERA_HZ)
        if not (math.isfinite(hz) and 0 < hz <= 1.0 / sim.control_dt + 1e-9):
            raise ValueError(
                f"camera_hz must be in (0, {1.0 / sim.control_dt:g}] (the control rate), got {camera_hz}"
            )
        self.camera_hz = hz
        self.frames_acting = 0  # frames published while acting
        self.snapshot_timeout, self.max_seconds = snapshot_timeout, max_seconds
        self.stop = threading.Event()
        self.error: str | None = None
        self.gate = CommandGate(sim.arm_limits, sim.base_limits, lockstep=lockstep)
        self.warn = RateLimitedLog(log)
        self.phase: EpisodePhase = "observing"
        #: this episode among every one of this robot (an executor restarted mid-plan resumes only its own)
        self.episode_id = uuid.uuid4().hex[:12]
        self.t = 0.0
        self.frame: int | None = None
        self.seq = -1
        self.success: bool | None = None
        self.steps = 0
        self.overruns = 0
        self.holding = True
        self.gripper = 1.0
        self.base_target = np.zeros(3)
        self.arm_target = np.zeros(len(sim.arm_index))
        self.last_valid_t = 0.0
        self._first_frame_at = time.monotonic()
        self.observe_hz = float("nan")
        self.last_command_seq: int | None = None
        self.executor_state: str | None = None
        self.bad_inputs: Counter[str] = Counter()
        self._wake = threading.Event()
        self._commands: queue.Queue[bytes] = queue.Queue()
        self._queries: queue.Queue[tuple[str, zenoh.Query]] = queue.Queue()
        self._snapshot_frames: set[int] = set()  # frames whose snapshot arrived (observing)
        self._step_s: list[float] = []  # wall time of each control step (with its frames and state)
        self._snapshot_lock = threading.Lock()
        self._end_requested: str | None = None
        self._status_due = 0.0
        self._started = time.monotonic()
        self._last_state: bytes | None = None
        self._state_sent = 0.0
        self._frame_pubs = {
            c: transport.reliable_publisher(session, keys.camera_frame(c)) for c in sim.cameras
        }
        self._state_pub = transport.reliable_publisher(session, keys.robot_state)
        self._episode_pub = transport.reliable_publisher(session, keys.episode)
        self._subs = [
            session.declare_subscriber(keys.robot_command, self._on_command),
            session.declare_subscriber(keys.snapshot, self._on_snapshot),
            session.declare_subscriber(keys.executor_status, self._on_executor_status),
        ]
        self._queryables = [session.declare_queryable(keys.evaluate, lambda q: self._on_query("evaluate", q))]
        if allow_perturb:
            self._queryables.append(
                session.declare_queryable(keys.perturb, lambda q: self._on_query("perturb", q))
            )
        self._queryables.append(session.declare_queryable(keys.reset, lambda q: self._on_query("reset", q)))
        self._token: zenoh.LivelinessToken | None = None
        #: (task, seed) of the episode a `sim/reset` asked for; `run()` returns once it is set
        self.next_episode: tuple[str, int] | None = None

    # callbacks (Zenoh threads): queue and wake the loop, never touch the env
    def _on_command(self, sample: zenoh.Sample) -> None:
        self._commands.put(sample.payload.to_bytes())
        self._wake.set()

    def _on_query(self, kind: str, query: zenoh.Query) -> None:
        self._queries.put((kind, query))
        self._wake.set()

    def _on_snapshot(self, sample: zenoh.Sample) -> None:
        try:
            frame = MemorySnapshot.model_validate_json(sample.payload.to_bytes()).frame
        except ValidationError as exc:
            self.bad_inputs["snapshot"] += 1
            self.warn.warning("snapshot", "memory snapshot refused: %s", explain(exc, limit=3))
            return
        if frame is not None:
            with self._snapshot_lock:
                self._snapshot_frames.add(frame)
            self._wake.set()

    def _on_executor_status(self, sample: zenoh.Sample) -> None:
        try:
            status = ExecutorStatus.model_validate_json(sample.payload.to_bytes())
        except ValidationError as exc:
            self.bad_inputs["executor_status"] += 1
            self.warn.warning("executor_status", "executor status refused: %s", explain(exc, limit=3))
            return
        self.executor_state = status.state
        if status.state in ("done", "failed") and self._end_requested is None:
            self._end_requested = f"executor {status.state}" + (f": {status.reason}" if status.reason else "")
            self._wake.set()

    def declare_alive(self) -> None:
        self._token = transport.declare_alive(self.session, self.keys, "sim")

    # what goes out
    def status(self) -> dict[str, Any]:
        msg = EpisodeStatus(
            task=self.sim.task,
            seed=self.sim.seed,
            goal=self.sim.goal,
            phase=self.phase,
            t=self.t,
            success=self.success,
        ).model_dump(mode="json")
        msg.update(
            episode_id=self.episode_id,
            frame=self.frame,
            frames=self.sim.num_frames,
            vocabulary=self.sim.vocabulary,
            objects=self.sim.objects,
            lockstep=self.lockstep,
            control_dt=self.sim.control_dt,
            camera_hz=self.camera_hz,
            collision_boxes=self.sim.collision_boxes,
            rest_qpos=self.sim.rest_qpos,
            steps=self.steps,
            overruns=self.overruns,
            timing=self.timing(),
            commands_accepted=self.gate.accepted,
            rejected=dict(self.gate.rejected),
            bad_inputs=dict(self.bad_inputs),
        )
        return msg

    def publish_status(self) -> None:
        self._episode_pub.put(json.dumps(self.status(), separators=(",", ":")), encoding=JSON)
        self._status_due = time.monotonic() + STATUS_EVERY_S

    def set_phase(self, phase: EpisodePhase) -> None:
        self.phase = phase
        log.info("phase %s at t=%.2f (frame %s)", phase, self.t, self.frame)
        self.publish_status()

    def publish_frames(self, frame: int) -> None:
        for camera, (rgb, info) in self.sim.capture().items():
            payload, attachment = transport.encode_frame(rgb, info, self.t, frame)
            self._frame_pubs[camera].put(payload, attachment=attachment)
        self.frame = frame

    def publish_state(self) -> None:
        q = self.sim.qpos()
        self.seq += 1
        state = RobotState(
            seq=self.seq,
            t=self.t,
            arm=q[self.sim.arm_index].tolist(),
            fingers=q[self.sim.finger_index].tolist(),
            gripper=self.gripper,
            base=[float(x) for x in q[self.sim.base_index]],
            mount_pose=self.sim.mount_pose(),
            control_dt=self.sim.control_dt,
            last_command_seq=self.last_command_seq,
            holding=self.holding,
            frame=self.frame,
            rejected=dict(self.gate.rejected),
        )
        self._last_state = state.model_dump_json().encode()
        self.gate.published(self.seq, self.t)
        self._state_pub.put(self._last_state, encoding=JSON)
        self._state_sent = time.monotonic()

    # the loop's chores between steps
    def service(self) -> None:
        """Answer the queued queries, publish the status when due, end the episode when asked."""
        while True:
            try:
                kind, query = self._queries.get_nowait()
            except queue.Empty:
                break
            try:
                self.answer(kind, query)
            except Exception:  # a bug must not stop the robot
                log.exception("failed to answer a %s query", kind)
            finally:
                query.drop()
        late = self.max_seconds is not None and time.monotonic() - self._started > self.max_seconds
        if late and self._end_requested is None:
            self._end_requested = f"--max-seconds {self.max_seconds:g} passed"
        if time.monotonic() >= self._status_due:
            self.publish_status()

    def answer(self, kind: str, query: zenoh.Query) -> None:
        if kind == "reset":
            self.answer_reset(query)
            return
        key = self.keys.evaluate if kind == "evaluate" else self.keys.perturb
        if kind == "evaluate":
            body = {
                **self.sim.evaluate(),
                "phase": self.phase,
                "t": self.t,
                "frame": self.frame,
                "state_seq": self.seq if self.seq >= 0 else None,
                "holding": self.holding,
                "commands_accepted": self.gate.accepted,
                "rejected": dict(self.gate.rejected),
            }
            query.reply(key, json.dumps(body), encoding=JSON)
            return
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            try:
                request = json.loads(raw)
            except (ValueError, UnicodeDecodeError) as exc:
                raise ValueError(f"the perturbation is not JSON: {exc}") from None
            if self.phase == "observing":
                raise ValueError("the observation phase is scripted: perturb while acting")
            reply = self.sim.perturb(request)
        except ValueError as exc:
            self.bad_inputs["perturb"] += 1
            query.reply_err(json.dumps({"error": str(exc)}), encoding=JSON)
            return
        log.info("perturbed %s to %s", reply["object"], reply["position"])
        query.reply(key, json.dumps(reply), encoding=JSON)

    def answer_reset(self, query: zenoh.Query) -> None:
        raw = query.payload.to_bytes() if query.payload is not None else b""
        try:
            task, seed = parse_reset(raw)
            if self.phase != "done":
                raise ValueError(
                    f"episode {self.sim.task}_{self.sim.seed} is {self.phase}: reset once it is done"
                )
            if self.next_episode is not None:
                raise ValueError(
                    f"a reset to {self.next_episode[0]}_{self.next_episode[1]} is already under way"
                )
        except ValueError as exc:
            self.bad_inputs["reset"] += 1
            self.warn.warning("reset", "reset refused: %s", exc)
            query.reply_err(json.dumps({"error": str(exc)}), encoding=JSON)
            return
        self.next_episode = (task, seed)
        log.info("reset: the next episode is %s_%d", task, seed)
        query.reply(self.keys.reset, json.dumps({"ok": True, "task": task, "seed": seed}), encoding=JSON)

    def wait(self, seconds: float) -> None:
        """Serve the chores for up to `seconds`, returning early when something arrives."""
        deadline = time.monotonic() + seconds
        while not self.stop.is_set():
            self.service()
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self._wake.wait(min(left, 0.1))
            if self._wake.is_set():
                self._wake.clear()
                return

    def refuse_all(self, reason: str, why: str) -> None:
        while True:
            try:
                self._commands.get_nowait()
            except queue.Empty:
                return
            self.gate.reject(reason, why)
            self.warn.warning(reason, "command refused (%s): %s", reason, why)

    def take_commands(self) -> RobotCommand | None:
        """Validate every queued command in arrival order; the newest valid one (free-running) or the first
        that answers the current state (lockstep: the rest wait for the next state)."""
        newest = None
        while True:
            try:
                raw = self._commands.get_nowait()
            except queue.Empty:
                return newest
            got = self.gate.check(raw, self.t)
            if isinstance(got, Rejection):
                self.warn.warning(got.reason, "command refused (%s): %s", got.reason, got.message)
                continue
            newest = got
            if self.lockstep:
                return newest

    # phases
    def observe(self) -> None:
        """The scripted frames: free-running one every DT (no burst after a late frame), lockstep each after
        the memory's snapshot of the one before."""
        self._started = time.monotonic()  # --max-seconds counts from here
        self.set_phase("observing")
        next_at = time.monotonic()
        for i in range(self.sim.num_frames):
            if self.stop.is_set():
                return
            if not self.lockstep:
                while not self.stop.is_set() and (left := next_at - time.monotonic()) > 0:
                    self.wait(left)
                if time.monotonic() - next_at > DT:
                    self.overruns += 1
                    next_at = time.monotonic()
                next_at += DT
            self.t = i * DT
            with self._snapshot_lock:  # only a snapshot that answers this frame counts
                self._snapshot_frames.discard(i)
            self.sim.show(i)
            self.publish_frames(i)
            if i == 0:
                self._first_frame_at = time.monotonic()
            self.refuse_all("not_acting", "the robot is still observing")
            if self.lockstep:
                deadline = time.monotonic() + self.snapshot_timeout
                while not self.stop.is_set():
                    with self._snapshot_lock:
                        if i in self._snapshot_frames:
                            break
                    if time.monotonic() > deadline:
                        raise SnapshotTimeout(
                            f"lockstep: no memory snapshot of frame {i} on {self.keys.snapshot} within "
                            f"{self.snapshot_timeout:g} s (is the memory service fed by perception?)"
                        )
                    self.wait(0.1)
        took = time.monotonic() - self._first_frame_at
        self.observe_hz = (self.sim.num_frames - 1) / took if took > 0 else float("nan")
        log.info("observation phase: %d frames at %.2f Hz", self.sim.num_frames, self.observe_hz)

    def act(self) -> None:
        sim = self.sim
        sim.start_acting()
        q = sim.qpos()
        self.base_target = q[sim.base_index].copy()
        self.arm_target = q[sim.arm_index].copy()
        self.gripper = 1.0 if q[sim.finger_index].mean() > 0.02 else -1.0
        self.last_valid_t = self.t
        self.set_phase("acting")
        self.publish_state()
        next_at = time.monotonic()
        while not self.stop.is_set() and self._end_requested is None:
            if self.lockstep:
                cmd = self.take_commands()
                if cmd is None:
                    self.wait(0.5)
                    if self._last_state is not None and time.monotonic() - self._state_sent >= 1.0:
                        # the same state again (same seq and t), for an executor that joins late
                        self._state_pub.put(self._last_state, encoding=JSON)
                        self._state_sent = time.monotonic()
                    continue
            else:
                next_at += sim.control_dt
                while not self.stop.is_set() and (left := next_at - time.monotonic()) > 0:
                    self.wait(left)
                if time.monotonic() - next_at > sim.control_dt:  # fell behind: no burst to catch up
                    self.overruns += 1
                    next_at = time.monotonic()
                self.service()
                cmd = self.take_commands()
            if cmd is not None:
                self.base_target = np.asarray(cmd.base, dtype=np.float64)
                self.arm_target = np.asarray(cmd.arm, dtype=np.float64)
                self.gripper = float(cmd.gripper)
                self.last_command_seq = cmd.seq
                self.last_valid_t = self.t
                if self.holding:
                    log.info("command %d: moving", cmd.seq)
                self.holding = False
            elif not self.lockstep and not self.holding and self.t - self.last_valid_t >= HOLD_S - 1e-9:
                self.holding = True
                self.base_target = sim.qpos()[sim.base_index].copy()
                log.warning("watchdog: no valid command for %.2f s, holding", self.t - self.last_valid_t)
            self.step()

    def step(self) -> None:
        started = time.perf_counter()
        self.sim.step(self.base_target, self.arm_target, self.gripper)
        self.steps += 1
        self.t = (self.sim.num_frames - 1) * DT + self.steps * self.sim.control_dt
        if self.frame_due(self.steps):
            self.frames_acting += 1
            self.publish_frames(self.sim.num_frames - 1 + self.frames_acting)
        self.publish_state()
        self._step_s.append(time.perf_counter() - started)
        if len(self._step_s) > 1000:
            del self._step_s[:500]

    def frame_due(self, step: int) -> bool:
        """The camera clock ticks on control step `step` (1, 2, ...): frame k is due on the first step at or
        after k / camera_hz."""
        ticks = step * self.sim.control_dt * self.camera_hz
        before = (step - 1) * self.sim.control_dt * self.camera_hz
        return math.floor(ticks + 1e-6) > math.floor(before + 1e-6)

    def timing(self) -> dict[str, float | None]:
        """Wall time of the recent control steps (with the frames and state they publish), milliseconds;
        the observation phase's frame rate."""
        steps = np.asarray(self._step_s[-200:]) * 1e3
        numbers = self.steps - len(steps) + 1 + np.arange(len(steps))
        due = np.array([self.frame_due(int(n)) for n in numbers], dtype=bool)
        frames, plain = steps[due], steps[~due]
        return {
            "step_ms_median": float(np.median(plain)) if plain.size else None,
            "frame_step_ms_median": float(np.median(frames)) if frames.size else None,
            "step_ms_max": float(steps.max()) if steps.size else None,
            "observe_hz": None if math.isnan(self.observe_hz) else round(self.observe_hz, 3),
        }

    def finish(self) -> None:
        reason = self._end_requested or "stopped"
        self.success = bool(self.sim.evaluate()["success"])
        self.holding = True
        log.info("episode %s_%d done (%s): success %s", self.sim.task, self.sim.seed, reason, self.success)
        self.set_phase("done")

    def run(self, wait_for: Sequence[str] = (), wait_timeout: float = 120.0) -> None:
        """The episode, start to end; then serve evaluate/status until stopped (with --max-seconds: exit)."""
        try:
            self.sim.capture()  # the renderer's first picture is slow (shaders): not inside the phase's clock
            if wait_for:
                with transport.AliveWatcher(self.session, self.keys) as watcher:
                    if not watcher.wait(wait_for, wait_timeout):
                        self.error = f"gave up waiting for {list(wait_for)} (alive: {sorted(watcher.alive)})"
                        return
            self.observe()
            if self.stop.is_set():
                return
            self.act()
            if self.stop.is_set():
                return
            self.finish()
            while not self.stop.is_set() and self.next_episode is None:
                self.refuse_all("done", "the episode is over")
                if (
                    self.max_seconds is not None
                    and self._end_requested
                    and "max-seconds" in self._end_requested
                ):
                    return
                self.wait(STATUS_EVERY_S)
                if self._last_state is not None and not self.stop.is_set():
                    self._state_pub.put(self._last_state, encoding=JSON)
        except SnapshotTimeout as exc:
            self.error = str(exc)
        except Exception as exc:  # logged with its trace; the process exits 1
            log.exception("the live episode failed")
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            if self.error:
                log.error("%s", self.error)
            self.stop.set()

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for queryable in self._queryables:
            queryable.undeclare()
        if self._token is not None:
            self._token.undeclare()
        for publisher in [*self._frame_pubs.values(), self._state_pub, self._episode_pub]:
            publisher.undeclare()


def parse_reset(raw: bytes) -> tuple[str, int]:
    """The (task, seed) of a `sim/reset` request `{"task": "T4", "seed": 3}`; ValueError naming what is wrong."""
    from occ4m.sim.tasks import TASKS  # with the env, in the robot's process

    try:
        request = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"the reset request is not JSON: {exc}") from None
    if not isinstance(request, dict):
        raise ValueError(
            f"the reset request must be an object {{'task', 'seed'}}, got {type(request).__name__}"
        )
    extra = sorted(set(request) - {"task", "seed"})
    if extra:
        raise ValueError(f"the reset request has unknown fields {extra} (it takes task and seed)")
    task, seed = request.get("task"), request.get("seed")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return task, seed


def add_arguments(parser: argparse.ArgumentParser) -> None:
    live = parser.add_argument_group("live robot (--live)")
    live.add_argument(
        "--live", action="store_true", help="run the task live: observation phase, then commands"
    )
    live.add_argument(
        "--lockstep", action="store_true", help="one control step per command; frames paced by memory"
    )
    live.add_argument("--allow-perturb", action="store_true", help="declare the sim/perturb queryable")
    live.add_argument(
        "--camera-hz",
        type=float,
        default=None,
        help=f"camera rate while acting, at most the control rate "
        f"(default: {FREE_CAMERA_HZ:g} free-running, {1 / DT:g} with --lockstep)",
    )
    live.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="end the episode and exit this long after its first frame",
    )
    live.add_argument(
        "--snapshot-timeout",
        type=float,
        default=60.0,
        help="lockstep: seconds to wait for a frame's snapshot",
    )
    live.add_argument("--stock", action="store_true", help="stock Panda visuals instead of low-poly (slow)")


def main(args: argparse.Namespace) -> int:
    """`occ4m serve sim --live ...` (the flags of `occ4m.sim.service.parse_args`)."""
    if args.task is None:
        transport.configure_logging()
        log.error("--live needs --task (and --seed)")
        return 2
    if args.camera_hz is not None and not (math.isfinite(args.camera_hz) and args.camera_hz > 0):
        transport.configure_logging()
        log.error("--camera-hz must be a positive rate in Hz, got %s", args.camera_hz)
        return 2
    cameras = [c for c in args.cameras.split(",") if c]
    started = transport.start(args, log, lambda a: LiveEpisode(a.task, a.seed, cameras, lowpoly=not a.stock))
    if isinstance(started, int):
        return started
    first, cfg, session = started
    waiting = [s for s in args.wait_for.split(",") if s]
    sim: LiveEpisode | None = first
    robot: LiveRobot | None = None
    ending = threading.Event()  # SIGINT/SIGTERM: this episode ends and no next one starts

    def on_signal(_signum: int, _frame: object) -> None:
        ending.set()
        if robot is not None:
            robot.stop.set()

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, on_signal)
    try:
        while sim is not None and not ending.is_set():
            try:
                robot = LiveRobot(
                    session,
                    cfg.keys(),
                    sim,
                    lockstep=args.lockstep,
                    allow_perturb=args.allow_perturb,
                    snapshot_timeout=args.snapshot_timeout,
                    max_seconds=args.max_seconds,
                    camera_hz=args.camera_hz,
                )
            except ValueError as exc:
                log.error("--camera-hz: %s", exc)
                return 2
            robot.declare_alive()
            worker = threading.Thread(
                target=robot.run, args=(waiting, args.wait_timeout), name="occ4m-sim-live"
            )
            worker.start()
            try:
                while not robot.stop.wait(0.5):
                    pass
            finally:
                robot.stop.set()
                worker.join(timeout=30)
                robot.close()
            if robot.error or robot.next_episode is None:
                return 1 if robot.error else 0
            task, seed = robot.next_episode  # sim/reset: the next episode in this process
            sim.close()
            sim = None
            try:
                sim = LiveEpisode(task, seed, cameras, lowpoly=not args.stock)
            except (ValueError, OSError) as exc:
                log.error("reset to %s_%d: %s", task, seed, exc)
                return 1
        return 0
    finally:
        session.close()
        if sim is not None:
            sim.close()
