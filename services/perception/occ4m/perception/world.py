"""Image instances to world points (paper Section 2.1).

Default: the calibrated ray through the instance's pixel intersected with the horizontal plane at the
class's height (`occ4m.geometry.back_project_to_plane`). With a depth image ("measured depth", the
paper's alternative), the instance's mask pixels are back-projected with their depths and the median
point is taken. Either way, points outside the workspace bound are rejected by the caller.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from occ4m.geometry import MIN_DEPTH, Calibration, back_project_depth, back_project_to_plane
from occ4m.perception.detector import ImageError, Instance

FloatArray = NDArray[np.float64]

#: A depth reading beyond this (metres) is not a measurement.
MAX_DEPTH_M = 50.0


def as_depth(depth: object, width: int, height: int, scale: float) -> NDArray[np.float64]:
    """A depth image as metres along the optical axis (HxW float64, NaN where invalid).

    Float images are read as metres; integer images are multiplied by `scale` (0.001 for millimetres).
    Zero, negative, non-finite and far readings become NaN."""
    if not isinstance(depth, np.ndarray):
        raise ImageError(f"depth must be a numpy array, got {type(depth).__name__}")
    arr = depth[:, :, 0] if depth.ndim == 3 and depth.shape[2] == 1 else depth
    if arr.ndim != 2 or arr.shape != (height, width):
        raise ImageError(f"depth must be {height}x{width} (HxW), got shape {tuple(depth.shape)}")
    if arr.dtype.kind == "f":
        metres = arr.astype(np.float64)
    elif arr.dtype.kind in "ui":
        metres = arr.astype(np.float64) * scale
    else:
        raise ImageError(f"depth dtype must be float (metres) or integer, got {arr.dtype}")
    valid = np.isfinite(metres) & (metres > 0) & (metres < MAX_DEPTH_M)
    return np.where(valid, metres, np.nan)


def plane_point(inst: Instance, calib: Calibration, z: float) -> FloatArray | None:
    """The instance's pixel ray cut with the plane z = `z`; None if it misses (parallel or behind)."""
    return back_project_to_plane(inst.pixel, calib, z)


def depth_point(inst: Instance, depth_m: NDArray[np.float64], calib: Calibration) -> FloatArray | None:
    """Median world point of the instance's mask pixels that have a valid depth (box when no mask);
    None when none has."""
    if inst.mask is not None:
        region = inst.mask
    else:
        region = np.zeros(depth_m.shape, dtype=bool)
        x0, y0, x1, y1 = (round(c) for c in inst.box)
        region[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
    region = region & np.isfinite(depth_m) & (depth_m > MIN_DEPTH)
    vs, us = np.nonzero(region)
    if us.size == 0:
        return None
    points = back_project_depth(np.stack([us, vs], axis=1), depth_m[vs, us], calib)
    return np.asarray(np.median(points, axis=0), dtype=np.float64)
