"""The detector interface, in SAM 3's shape: an image and one short noun phrase in, instances out.

A detector is queried once per semantic class ("red cube", "grey cover"); each answer is a list of
`Instance`s carrying the phrase as label, a mask and box, a representative pixel and a score. The
pipeline (`occ4m.perception.pipeline`) turns instances into world points; detectors know nothing of
cameras.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

BoolMask = NDArray[np.bool_]
RGBImage = NDArray[np.uint8]

#: Largest accepted image side; anything larger is a malformed or hostile frame.
MAX_SIDE = 8192


class ImageError(ValueError):
    """The image cannot be an RGB frame (wrong shape, dtype or values)."""


@dataclass(frozen=True)
class Instance:
    """One detected instance of a queried class, in image coordinates."""

    label: str
    score: float
    box: tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels, inclusive-exclusive
    pixel: tuple[float, float]  # [u, v]: the instance's centre in the image (its mask's centroid)
    mask: BoolMask | None = field(default=None, repr=False, compare=False)
    #: [u, v] of the centre of the instance's upward-facing surface, when the detector can tell it apart
    #: (the offline detector can: flat shading); unlike the mask centroid it is not pulled by occlusion
    #: of the sides or by how much of the sides the view shows
    top: tuple[float, float] | None = None

    @property
    def area(self) -> int:
        if self.mask is not None:
            return int(self.mask.sum())
        x0, y0, x1, y1 = self.box
        return int(max(0.0, x1 - x0) * max(0.0, y1 - y0))


@runtime_checkable
class Detector(Protocol):
    """Text-prompted instance detection, one noun phrase per call (SAM 3's promptable concept
    segmentation). `detect` validates the image and raises `ImageError` when it is not an RGB frame."""

    def detect(self, rgb: RGBImage, phrase: str) -> list[Instance]: ...

    def detect_all(self, rgb: RGBImage, phrases: Sequence[str]) -> dict[str, list[Instance]]: ...


def as_rgb(image: object) -> RGBImage:
    """The image as a contiguous HxWx3 uint8 array, or ImageError saying why it is not one.

    Accepted: uint8 HxWx3, uint8 HxWx4 (alpha dropped), and floating point HxWx3 in [0, 1]. Anything else
    (other dtypes, other shapes, NaN, values out of range, empty or huge images) is refused.
    """
    if not isinstance(image, np.ndarray):
        raise ImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ImageError(f"image must be HxWx3 (RGB), got shape {tuple(image.shape)}")
    h, w = image.shape[:2]
    if h < 8 or w < 8 or h > MAX_SIDE or w > MAX_SIDE:
        raise ImageError(f"image size {w}x{h} is outside 8..{MAX_SIDE} pixels per side")
    rgb = image[:, :, :3]
    if rgb.dtype == np.uint8:
        return np.ascontiguousarray(rgb)
    if rgb.dtype.kind == "f":
        if not np.isfinite(rgb).all():
            raise ImageError("floating point image contains NaN or infinity")
        lo, hi = float(rgb.min()), float(rgb.max())
        if lo < 0.0 or hi > 1.0:
            raise ImageError(f"floating point image must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")
        return np.ascontiguousarray(np.rint(rgb * 255.0).astype(np.uint8))
    raise ImageError(f"image dtype must be uint8 (or float in [0, 1]), got {rgb.dtype}")


def mask_iou(a: BoolMask, b: BoolMask) -> float:
    inter = np.count_nonzero(a & b)
    if inter == 0:
        return 0.0
    return inter / float(np.count_nonzero(a | b))


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    if inter <= 0:
        return 0.0
    area_a = (a[2] - a[0]) * (a[3] - a[1])
    area_b = (b[2] - b[0]) * (b[3] - b[1])
    return inter / (area_a + area_b - inter)


def overlap(a: Instance, b: Instance) -> float:
    """IoU of two instances: of their masks when both have one, of their boxes otherwise."""
    if a.mask is not None and b.mask is not None and a.mask.shape == b.mask.shape:
        return mask_iou(a.mask, b.mask)
    return box_iou(a.box, b.box)


def suppress(instances: Sequence[Instance], iou: float) -> list[Instance]:
    """Greedy non-maximum suppression: best score first, dropping any instance overlapping a kept one
    by more than `iou`. Used within a class (duplicate queries) and across classes (one object answering
    two phrases)."""
    kept: list[Instance] = []
    for inst in sorted(instances, key=lambda i: -i.score):
        if all(overlap(inst, k) <= iou for k in kept):
            kept.append(inst)
    return kept


def instance_from_mask(label: str, mask: BoolMask, score: float) -> Instance | None:
    """An Instance whose pixel is the mask's centroid and whose box bounds it; None for an empty mask."""
    vs, us = np.nonzero(mask)
    if us.size == 0:
        return None
    box = (float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1))
    return Instance(
        label=label,
        score=float(np.clip(score, 0.0, 1.0)),
        box=box,
        pixel=(float(us.mean()), float(vs.mean())),
        mask=mask,
    )
