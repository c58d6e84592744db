"""The observation side of the live loop: where the current view and the live memory come from.

- `LocalEyes(env, memory, perception)`: in this process, every `frame_every` control steps the camera is
  rendered from the env, perceived and folded into the local memory (the in-process evaluation);
- `occ4m.executor.remote.RemoteEyes`: over Zenoh, the newest `MemorySnapshot` on `memory/snapshot` (the
  memory service, fed by the perception service, fed by the robot's camera) and the calibration from the
  newest camera frame's header.

The loop (`occ4m.executor.loop.LiveLoop`) asks `due(control_steps)` after every control step, `look(t)` for
the new view, and `snapshot()` for the memory at chunk boundaries (`CueBinder`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from occ4m.executor.protocols import FramePerception, LiveMemory, RobotEnv
from occ4m.schemas import CameraInfo, MemorySnapshot


@dataclass(frozen=True)
class Look:
    """One view of the robot's camera: its calibration, frame index and image (None where not decoded).
    `folded`: the memory may have changed since the last look (re-read it); `new`: a frame not seen before."""

    camera: CameraInfo
    frame: int
    rgb: np.ndarray | None
    folded: bool = True
    new: bool = True


class Eyes(Protocol):
    """What the live loop sees and remembers."""

    def due(self, control_steps: int) -> bool:
        """A new camera frame is there (or due) after this many control steps."""
        ...

    def look(self, t: float) -> Look:
        """The current view at time t (the in-process eyes render, perceive and fold it in now)."""
        ...

    def snapshot(self) -> MemorySnapshot:
        """The live memory now."""
        ...

    def render(self, camera: str) -> tuple[CameraInfo, np.ndarray]:
        """The newest image and calibration of another robot camera (not fed to the memory)."""
        ...


class LocalEyes:
    """Render, perceive and fold into the memory in this process (`perception` None: the memory stays as
    it is). The frame index goes on from the memory's newest frame."""

    def __init__(
        self,
        env: RobotEnv,
        memory: LiveMemory,
        perception: FramePerception | None,
        camera: str = "shoulder",
        frame_every: int = 2,
    ) -> None:
        self.u = env.unwrapped
        self.memory, self.perception = memory, perception
        self.camera, self.frame_every = camera, frame_every
        last_frame = memory.snapshot().frame if memory.t is not None else None
        self.frame = 0 if last_frame is None else int(last_frame) + 1

    def due(self, control_steps: int) -> bool:
        return control_steps % self.frame_every == 0

    def look(self, t: float) -> Look:
        camera, rgb = self.render(self.camera)
        self.frame += 1
        if self.perception is not None:
            self.memory.step(self.perception.perceive_frame(rgb, camera, t=t, frame=self.frame))
        return Look(camera, self.frame, rgb, folded=self.perception is not None)

    def snapshot(self) -> MemorySnapshot:
        return self.memory.snapshot()

    def render(self, camera: str) -> tuple[CameraInfo, np.ndarray]:
        scene = self.u.scene
        scene.update_render(update_sensors=True, update_human_render_cameras=False)
        sensor = scene.sensors[camera]
        sensor.capture()
        obs = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=False)
        params = sensor.get_params()
        rgb = obs["rgb"][0].cpu().numpy().astype(np.uint8)
        info = CameraInfo(
            name=camera,
            width=int(rgb.shape[1]),
            height=int(rgb.shape[0]),
            K=params["intrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
            world_to_camera=params["extrinsic_cv"][0].cpu().numpy().astype(np.float64).tolist(),
        )
        return info, rgb
