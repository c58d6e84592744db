"""Memory update latency at 10, 100 and 1,000 tracks spread over several classes (issue 2, paper App. A).

Each scene holds N objects on a 25 cm grid, split over 5 classes; every frame detects 90 % of them with
2 mm noise (the rest are missed, which exercises the miss/visibility path), all drifting 1 mm per frame.
`step` is the association update alone (the paper's 0.04 ms figure); `update` adds building the snapshot,
`json` serialising it.

`--against REV` (a git revision) also loads the memory core as it was at REV and steps both on the same
frames, alternating which goes first, so that both see the same machine load; it prints both and the
per-frame time ratio REV / now, and checks that every snapshot is byte-identical.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from occ4m.geometry import look_at
from occ4m.memory.tracker import Memory
from occ4m.schemas import DetectionFrame

CLASSES = ["red cube", "green cube", "blue cube", "yellow marker", "grey cover"]
#: 3 m above the origin, looking straight down, 224x224 with a 90 deg field of view
CAMERA = look_at([0.0, 0.0, 3.0], [0.0, 0.0, 0.0]).to_camera("shoulder")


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


CORE = ("tracker", "table", "relations")  # the modules of services/memory/occ4m/memory/ that `step` runs


def core_at(rev: str) -> type[Memory]:
    """`Memory` as it was at git revision `rev`, imported from a temporary package."""
    root = Path(__file__).resolve().parents[1]
    pkg = Path(tempfile.mkdtemp(prefix="memory_core_")) / f"core_{abs(hash(rev))}"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in CORE:
        source = subprocess.run(
            ["git", "show", f"{rev}:services/memory/occ4m/memory/{name}.py"],
            cwd=root,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        for other in CORE:
            source = source.replace(f"occ4m.memory.{other}", f"{pkg.name}.{other}")
        (pkg / f"{name}.py").write_text(source)
    sys.path.insert(0, str(pkg.parent))
    module = __import__(f"{pkg.name}.tracker", fromlist=["Memory"])
    return module.Memory


def compare(n: int, frames: int, before: type[Memory]) -> dict[str, float]:
    """Step `before` and the current core on the same frames, alternately first; per-frame times in ms."""
    stream = scene_frames(n, frames)
    old, new = before(), Memory()
    old.step(stream[0])
    new.step(stream[0])
    old_ms: list[float] = []
    new_ms: list[float] = []
    for k, f in enumerate(stream[1:]):
        for memory in (old, new) if k % 2 else (new, old):
            t0 = time.perf_counter()
            memory.step(f)
            (old_ms if memory is old else new_ms).append((time.perf_counter() - t0) * 1e3)
        assert old.snapshot_json() == new.snapshot_json(), f"snapshots differ at frame {f.frame}"
    return {
        "old_median": float(np.median(old_ms)),
        "old_p90": float(np.percentile(old_ms, 90)),
        "new_median": float(np.median(new_ms)),
        "new_p90": float(np.percentile(new_ms, 90)),
        "ratio": float(np.median(np.divide(old_ms, new_ms))),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--against", metavar="REV", help="also time the memory core of this git revision")
    args = parser.parse_args()
    if args.against:
        before = core_at(args.against)
        print(f"| tracks | step median, {args.against} (ms) | p90 | step median, now (ms) | p90 | ratio |")
        print("|---:|---:|---:|---:|---:|---:|")
        for n in (10, 100, 1000):
            r = compare(n, args.frames if n < 1000 else max(args.frames // 3, 30), before)
            print(
                f"| {n} | {r['old_median']:.3f} | {r['old_p90']:.3f} | {r['new_median']:.3f} | {r['new_p90']:.3f} "
                f"| {r['ratio']:.2f} |"
            )
        return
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
