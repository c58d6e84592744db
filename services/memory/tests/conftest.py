"""Fixtures of the memory tests: the bundled example stream (`shuffle`), and a stream builder (`stream`):
a calibrated camera over a table (`occ4m.geometry.look_at`) and frames of labelled points."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from occ4m.geometry import look_at
from occ4m.schemas import CameraInfo, DetectionFrame

SHUFFLE = Path(__file__).resolve().parents[3] / "examples" / "shuffle.jsonl"


@dataclass
class Stream:
    """Frames at 10 Hz from a camera that may move; `frame(...)` appends one and returns it."""

    camera: CameraInfo = field(
        default_factory=lambda: look_at([0.0, -0.5, 0.6], [0.0, 0.0, 0.0]).to_camera("shoulder")
    )
    dt: float = 0.1
    frames: list[DetectionFrame] = field(default_factory=list)

    def frame(self, *objects: tuple[str, Sequence[float]]) -> DetectionFrame:
        k = len(self.frames)
        f = DetectionFrame(
            t=round(k * self.dt, 6),
            frame=k,
            camera=self.camera,
            detections=[{"label": label, "position": [float(v) for v in p]} for label, p in objects],
        )
        self.frames.append(f)
        return f

    def move_camera(self, dx: float = 0.0, dy: float = 0.0) -> None:
        T = np.asarray(self.camera.world_to_camera)
        center = -T[:, :3].T @ T[:, 3] + np.array([dx, dy, 0.0])
        T[:, 3] = -T[:, :3] @ center
        self.camera = self.camera.model_copy(update={"world_to_camera": T.tolist()})


@pytest.fixture
def stream() -> Stream:
    return Stream()


@pytest.fixture(scope="session")
def shuffle() -> list[bytes]:
    """`examples/shuffle.jsonl`: three cubes hidden under three covers that are then shuffled, one JSON
    DetectionFrame a line."""
    return [line.encode() for line in SHUFFLE.read_text().splitlines() if line.strip()]
