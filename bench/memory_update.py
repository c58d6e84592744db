"""Memory update latency at 10, 100 and 1,000 tracks spread over several classes (issue 2, paper App. A).

Each scene holds N objects on a 25 cm grid, split over 5 classes; every frame detects 90 % of them with
2 mm noise (the rest are missed, which exercises the miss/visibility path), all drifting 1 mm per frame.
`step` is the association update alone (the paper's 0.04 ms figure); `update` adds building the snapshot,
`json` serialising it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from occ4m.memory.tracker import Memory
from occ4m.schemas import CameraInfo, DetectionFrame

CLASSES = ["red cube", "green cube", "blue cube", "yellow marker", "grey cover"]
CAMERA = CameraInfo(
    name="shoulder",
    width=224,
    height=224,
    K=[[112.0, 0.0, 112.0], [0.0, 112.0, 112.0], [0.0, 0.0, 1.0]],
    world_to_camera=[[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 3.0]],
)


def scene_frames(n: int, frames: int, seed: int = 0) -> list[DetectionFrame]:
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(0.25 * (i % side), 0.25 * (i // side), 0.02) for i in range(n)])
    labels = [CLASSES[i % len(CLASSES)] for i in range(n)]
    out = []
    for k in range(frames):
        seen = rng.random(n) > 0.1 if k > 0 else np.ones(n, bool)
        pts = grid + [0.001 * k, 0.0, 0.0] + rng.normal(0, 0.002, (n, 3)) * [1, 1, 0]
        dets = [{"label": labels[i], "position": pts[i].tolist()} for i in range(n) if seen[i]]
        out.append(DetectionFrame(t=0.1 * k, frame=k, camera=CAMERA, detections=dets))
    return out


def measure(n: int, frames: int) -> dict[str, float]:
    stream = scene_frames(n, frames)
    memory = Memory()
    memory.step(stream[0])
    step_ms, snap_ms, json_ms = [], [], []
    for f in stream[1:]:
        t0 = time.perf_counter()
        memory.step(f)
        t1 = time.perf_counter()
        snap = memory.snapshot()
        t2 = time.perf_counter()
        snap.model_dump_json()
        t3 = time.perf_counter()
        step_ms.append((t1 - t0) * 1e3)
        snap_ms.append((t2 - t1) * 1e3)
        json_ms.append((t3 - t2) * 1e3)
    assert len(memory) == n, f"tracking broke: {len(memory)} tracks for {n} objects"
    return {
        "step_median": float(np.median(step_ms)),
        "step_p90": float(np.percentile(step_ms, 90)),
        "update_median": float(np.median(np.add(step_ms, snap_ms))),
        "json_median": float(np.median(json_ms)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    print(
        "| tracks | step median (ms) | step p90 (ms) | step + snapshot median (ms) | snapshot JSON median (ms) |"
    )
    print("|---:|---:|---:|---:|---:|")
    for n in (10, 100, 1000):
        frames = args.frames if n < 1000 else max(args.frames // 3, 30)
        r = measure(n, frames)
        print(
            f"| {n} | {r['step_median']:.3f} | {r['step_p90']:.3f} | {r['update_median']:.3f} | {r['json_median']:.3f} |"
        )


if __name__ == "__main__":
    main()
