"""Writes the hand-made DetectionFrame streams in this folder (deterministic; rerun to regenerate).

`shuffle.jsonl`: a red, a green and a blue cube are covered by three identical grey covers, which are then
shuffled along crossing arcs, with 3 mm detection noise; the memory must say which cover holds the red cube.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

CAMERA = {
    "name": "shoulder",
    "width": 224,
    "height": 224,
    "K": [[112.0, 0.0, 112.0], [0.0, 112.0, 112.0], [0.0, 0.0, 1.0]],
    # 0.5 m behind the table centre, 0.6 m up, looking at the origin (OpenCV convention)
    "world_to_camera": [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, -0.768221, -0.640184, 0.0],
        [0.0, 0.640184, -0.768221, 0.781025],
    ],
}


def shuffle_stream(seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    spots = np.array([(-0.15, 0.0, 0.03), (0.0, 0.0, 0.03), (0.15, 0.0, 0.03)])
    noise = lambda: rng.normal(0, 0.003, 3) * [1, 1, 0]  # noqa: E731
    frames: list[list[tuple[str, np.ndarray]]] = []
    frames += [[(c, spots[i] + noise()) for i, c in enumerate(["red cube", "green cube", "blue cube"])]] * 1
    frames += [
        [(c, spots[i] + noise()) for i, c in enumerate(["red cube", "green cube", "blue cube"])]
        for _ in range(4)
    ]
    frames += [[("grey cover", s + noise()) for s in spots] for _ in range(4)]
    perm, n = [2, 0, 1], 10
    for k in range(1, n + 1):
        s = k / n
        frames.append(
            [
                (
                    "grey cover",
                    (1 - s) * spots[i]
                    + s * spots[perm[i]]
                    + [0, 0.08 * (i - 1) * np.sin(np.pi * s), 0]
                    + noise(),
                )
                for i in range(3)
            ]
        )
    frames += [[("grey cover", spots[perm[i]] + noise()) for i in range(3)] for _ in range(3)]
    return [
        {
            "t": round(0.1 * k, 3),
            "frame": k,
            "camera": CAMERA,
            "detections": [
                {"label": lb, "position": np.round(p, 4).tolist(), "score": 0.9} for lb, p in dets
            ],
        }
        for k, dets in enumerate(frames)
    ]


if __name__ == "__main__":
    here = Path(__file__).parent
    (here / "shuffle.jsonl").write_text("".join(json.dumps(f) + "\n" for f in shuffle_stream()))
    print(here / "shuffle.jsonl")
