"""Fixed geometry and timing of the task suite (metres, world frame z up, table surface at z = 0). No
simulator import."""

from __future__ import annotations

import numpy as np

DT = 0.1  # seconds between the frames of an observation phase

TABLE_HEIGHT = 0.75  # floor at z = -TABLE_HEIGHT
TABLE_SIZE = (0.80, 1.10)  # x (depth), y (width) of a table top
TABLE_THICKNESS = 0.04
TABLE_B_OFFSET_Y = 1.60  # T5: table B centre at (0, TABLE_B_OFFSET_Y)

CAMERA_SIZE = 224
CAMERA_FOV = 0.95  # vertical field of view of the shoulder camera, radians

# robot base: origin on the floor, x forward; these are in the base frame
ARM_MOUNT = (0.14, -0.16, 0.72)  # Panda link0 (base box top at 0.72 -> world z = -0.03)
SHOULDER_CAMERA_LOCAL = (0.15, 0.06, 1.36)  # world z = 0.61
SHOULDER_CAMERA_PITCH = 0.93  # radians down from horizontal
HOME_BASE = (-0.65, 0.0, 0.0)  # base pose (x, y, yaw) facing table A

# arm turned to the right and folded up beside the base, out of the shoulder view
TUCKED_ARM_QPOS = np.array([-1.57, 0.3, 0.0, -2.9, 0.0, 2.2, 0.785], dtype=np.float32)

CUBE_HALF = 0.025
PARK_ORIGIN = (30.0, 30.0)  # unused/vanished objects rest on the floor far away from every camera


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# SAPIEN camera axes (x forward, y left, z up) -> OpenCV axes (x right, y down, z forward)
_SAPIEN_TO_CV = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def shoulder_world_to_camera(base: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """Nominal 3x4 world_to_camera (OpenCV) of the shoulder camera for a base pose (x, y, yaw).

    The recorded calibration comes from the simulator; this model lets task scripts check that a place
    will be in view before anything is rendered.
    """
    x, y, yaw = (float(v) for v in base)
    r_wb = _rot_z(yaw)
    t_wb = np.array([x, y, -TABLE_HEIGHT])
    r_wc = r_wb @ _rot_y(SHOULDER_CAMERA_PITCH)
    t_wc = t_wb + r_wb @ np.asarray(SHOULDER_CAMERA_LOCAL)
    r_cw = _SAPIEN_TO_CV @ r_wc.T
    return np.concatenate([r_cw, (-r_cw @ t_wc)[:, None]], axis=1)


def shoulder_K() -> np.ndarray:
    f = (CAMERA_SIZE / 2) / np.tan(CAMERA_FOV / 2)
    return np.array([[f, 0.0, CAMERA_SIZE / 2], [0.0, f, CAMERA_SIZE / 2], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, world_to_camera: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixels (u, v) of world points [..., 3]; NaN behind the camera."""
    pts = np.asarray(points, dtype=float)
    cam = pts @ world_to_camera[:, :3].T + world_to_camera[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (cam @ np.asarray(K, dtype=float).T)[..., :2] / cam[..., 2:3]
    uv[cam[..., 2] <= 1e-6] = np.nan
    return uv


def in_view(base: tuple[float, float, float] | np.ndarray, points: np.ndarray, margin: float = 16) -> bool:
    uv = project(shoulder_K(), shoulder_world_to_camera(base), np.atleast_2d(points))
    ok = (
        np.isfinite(uv).all(axis=-1) & (uv >= margin).all(axis=-1) & (uv <= CAMERA_SIZE - margin).all(axis=-1)
    )
    return bool(ok.all())
