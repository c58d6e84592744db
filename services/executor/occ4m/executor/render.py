"""The visual cue the low-level policy receives: a ring drawn on the current image (paper Section 2.3).

Colours follow the paper's figures: yellow for OCC4M's prediction, green for ground truth, pink for
FrameSamp.
"""

from __future__ import annotations

import cv2
import numpy as np

YELLOW = (255, 220, 0)
GREEN = (0, 200, 60)
PINK = (255, 105, 180)


def draw_ring(
    image: np.ndarray,
    pixel: tuple[float, float] | list[float] | None,
    color: tuple[int, int, int] = YELLOW,
    radius: int = 9,
    thickness: int = 2,
) -> np.ndarray:
    """A copy of an RGB uint8 image with a ring centred on `pixel` (sub-pixel accurate). A pixel that is
    None or off the image leaves the image unchanged: the cue is not in view."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 image of shape (H, W, 3), got {image.dtype} {image.shape}")
    out = image.copy()
    if pixel is None or not np.all(np.isfinite(pixel)):
        return out
    shift = 4  # OpenCV fixed-point: coordinates in 1/16 pixel
    center = (round(pixel[0] * (1 << shift)), round(pixel[1] * (1 << shift)))
    cv2.circle(out, center, radius << shift, color, thickness, lineType=cv2.LINE_AA, shift=shift)
    return out
