"""Camera geometry shared by perception (pixel -> world) and the executor (world -> pixel).

`reproject` is paper eq. 1, u_t = pi(K_t T_{C_t<-W} x^W); `back_project_to_plane` is the paper's
"calibrated camera ray intersected with the horizontal support plane at the object's height" (Section 2.1);
`back_project_depth` is the measured-depth alternative. Cameras follow the OpenCV convention (x right,
y down, z forward); pixel centres sit at integer coordinates, as in OpenCV. `look_at` places an ideal camera
(tests, synthetic scenes, benchmarks).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from occ4m.schemas import CameraInfo

#: Points closer than this to the camera plane (metres along the optical axis) count as not in front.
MIN_DEPTH = 1e-6

FloatArray = NDArray[np.float64]
_NO_DISTORTION = np.zeros(5)


@dataclass(frozen=True)
class Calibration:
    """K (3x3) and T_{C<-W} (3x4) as arrays, with the image size for the in-image test."""

    K: FloatArray
    world_to_camera: FloatArray
    width: int
    height: int

    @classmethod
    def from_camera(cls, camera: CameraInfo) -> Calibration:
        return cls(
            K=np.asarray(camera.K, dtype=np.float64),
            world_to_camera=np.asarray(camera.world_to_camera, dtype=np.float64),
            width=camera.width,
            height=camera.height,
        )

    def to_camera(self, name: str) -> CameraInfo:
        """The wire form of this calibration, for a camera called `name`."""
        return CameraInfo(
            name=name,
            width=self.width,
            height=self.height,
            K=self.K.tolist(),
            world_to_camera=self.world_to_camera.tolist(),
        )

    @property
    def camera_center(self) -> FloatArray:
        """The camera's optical centre in the world frame, -R^T t."""
        R, t = self.world_to_camera[:, :3], self.world_to_camera[:, 3]
        return np.asarray(-R.T @ t, dtype=np.float64)


def look_at(
    eye: ArrayLike, target: ArrayLike, *, width: int = 224, height: int = 224, f: float | None = None
) -> Calibration:
    """An ideal pinhole camera at `eye` looking at `target`, with the world's z up: the image's x axis is
    horizontal (world +x when looking straight down). Focal length `f` pixels (default width / 2, a 90 deg
    horizontal field of view), principal point at the image centre.

    >>> above = look_at([0.0, 0.0, 0.8], [0.0, 0.0, 0.0], width=64, height=48, f=50.0)
    >>> reproject([0.1, 0.0, 0.0], above).pixel.round(6).tolist()  # 10 cm along world x: to the right
    [38.25, 24.0]
    """
    eye_v, target_v = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target_v - eye_v
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # looking straight up or down: world x is the image's x
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    focal = width / 2.0 if f is None else float(f)
    K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    return Calibration(K=K, world_to_camera=np.hstack([R, (-R @ eye_v)[:, None]]), width=width, height=height)


@dataclass(frozen=True)
class Projection:
    """A world point seen from one camera: its pixel, depth along the optical axis and visibility tests."""

    pixel: FloatArray  # [u, v]; meaningless when not in_front
    depth: float
    in_front: bool
    in_image: bool

    @property
    def visible(self) -> bool:
        return self.in_front and self.in_image


def project_points(points_w: ArrayLike, calib: Calibration) -> tuple[FloatArray, FloatArray]:
    """Eq. 1 for N world points: pixels (N, 2) and depths (N,). Pixels of points behind the camera are NaN."""
    pts = np.asarray(points_w, dtype=np.float64).reshape(-1, 3)
    cam = pts @ calib.world_to_camera[:, :3].T + calib.world_to_camera[:, 3]
    depth = cam[:, 2]
    pix = np.full((pts.shape[0], 2), np.nan)
    front = depth > MIN_DEPTH
    if front.any():
        homogeneous = cam[front] @ calib.K.T
        pix[front] = homogeneous[:, :2] / homogeneous[:, 2:3]
    return pix, depth


def in_image(pixel: ArrayLike, width: int, height: int) -> bool:
    """Inside the image: the pixel lies on the sensor, [-0.5, width - 0.5) x [-0.5, height - 0.5)."""
    u, v = np.asarray(pixel, dtype=np.float64).reshape(2)
    return bool(-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5)


def reproject(point_w: ArrayLike, calib: Calibration) -> Projection:
    """Paper eq. 1: the pixel of a stored world point in the given (current) view."""
    pix, depth = project_points(point_w, calib)
    front = bool(depth[0] > MIN_DEPTH)
    inside = front and in_image(pix[0], calib.width, calib.height)
    return Projection(pixel=pix[0], depth=float(depth[0]), in_front=front, in_image=inside)


def _normalized(pixel: ArrayLike, calib: Calibration) -> tuple[float, float]:
    """Normalised image coordinates K^-1 [u, v, 1] of a pixel (no lens distortion: the sim's and
    ManiSkill's cameras are ideal pinholes)."""
    src = np.asarray(pixel, dtype=np.float64).reshape(1, 1, 2)
    x, y = cv2.undistortPoints(src, calib.K, _NO_DISTORTION).reshape(2)
    return float(x), float(y)


def pixel_ray(pixel: ArrayLike, calib: Calibration) -> tuple[FloatArray, FloatArray]:
    """The viewing ray of a pixel in the world frame: (origin, unit direction)."""
    x, y = _normalized(pixel, calib)
    d_cam = np.array([x, y, 1.0])
    R = calib.world_to_camera[:, :3]
    d_world = R.T @ d_cam
    return calib.camera_center, d_world / np.linalg.norm(d_world)


def back_project_to_plane(pixel: ArrayLike, calib: Calibration, height: float = 0.0) -> FloatArray | None:
    """World point where the pixel's ray meets the horizontal plane z = `height`.

    None when the ray is parallel to the plane or meets it behind the camera.
    """
    origin, direction = pixel_ray(pixel, calib)
    if abs(direction[2]) < 1e-9:
        return None
    s = (height - origin[2]) / direction[2]
    if s <= MIN_DEPTH:
        return None
    return np.asarray(origin + s * direction, dtype=np.float64)


def back_project_depth(pixels: ArrayLike, depths: ArrayLike, calib: Calibration) -> FloatArray:
    """World points of pixels whose depths along the optical axis (camera z, metres) were measured: one
    [u, v] and its depth give one point, N x 2 pixels and N depths N x 3 points. ValueError for a depth that
    is not a positive finite number."""
    uv = np.asarray(pixels, dtype=np.float64)
    d = np.asarray(depths, dtype=np.float64).reshape(-1)
    points = uv.reshape(-1, 2)
    if d.shape[0] != points.shape[0]:
        raise ValueError(f"{points.shape[0]} pixels but {d.shape[0]} depths")
    good = np.isfinite(d) & (d > MIN_DEPTH)
    if not good.all():
        raise ValueError(f"depth must be a positive finite number of metres, got {float(d[~good][0])!r}")
    rays = np.linalg.inv(calib.K) @ np.vstack([points.T, np.ones(len(d))])  # (3, N), camera z = 1
    R, t = calib.world_to_camera[:, :3], calib.world_to_camera[:, 3]
    world = (R.T @ (rays * d - t[:, None])).T
    return np.asarray(world[0] if uv.ndim == 1 else world, dtype=np.float64)
