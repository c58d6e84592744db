"""Random table-top scenes as DetectionFrame streams, for fault, load and fuzz tests and benchmarks.

A fixed set of objects on a table in view of a fixed camera; some drift or get pushed now and then, each
detection is dropped with some probability, so a stream exercises association, misses, motion events and
track creation. Everything is drawn from the given numpy Generator.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from occ4m.geometry import look_at
from occ4m.schemas import DetectionFrame

LABELS = ("red cube", "green cube", "blue cube", "yellow cube", "grey cover")


def scene(
    rng: np.random.Generator,
    frames: int,
    *,
    objects: int = 6,
    dt: float = 0.01,
    drop: float = 0.15,
    push: float = 0.0,
    start_frame: int = 0,
) -> Iterator[DetectionFrame]:
    """`frames` frames at 1/dt Hz of `objects` objects on a 0.6 m x 0.4 m table (well apart, so the
    scene keeps a fixed number of tracks); each frame an object is pushed 2 cm along x with probability
    `push` (staying within 8 cm of its home) and each detection is dropped with probability `drop`."""
    camera = look_at([0.0, -0.6, 0.7], [0.0, 0.0, 0.0]).to_camera("shoulder")
    grid = np.array([(x, y) for x in (-0.25, 0.0, 0.25) for y in (-0.12, 0.12)])
    pos = np.zeros((objects, 3))
    pos[:, :2] = grid[rng.permutation(len(grid))[:objects] % len(grid)] + rng.uniform(
        -0.02, 0.02, (objects, 2)
    )
    pos[:, 2] = 0.02
    home = pos[:, 0].copy()
    labels = [LABELS[i % len(LABELS)] for i in range(objects)]
    for k in range(frames):
        moved = rng.random(objects) < push
        pos[moved, 0] += rng.choice([-0.02, 0.02], moved.sum())
        pos[:, 0] = np.clip(pos[:, 0], home - 0.08, home + 0.08)
        noise = rng.normal(0.0, 0.002, (objects, 3))
        keep = rng.random(objects) >= drop
        detections = [
            {"label": labels[i], "position": (pos[i] + noise[i]).round(5).tolist(), "score": 0.9}
            for i in np.flatnonzero(keep).tolist()
        ]
        yield DetectionFrame(
            t=round((start_frame + k) * dt, 6), frame=start_frame + k, camera=camera, detections=detections
        )
