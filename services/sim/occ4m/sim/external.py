"""Any ManiSkill3 env this project did not write, seen as OCC4M sees a scene: camera frames with their
calibration, the scene's kinds of objects, the instruction (docs/mikasa.md).

`ExternalEnv` wraps a registered env built with observation mode "rgb" (its own cameras, at their own
resolution): every `reset` and `step` gives `Frame`s, one per camera, with the calibration from the env's
own sensor parameters (`intrinsic_cv`, `extrinsic_cv`: OpenCV convention, as `CameraInfo`). The history is
built live: the frames are those the env renders as it steps, whatever the policy does.

`scene_objects` lists the scene's primitive actors (boxes, cylinders, spheres; not the table, ground or robot
meshes) with their render colour and size: the kinds of things in the scene, from which a caller makes a
detector vocabulary and support-plane heights. Positions are not part of it. The env's state is read only by
`state`, for scoring.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from occ4m.schemas import CameraInfo

#: nouns an actor's name may carry, taken as what the object is called
NAMED_NOUNS = ("button", "target", "region", "bin", "cover", "cup", "bowl", "plate", "marker", "sign")


@dataclass(frozen=True)
class Frame:
    """One camera image of one env step with the camera's calibration at that instant."""

    camera: CameraInfo
    rgb: np.ndarray  # HxWx3 uint8
    step: int


@dataclass(frozen=True)
class SceneObject:
    """A primitive actor of the scene: its name, render colour (linear RGB in [0, 1], as ManiSkill's
    materials), shape, and the height of its centre above its base when resting (metres)."""

    name: str
    rgb: tuple[float, float, float]
    shape: str  # "box" | "cylinder" | "sphere"
    half_size: tuple[float, float, float]
    centre_height: float

    @property
    def noun(self) -> str:
        """What a person calls it: a noun its name carries ("center_button_cap": button), else by its shape: a
        box with equal sides is a cube, a thin cylinder a disc."""
        named = [w for w in re.split(r"[_\-\s\d]+", self.name.lower()) if w in NAMED_NOUNS]
        if named:
            return named[0]
        hx, hy, hz = self.half_size
        if self.shape == "box":
            return "cube" if max(hx, hy, hz) - min(hx, hy, hz) < 1e-4 else "box"
        if self.shape == "cylinder":
            return "disc" if hz < 0.25 * max(hx, hy) else "cylinder"
        return "ball"


def camera_info(name: str, params: dict[str, Any], width: int, height: int) -> CameraInfo:
    """The CameraInfo of one env camera from its sensor parameters (first sub-env)."""
    return CameraInfo(
        name=name,
        width=width,
        height=height,
        K=np.asarray(params["intrinsic_cv"][0].cpu().numpy(), dtype=np.float64).tolist(),
        world_to_camera=np.asarray(params["extrinsic_cv"][0].cpu().numpy(), dtype=np.float64).tolist(),
    )


def frames_of(obs: dict[str, Any], step: int, cameras: tuple[str, ...] | None = None) -> list[Frame]:
    """Every camera's frame of an "rgb" observation, calibrated."""
    out = []
    for name, data in obs["sensor_data"].items():
        if cameras is not None and name not in cameras:
            continue
        rgb = np.ascontiguousarray(data["rgb"][0].cpu().numpy()[..., :3], dtype=np.uint8)
        info = camera_info(name, obs["sensor_param"][name], rgb.shape[1], rgb.shape[0])
        out.append(Frame(camera=info, rgb=rgb, step=step))
    return out


class ExternalEnv:
    """A registered ManiSkill3 env run on the CPU with its own cameras (see the module docstring)."""

    def __init__(
        self,
        env_id: str,
        *,
        cameras: tuple[str, ...] | None = None,
        obs_mode: str = "rgb",
        control_mode: str | None = None,
    ) -> None:
        from occ4m.sim._vulkan import ensure_vulkan  # before sapien is imported

        ensure_vulkan()
        import gymnasium as gym  # mani-skill: only on a host that runs the simulator (extra maniskill)
        import mani_skill.envs  # noqa: F401  (registers ManiSkill's own envs)

        self.env_id = env_id
        self.cameras = cameras
        # control_mode None: the env's default (a delta controller: a zero action holds); "pd_joint_pos":
        # absolute joint targets, what the executor's skills send (held at the reset pose)
        kwargs: dict[str, Any] = {} if control_mode is None else {"control_mode": control_mode}
        self.env = gym.make(
            env_id, obs_mode=obs_mode, sim_backend="cpu", render_mode=None, num_envs=1, **kwargs
        )
        self.control_mode = control_mode
        self._hold: np.ndarray | None = None
        self.steps = 0
        self.info: dict[str, Any] = {}
        self.obs: dict[str, Any] = {}

    @property
    def unwrapped(self) -> Any:
        return self.env.unwrapped

    @property
    def max_steps(self) -> int:
        import gymnasium as gym  # with mani-skill, above

        # the registered limit (the made env's own spec may not carry it)
        spec = gym.spec(self.env_id)
        return int(spec.max_episode_steps) if spec.max_episode_steps else 200

    def reset(self, seed: int) -> list[Frame]:
        obs, info = self.env.reset(seed=seed)
        self._hold = None
        if self.control_mode == "pd_joint_pos":  # the arm's joints as reset, the gripper open
            q = np.asarray(self.unwrapped.agent.robot.get_qpos()[0].cpu().numpy(), dtype=np.float32)
            self._hold = np.concatenate([q[:-2], [1.0]]).astype(np.float32)
        self.steps = 0
        self.info, self.obs = dict(info), obs
        return frames_of(obs, 0, self.cameras)

    def step(self, action: np.ndarray | None = None) -> list[Frame]:
        """One control step (None: the robot holds, a zero action or the reset pose) and its frames."""
        if action is None:
            action = (
                self._hold
                if self._hold is not None
                else np.zeros(self.env.action_space.shape or (), np.float32)
            )
        obs, _, _, _, info = self.env.step(action)
        self.steps += 1
        self.info, self.obs = dict(info), obs
        return frames_of(obs, self.steps, self.cameras)

    def instruction(self) -> str:
        """The env's `language_instruction` (from its info, else its class attribute)."""
        text = self.info.get("language_instruction") or getattr(self.unwrapped, "LANGUAGE_INSTRUCTION", "")
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"env {self.env_id} gives no language_instruction")
        return " ".join(text.split())

    def success(self) -> bool:
        value = self.info.get("success", False)
        return bool(value.any().item()) if hasattr(value, "any") else bool(value)

    def scene_objects(self) -> list[SceneObject]:
        """The scene's primitive actors (see the module docstring); actors of meshes are left out."""
        import sapien  # mani-skill's renderer, present wherever the env is

        out = []
        for actor in self.unwrapped.scene.actors.values():
            body = actor._objs[0].find_component_by_type(sapien.render.RenderBodyComponent)
            if body is None:
                continue
            shapes = [s for s in body.render_shapes if _footprint(s) is not None]
            if not shapes:
                continue
            shape = max(shapes, key=lambda s: _footprint(s) or 0.0)  # a target's rings: the outermost
            kind = type(shape).__name__
            material = getattr(shape, "material", None)
            if material is None:
                continue
            rgb = tuple(float(c) for c in material.base_color[:3])
            if kind == "RenderShapeBox":
                hx, hy, hz = (float(c) for c in shape.half_size)
                out.append(SceneObject(actor.name, rgb, "box", (hx, hy, hz), hz))  # type: ignore[arg-type]
            elif kind == "RenderShapeCylinder":
                # ManiSkill's cylinders lie along x; its targets are turned upright (thin along z)
                r, h = float(shape.radius), float(shape.half_length)
                out.append(SceneObject(actor.name, rgb, "cylinder", (r, r, h), h))  # type: ignore[arg-type]
            elif kind == "RenderShapeSphere":
                r = float(shape.radius)
                out.append(SceneObject(actor.name, rgb, "sphere", (r, r, r), r))  # type: ignore[arg-type]
        return out

    def close(self) -> None:
        self.env.close()


def _footprint(shape: Any) -> float | None:
    """Planar size of a primitive render shape; None for meshes."""
    kind = type(shape).__name__
    if kind == "RenderShapeBox":
        return float(shape.half_size[0] * shape.half_size[1])
    if kind in ("RenderShapeCylinder", "RenderShapeSphere"):
        return float(shape.radius) ** 2
    return None
