"""Pictures and calibration of the robot cameras as numpy arrays (what a recording stores per frame)."""

from __future__ import annotations

from collections.abc import Collection

import numpy as np
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.sensors.camera import Camera


def render_cameras(
    scene: ManiSkillScene, segmentation: bool | Collection[str] = True
) -> dict[str, dict[str, np.ndarray]]:
    """RGB (uint8) and calibration (``K``, ``world_to_camera``, OpenCV) of every robot camera in the current
    state, with the actor segmentation (``per_scene_id`` per pixel, int32) of every camera (``True``) or of
    the named ones."""
    scene.update_render(update_sensors=True, update_human_render_cameras=False)
    out: dict[str, dict[str, np.ndarray]] = {}
    for sensor in scene.sensors.values():
        sensor.capture()
    for name, sensor in scene.sensors.items():
        seg = segmentation if isinstance(segmentation, bool) else name in segmentation
        rgb, labels = read_camera(scene, sensor, seg)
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


def read_camera(
    scene: ManiSkillScene, sensor: Camera, segmentation: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """A captured camera's RGB and (if asked) segmentation. With the ``minimal`` shader pack on the CPU
    renderer they are read straight from SAPIEN: the same pixels as ``get_obs``, whose torch conversions cost
    more than the rendering itself here; anything else goes through ``get_obs``."""
    # ManiSkill's RenderCamera offers the wrapped SAPIEN cameras only as this field (no public accessor);
    # without it (another ManiSkill version) every picture goes through get_obs
    cams = getattr(sensor.camera, "_render_cameras", None)
    direct = (
        sensor.config.shader_config.shader_pack == "minimal"
        and cams is not None
        and len(cams) == 1
        and not scene.gpu_sim_enabled
        and scene.backend.render_backend != "sapien_cuda"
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
