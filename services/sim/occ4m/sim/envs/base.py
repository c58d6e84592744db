"""Shared machinery of the OCC4M task suite: scene, objects, scripted observation phase, ground truth.

Every task builds a fixed set of actors once (one per colour it may use, so that a seed only chooses among
them and resets stay cheap); a seed's *script* says which of them take part, where they are in every frame
of the observation phase and where the robot base is. Objects are animated kinematically frame by frame
(poses set, velocities zeroed); an object that vanishes is parked on the floor far from every camera. After
the last frame every object rests on its support, so physics can run on from ``get_state_dict()``.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any, ClassVar

from occ4m.sim._vulkan import ensure_vulkan

ensure_vulkan()

import numpy as np  # noqa: E402
import sapien  # noqa: E402
import torch  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils import sapien_utils  # noqa: E402
from mani_skill.utils.structs import Pose  # noqa: E402

import occ4m.sim.robot  # noqa: E402, F401  (registers the agents)
from occ4m.sim.layout import (  # noqa: E402
    CUBE_HALF,
    HOME_BASE,
    PARK_ORIGIN,
    TABLE_B_OFFSET_Y,
    TABLE_HEIGHT,
    TABLE_SIZE,
    TABLE_THICKNESS,
    in_view,
)
from occ4m.sim.robot import base_qpos  # noqa: E402

# saturated, well separated hues for colour segmentation (linear RGB in [0, 1])
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.03, 0.03),
    "green": (0.03, 0.65, 0.08),
    "blue": (0.03, 0.12, 0.9),
    "yellow": (0.95, 0.8, 0.02),
    "magenta": (0.8, 0.03, 0.7),
    "cyan": (0.02, 0.7, 0.75),
    "orange": (1.0, 0.35, 0.0),
}
GREY = (0.45, 0.45, 0.45)
TABLE_RGB = (0.86, 0.82, 0.74)
FLOOR_RGB = (0.18, 0.2, 0.24)
BIN_RGB = (0.32, 0.2, 0.1)

IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])
DT = 0.1  # seconds between recorded frames

COVER_HALF = 0.036  # outer half width of a cover
COVER_HEIGHT = 0.07
COVER_WALL = 0.005
MARKER_RADIUS = 0.035
MARKER_THICK = 0.002
SIGN_HALF = 0.04
SIGN_THICK = 0.006


@dataclass
class ObjSpec:
    """An actor a task may use. ``height_m``: centre height above the table (the pose's z on the table)."""

    name: str
    kind: str  # cube | marker | sign | cover
    color: str  # palette name or "grey"
    label: str
    height_m: float
    dynamic: bool = True

    def meta(self) -> dict[str, Any]:
        rgb = GREY if self.color == "grey" else PALETTE[self.color]
        return {
            "name": self.name,
            "label": self.label,
            "kind": self.kind,
            "color": self.color,
            "rgb": [round(float(c), 3) for c in rgb],
            "height_m": self.height_m,
        }


def cube(color: str, idx: int | None = None) -> ObjSpec:
    name = f"{color}_cube" if idx is None else f"{color}_cube_{idx}"
    return ObjSpec(name, "cube", color, f"{color} cube", CUBE_HALF)


def marker(color: str) -> ObjSpec:
    return ObjSpec(f"{color}_marker", "marker", color, f"{color} marker", MARKER_THICK / 2, dynamic=False)


def sign(color: str) -> ObjSpec:
    return ObjSpec(f"{color}_sign", "sign", color, f"{color} sign", SIGN_THICK / 2)


def cover(idx: int) -> ObjSpec:
    return ObjSpec(f"cover_{idx}", "cover", "grey", "grey cover", COVER_HEIGHT / 2)


@dataclass
class Script:
    """One seed's observation phase: which objects take part and where everything is in every frame."""

    objects: list[str]
    base: np.ndarray  # [N, 3] x, y, yaw
    positions: np.ndarray  # [N, M, 3] object centres; NaN where the object is not in the scene (parked)
    goal: str
    ground_truth: dict[str, Any]
    e2e: dict[str, Any]  # native end-to-end criterion (see BaseTaskEnv.evaluate)
    events: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.base.shape[0])


def sample_positions(
    rng: np.random.Generator,
    n: int,
    xlim: tuple[float, float],
    ylim: tuple[float, float],
    min_dist: float,
    avoid: list[np.ndarray] | None = None,
    offset: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """n planar points in a box, pairwise (and from ``avoid``) at least ``min_dist`` apart."""
    for _ in range(2000):
        pts: list[np.ndarray] = []
        others = [np.asarray(a)[:2] for a in (avoid or [])]
        for _ in range(n * 50):
            p = np.array([rng.uniform(*xlim) + offset[0], rng.uniform(*ylim) + offset[1]])
            if all(np.linalg.norm(p - q) >= min_dist for q in pts + others):
                pts.append(p)
                if len(pts) == n:
                    return np.stack(pts)
    raise RuntimeError("could not place objects")


def lerp(a: np.ndarray, b: np.ndarray, n: int) -> list[np.ndarray]:
    """n steps from a (exclusive) to b (inclusive), smooth in time."""
    s = (1 - np.cos(np.linspace(0, np.pi, n + 1)[1:])) / 2
    return [a + (b - a) * si for si in s]


class Timeline:
    """Builds a Script frame by frame: ``cur`` holds the current object centres (None = absent)."""

    def __init__(self, names: list[str], base: tuple[float, float, float] = HOME_BASE) -> None:
        self.names = names
        self.cur: dict[str, np.ndarray | None] = {n: None for n in names}
        self.base = np.asarray(base, dtype=float)
        self.frames_pos: list[np.ndarray] = []
        self.frames_base: list[np.ndarray] = []
        self.events: list[dict[str, Any]] = []

    def put(self, name: str, xyz: np.ndarray | None) -> None:
        self.cur[name] = None if xyz is None else np.asarray(xyz, dtype=float).copy()

    def event(self, kind: str, **kw: Any) -> None:
        frame = len(self.frames_pos)
        self.events.append({"frame": frame, "t": round(frame * DT, 6), "kind": kind, **kw})

    def snap(self, times: int = 1) -> None:
        for _ in range(times):
            pos = np.full((len(self.names), 3), np.nan)
            for i, n in enumerate(self.names):
                p = self.cur[n]
                if p is not None:
                    pos[i] = p
            self.frames_pos.append(pos)
            self.frames_base.append(self.base.copy())

    @property
    def frame(self) -> int:
        """Index of the next frame."""
        return len(self.frames_pos)

    def script(self, goal: str, ground_truth: dict[str, Any], e2e: dict[str, Any], **extra: Any) -> Script:
        return Script(
            objects=self.names,
            base=np.stack(self.frames_base),
            positions=np.stack(self.frames_pos),
            goal=goal,
            ground_truth=ground_truth,
            e2e=e2e,
            events=self.events,
            extra=extra,
        )


def rounded(x: np.ndarray | list[float]) -> list[float]:
    return [round(float(v), 5) for v in np.asarray(x).ravel()]


class BaseTaskEnv(BaseEnv):
    """Base of every OCC4M task: two tables (A in front of the robot, B beside it), a floor, the mobile
    Panda, a fixed set of objects, and a seeded scripted observation phase (``script``)."""

    task_name = "base"
    SUPPORTED_ROBOTS: ClassVar[list[str]] = ["occ4m_mobile_panda", "occ4m_mobile_panda_lowpoly"]
    with_table_b = False
    bins: ClassVar[dict[str, tuple[float, float]]] = {}  # name -> table-A xy of fixed bins (T6)

    def __init__(self, *args: Any, lowpoly: bool = True, **kwargs: Any) -> None:
        self.lowpoly = lowpoly
        self.script: Script | None = None
        self.frame_index = 0
        self.actors: dict[str, Any] = {}
        kwargs.setdefault("robot_uids", "occ4m_mobile_panda_lowpoly" if lowpoly else "occ4m_mobile_panda")
        super().__init__(*args, **kwargs)

    # ---------------------------------------------------------------- task interface
    def object_specs(self) -> list[ObjSpec]:
        raise NotImplementedError

    def make_script(self, rng: np.random.Generator) -> Script:
        raise NotImplementedError

    # ---------------------------------------------------------------- ManiSkill hooks
    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        return []

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        pose = sapien_utils.look_at([0.9, 0.9, 0.9], [-0.2, 0.0, 0.0])
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=50)

    def _load_agent(self, options: dict[str, Any]) -> None:
        super()._load_agent(options, sapien.Pose(p=[0, 0, -TABLE_HEIGHT]))

    def _load_lighting(self, options: dict[str, Any]) -> None:
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.3, 0.2, -1], [0.9, 0.9, 0.9])
        self.scene.add_directional_light([-0.5, -0.3, -1], [0.35, 0.35, 0.35])

    def _static_box(
        self,
        name: str,
        center: tuple[float, float, float],
        half: tuple[float, float, float],
        rgb: tuple[float, float, float],
        collision: bool = True,
    ) -> Any:
        b = self.scene.create_actor_builder()
        if collision:
            b.add_box_collision(half_size=half)
        b.add_box_visual(half_size=half, material=sapien.render.RenderMaterial(base_color=[*rgb, 1.0]))
        b.initial_pose = sapien.Pose(p=list(center))
        return b.build_static(name=name)

    def _load_scene(self, options: dict[str, Any]) -> None:
        floor = self.scene.create_actor_builder()
        floor.add_plane_collision(sapien.Pose(p=[0, 0, -TABLE_HEIGHT], q=[0.7071068, 0, -0.7071068, 0]))
        floor.add_box_visual(
            sapien.Pose(p=[0, 0, -TABLE_HEIGHT - 0.01]),
            half_size=[60, 60, 0.01],
            material=sapien.render.RenderMaterial(base_color=[*FLOOR_RGB, 1.0]),
        )
        floor.initial_pose = sapien.Pose()
        floor.build_static(name="floor")
        hx, hy = TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2
        tables = [("table_a", 0.0)] + ([("table_b", TABLE_B_OFFSET_Y)] if self.with_table_b else [])
        for name, oy in tables:
            self._static_box(name, (0, oy, -TABLE_THICKNESS / 2), (hx, hy, TABLE_THICKNESS / 2), TABLE_RGB)
            leg_h = (TABLE_HEIGHT - TABLE_THICKNESS) / 2
            for i, (sx, sy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
                self._static_box(
                    f"{name}_leg{i}",
                    (sx * (hx - 0.04), oy + sy * (hy - 0.04), -TABLE_THICKNESS - leg_h),
                    (0.025, 0.025, leg_h),
                    TABLE_RGB,
                )
        for name, (bx, by) in self.bins.items():
            self._build_bin(name, bx, by)
        self.specs = {s.name: s for s in self.object_specs()}
        for i, spec in enumerate(self.specs.values()):
            self.actors[spec.name] = self._build_object(spec, self._park_pose(i))

    def _build_bin(
        self, name: str, x: float, y: float, half: float = 0.09, wall: float = 0.008, height: float = 0.04
    ) -> None:
        b = self.scene.create_actor_builder()
        mat = sapien.render.RenderMaterial(base_color=[*BIN_RGB, 1.0])
        for px, py, hx, hy in [
            (half - wall, 0, wall, half),
            (-half + wall, 0, wall, half),
            (0, half - wall, half, wall),
            (0, -half + wall, half, wall),
        ]:
            pose = sapien.Pose(p=[px, py, height / 2])
            b.add_box_collision(pose, half_size=[hx, hy, height / 2])
            b.add_box_visual(pose, half_size=[hx, hy, height / 2], material=mat)
        b.initial_pose = sapien.Pose(p=[x, y, 0])
        b.build_static(name=name)

    def _park_pose(self, i: int) -> np.ndarray:
        """Where object i rests on the floor while it is not in the scene (far from every camera)."""
        spec = list(self.specs.values())[i]
        return np.array([PARK_ORIGIN[0] + 0.3 * i, PARK_ORIGIN[1], -TABLE_HEIGHT + spec.height_m])

    def _build_object(self, spec: ObjSpec, park: np.ndarray) -> Any:
        rgb = GREY if spec.color == "grey" else PALETTE[spec.color]
        mat = sapien.render.RenderMaterial(base_color=[*rgb, 1.0])
        b = self.scene.create_actor_builder()
        if spec.kind == "cube":
            h = [CUBE_HALF] * 3
            b.add_box_collision(half_size=h)
            b.add_box_visual(half_size=h, material=mat)
        elif spec.kind == "marker":
            b.add_cylinder_visual(
                radius=MARKER_RADIUS,
                half_length=MARKER_THICK / 2,
                material=mat,
                pose=sapien.Pose(q=[0.7071068, 0, 0.7071068, 0]),
            )
        elif spec.kind == "sign":
            h = [SIGN_HALF, SIGN_HALF, SIGN_THICK / 2]
            b.add_box_collision(half_size=h)
            b.add_box_visual(half_size=h, material=mat)
        elif spec.kind == "cover":
            # open-bottomed box with a knob on top: it can hide a cube and be grasped by the knob
            hz = COVER_HEIGHT / 2
            t = COVER_WALL / 2
            a = COVER_HALF
            parts = [
                ([0, 0, hz - t], [a, a, t]),
                ([a - t, 0, -t], [t, a, hz - t]),
                ([-a + t, 0, -t], [t, a, hz - t]),
                ([0, a - t, -t], [a - 2 * t, t, hz - t]),
                ([0, -a + t, -t], [a - 2 * t, t, hz - t]),
                ([0, 0, hz + 0.012], [0.012, 0.012, 0.012]),
            ]
            for p, hs in parts:
                b.add_box_collision(sapien.Pose(p=p), half_size=hs)
                b.add_box_visual(sapien.Pose(p=p), half_size=hs, material=mat)
        else:
            raise ValueError(spec.kind)
        b.initial_pose = sapien.Pose(p=park.tolist())
        if spec.dynamic:
            return b.build(name=spec.name)
        return b.build_kinematic(name=spec.name)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict[str, Any]) -> None:
        seed = int(self._episode_seed[0]) if self._episode_seed is not None else 0
        rng = np.random.default_rng([seed, sum(map(ord, self.task_name))])
        self.script = self.make_script(rng)
        self.frame_index = 0
        self.set_frame(0)

    # ---------------------------------------------------------------- observation phase
    @property
    def num_frames(self) -> int:
        assert self.script is not None
        return self.script.num_frames

    def set_frame(self, i: int) -> None:
        """Put the scene in frame i of the observation phase (kinematically)."""
        assert self.script is not None
        s = self.script
        self.frame_index = i
        present = set()
        for j, name in enumerate(s.objects):
            p = s.positions[i, j]
            if np.isfinite(p).all():
                self._place(name, p)
                present.add(name)
        for k, name in enumerate(self.specs):
            if name not in present:
                self._place(name, self._park_pose(k))
        self.agent.reset(torch.as_tensor(base_qpos(*s.base[i]))[None])

    def _place(self, name: str, p: np.ndarray) -> None:
        actor = self.actors[name]
        actor.set_pose(
            Pose.create_from_pq(
                p=torch.as_tensor(p, dtype=torch.float32)[None],
                q=torch.as_tensor(IDENTITY_Q, dtype=torch.float32)[None],
            )
        )
        if self.specs[name].dynamic:
            actor.set_linear_velocity(torch.zeros((1, 3)))
            actor.set_angular_velocity(torch.zeros((1, 3)))

    def render_frame(self, segmentation: bool | Collection[str] = True) -> dict[str, dict[str, np.ndarray]]:
        """RGB (uint8) and calibration of every robot camera in the current state, with the actor
        segmentation (``per_scene_id`` per pixel, int32) of every camera (``True``) or of the named ones."""
        self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        out: dict[str, dict[str, np.ndarray]] = {}
        for sensor in self.scene.sensors.values():
            sensor.capture()
        for name, sensor in self.scene.sensors.items():
            seg = segmentation if isinstance(segmentation, bool) else name in segmentation
            rgb, labels = self._read_camera(sensor, seg)
            params = sensor.get_params()
            item = {
                "rgb": rgb,
                "K": params["intrinsic_cv"][0].cpu().numpy().astype(np.float64),
                "world_to_camera": params["extrinsic_cv"][0].cpu().numpy().astype(np.float64),
            }
            if labels is not None:
                item["segmentation"] = labels
            out[name] = item
        return out

    def _read_camera(self, sensor: Any, segmentation: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """A captured camera's pictures as numpy arrays. With the ``minimal`` shader pack on the CPU renderer
        they are read straight from SAPIEN: the same pixels as ``get_obs``, whose torch conversions cost
        about three times the rendering here; anything else goes through ``get_obs``."""
        cams = getattr(sensor.camera, "_render_cameras", None)
        direct = (
            sensor.config.shader_config.shader_pack == "minimal"
            and cams is not None
            and len(cams) == 1
            and not self.scene.gpu_sim_enabled
            and self.scene.backend.render_backend != "sapien_cuda"
        )
        if direct and cams is not None:
            rc = cams[0]
            rgb = np.ascontiguousarray(rc.get_picture("Color")[..., :3], dtype=np.uint8)
            labels = rc.get_picture("PositionSegmentation")[..., 3].astype(np.int32) if segmentation else None
            return rgb, labels
        obs = sensor.get_obs(rgb=True, depth=False, position=False, segmentation=segmentation)
        rgb = obs["rgb"][0].cpu().numpy().astype(np.uint8)
        labels = obs["segmentation"][0, ..., 0].cpu().numpy().astype(np.int32) if segmentation else None
        return rgb, labels

    def object_poses(self, names: list[str]) -> np.ndarray:
        """[M, 7] world poses (x, y, z, qw, qx, qy, qz) of the named actors, now."""
        return np.stack([self.actors[n].pose.raw_pose[0].cpu().numpy().astype(np.float64) for n in names])

    def seg_ids(self, names: list[str]) -> list[int]:
        return [int(self.actors[n].per_scene_id[0]) for n in names]

    def base_pose(self) -> np.ndarray:
        q = self.agent.robot.get_qpos()[0, :3].cpu().numpy()
        return q.astype(np.float64)

    def collision_boxes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The static scene's box collision shapes (table tops and legs, bin walls) in the world frame, as
        (pose [x, y, z, qw, qx, qy, qz], half size [hx, hy, hz]): the obstacles a motion planner keeps the
        arm clear of. Read from the built scene (SAPIEN's public entity API), so it always matches it."""
        boxes = []
        for entity in self.scene.sub_scenes[0].entities:
            body = entity.find_component_by_type(sapien.physx.PhysxRigidStaticComponent)
            for shape in body.get_collision_shapes() if body is not None else []:
                if isinstance(shape, sapien.physx.PhysxCollisionShapeBox):
                    pose = entity.pose * shape.get_local_pose()
                    boxes.append(
                        (np.r_[pose.p, pose.q].astype(np.float64), np.asarray(shape.half_size, np.float64))
                    )
        return boxes

    def episode_meta(self) -> dict[str, Any]:
        assert self.script is not None
        s = self.script
        return {
            "goal": s.goal,
            "objects": [self.specs[n].meta() for n in s.objects],
            "ground_truth": s.ground_truth,
            "e2e": s.e2e,
            "events": s.events,
            "fixtures": [
                {"name": n, "kind": "bin", "position": [x, y, 0.0]} for n, (x, y) in self.bins.items()
            ],
            **s.extra,
        }

    # ---------------------------------------------------------------- success
    def evaluate(self) -> dict[str, Any]:
        """Native end-to-end criterion of the task (``script.e2e``):

        - ``{"kind": "place", "items": [{"object", "target" [x, y], "radius"}], "max_z"}``: every object's
          planar distance to its target below its radius and the object resting (centre z below ``max_z``,
          i.e. on the table, not held);
        - ``{"kind": "grasp", "object"}``: the robot grasps that object.
        """
        if self.script is None:
            return {"success": torch.zeros(self.num_envs, dtype=torch.bool)}
        e = self.script.e2e
        if e["kind"] == "grasp":
            return {"success": self.agent.is_grasping(self.actors[e["object"]])}
        ok = torch.ones(self.num_envs, dtype=torch.bool)
        errors = []
        for item in e["items"]:
            p = self.actors[item["object"]].pose.p
            d = torch.linalg.norm(p[:, :2] - torch.as_tensor(item["target"], dtype=p.dtype), dim=1)
            errors.append(d)
            ok &= (d < item["radius"]) & (p[:, 2] < e["max_z"]) & (p[:, 2] > -0.05)
        return {"success": ok, "max_error_m": torch.stack(errors).max(0).values}

    def compute_dense_reward(self, obs: Any, action: Any, info: dict[str, Any]) -> Any:
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: Any, info: dict[str, Any]) -> Any:
        return self.compute_dense_reward(obs, action, info)


def on_table(xy: np.ndarray, height: float, table_y: float = 0.0) -> np.ndarray:
    return np.array([xy[0], xy[1] + table_y, height])


def check_in_view(base: np.ndarray, points: list[np.ndarray]) -> bool:
    return in_view(base, np.stack(points))
