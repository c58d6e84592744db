"""The closed perception loop under every skill (paper Section 2.3, Appendix A).

One control step sends the current base, arm and gripper commands to the robot (`occ4m.executor.robot.
Robot`: the env in this process, or the live robot over Zenoh); whenever a new camera frame is there
(`occ4m.executor.eyes.Eyes`: rendered, perceived and folded in here every `frame_every` steps, or the
memory service's snapshot of the robot's frame) the active plan step's cue is re-grounded (at 0.8 s chunk
boundaries, `CueBinder`) and reprojected into the new view. Every new view also goes into the executor's
`ObjectLedger` (`occ4m.executor.objects`): the tracks detected in it whose line of sight clears the arm;
targets resolve through it, and the objects other than the target are the arm planner's obstacles
(`avoid`, before every arm plan). The skills (`occ4m.executor.skills`) only change the commands and step
the loop; the cues it produces are what `Execution.run()` yields.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from occ4m.executor.binding import CueBinder
from occ4m.executor.config import ExecutorConfig
from occ4m.executor.eyes import Eyes
from occ4m.executor.motion import CLOSED, N_ARM, N_BASE, OPEN, ArmPlanner, FloatArray
from occ4m.executor.objects import ObjectLedger, camera_centre
from occ4m.executor.render import draw_ring
from occ4m.executor.robot import Robot
from occ4m.geometry import Calibration
from occ4m.schemas import CameraInfo, Cue, MemorySnapshot


@dataclass
class StepNotes:
    """What a skill reports of its own work, into the step's result: each retry with its cause, the checks
    it made (`checks`: name -> outcome), and the failure's cause where it failed."""

    retries: list[dict[str, Any]] = field(default_factory=list)
    checks: dict[str, Any] = field(default_factory=dict)
    cause: str | None = None


class SkillFailure(RuntimeError):
    """A skill found it cannot do its job (`cause`: grasp, carry, place, ...): the step fails with it."""

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause


class LiveLoop:
    """The robot under closed-loop control: commands, time, live frames, the memory and the active cue.

    `base_cmd` (x, y, yaw), `arm_cmd` (7 joints) and `gripper_cmd` (+1 open, -1 closed) are held between
    control steps; `act()` sends them once. The loop's clock is the robot's. `on_step(loop)` is called with
    the loop (the executor) after every control step (tests use it to perturb the scene).
    """

    def __init__(
        self,
        robot: Robot,
        eyes: Eyes,
        config: ExecutorConfig,
        on_step: Callable[[Any], None] | None = None,
    ) -> None:
        self.robot = robot
        self.eyes = eyes
        self.config = config
        self.on_step = on_step
        self.arm = ArmPlanner(robot, config.joint_vel_limit, config.joint_acc_limit)
        self.dt = float(robot.dt)
        self.t: float = robot.t
        self.frame = -1  # the newest frame looked at (-1: none yet)
        self.control_steps = 0
        q = self.arm.qpos()
        self.base_cmd = q[:N_BASE].copy()
        self.arm_cmd = q[N_BASE : N_BASE + N_ARM].copy()
        self.gripper_cmd = OPEN if q[N_BASE + N_ARM] > 0.02 else CLOSED
        self.binder: CueBinder | None = None  # the active plan step's cue, None for a step without target
        self.cues: list[Cue] = []
        self.frames = 0
        self.last_rgb: np.ndarray | None = None
        self._snapshot: MemorySnapshot | None = None
        self.last_camera: CameraInfo | None = None
        self.ledger = ObjectLedger(config)
        self._started = False
        self.notes = StepNotes()

    def act(self) -> Iterator[Cue]:
        """One control step with the current commands, then the live updates when a frame is there."""
        self.robot.step(self.base_cmd, self.arm_cmd, self.gripper_cmd)
        self.control_steps += 1
        self.t = self.robot.t
        if self.on_step is not None:
            self.on_step(self)
        if self.eyes.due(self.control_steps):
            yield from self.observe()

    def observe(self, force: bool = False) -> Iterator[Cue]:
        """Take the current view (the memory folds it in), and re-ground / reproject the cue (`force`: read
        the memory now, as at the start of a step)."""
        look = self.eyes.look(self.t)
        self.frame = look.frame
        self.last_camera = look.camera
        self.frames += int(look.new)
        if look.rgb is not None:
            self.last_rgb = look.rgb
        if look.folded:
            self._snapshot = None
            self._see(look.camera)
        if self.binder is None:
            return
        if self._snapshot is None or self.binder.due(self.t) or force:
            self._snapshot = self.eyes.snapshot()
        cue = self.binder.cue(
            self.t, self.frame, self._snapshot, Calibration.from_camera(look.camera), look.camera.name
        )
        self.cues.append(cue)
        yield cue

    def _see(self, camera: CameraInfo) -> None:
        """The newest memory into the ledger: its first snapshot as it is (the scene observed before the
        arm moved), then the clean sightings of each new view."""
        snapshot = self.eyes.snapshot()
        if not self._started:
            self.ledger.start(snapshot)
            self._started = True
            return
        points = self.arm.link_points()
        self.ledger.update(snapshot, camera_centre(camera), points, points[5])

    def tcp(self) -> FloatArray:
        """The TCP's world position now."""
        return self.arm.link_points(("panda_hand_tcp",))[0]

    def fingers(self) -> float:
        """The finger joint now (m, each finger; ~0 closed on nothing)."""
        return float(self.arm.qpos()[N_BASE + N_ARM])

    def avoid(self, exclude: Iterable[tuple[FloatArray, float]] = ()) -> None:
        """The memory's objects as the arm planner's obstacles now, but none within `exclude` ((point,
        planar radius) pairs: the target, where the fingers are about to touch)."""
        if not self.config.avoid_objects:
            return
        self.arm.set_objects(self.ledger.obstacles(self.eyes.snapshot(), exclude))

    def run_actions(self, actions: np.ndarray) -> Iterator[Cue]:
        """Execute sim actions [T, 11] (base x, y, yaw; 7 arm joints; gripper), one per control step, with
        the live updates: how a learned policy's action chunk runs (`occ4m.executor.pi05`)."""
        a = np.asarray(actions, dtype=np.float64).reshape(-1, N_BASE + N_ARM + 1)
        for row in a:
            self.base_cmd = row[:N_BASE].copy()
            self.arm_cmd = row[N_BASE : N_BASE + N_ARM].copy()
            self.gripper_cmd = float(row[-1])
            yield from self.act()

    def render(self, camera: str) -> tuple[CameraInfo, np.ndarray]:
        """The current image and calibration of one robot camera (not fed to perception)."""
        return self.eyes.render(camera)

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

    def target_track(self) -> str | None:
        """The ledger's object the target stands for (the plan's track: `ObjectLedger`), None for a fixed
        place."""
        assert self.binder is not None and self.binder.step.target is not None
        return self.ledger.where(self.binder.step.target, self.eyes.snapshot())[1]

    def target_label(self) -> str | None:
        """The label of the track the target follows now (None for a fixed place or an unknown track)."""
        track = self.target_track()
        obj = self.eyes.snapshot().by_id().get(track) if track is not None else None
        return None if obj is None else obj.label
