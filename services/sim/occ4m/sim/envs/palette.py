"""Colours of the task suite (linear RGB in [0, 1]): the objects' hues and the scene's."""

from __future__ import annotations

RGB = tuple[float, float, float]

#: saturated, well separated hues, so that objects can be told apart by colour segmentation
PALETTE: dict[str, RGB] = {
    "red": (0.85, 0.03, 0.03),
    "green": (0.03, 0.65, 0.08),
    "blue": (0.03, 0.12, 0.9),
    "yellow": (0.95, 0.8, 0.02),
    "magenta": (0.8, 0.03, 0.7),
    "cyan": (0.02, 0.7, 0.75),
    "orange": (1.0, 0.35, 0.0),
}
GREY: RGB = (0.45, 0.45, 0.45)  # the covers
TABLE_RGB: RGB = (0.86, 0.82, 0.74)
FLOOR_RGB: RGB = (0.18, 0.2, 0.24)
BIN_RGB: RGB = (0.32, 0.2, 0.1)


def rgb(color: str) -> RGB:
    """The RGB of a palette colour name or ``"grey"``."""
    return GREY if color == "grey" else PALETTE[color]
