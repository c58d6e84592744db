"""Simulated task suite on the CPU (issue 3): rendering cost per 224x224 frame, low-poly vs stock Panda
visuals, and the time to record an observation phase.

`render` times one camera image (the shoulder camera: scene render update, capture, read-back) and one full
recorded frame (shoulder + wrist RGB, shoulder segmentation, as `occ4m record` does), over the frames of a T1
observation phase. `record` times `record_episode` per episode (env built once per task, not counted) and
extrapolates the paper's 8 conditions x 50 seeds from the median. Medians throughout.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from typing import Any

import numpy as np

from occ4m.sim.envs.render import read_camera
from occ4m.sim.record import make_env, parse_seeds, parse_tasks, record_episode
from occ4m.sim.tasks import TASKS


def _shoulder_image(u: Any) -> np.ndarray:
    u.scene.update_render(update_sensors=True, update_human_render_cameras=False)
    cam = u.scene.sensors["shoulder"]
    cam.capture()
    rgb: np.ndarray = read_camera(u.scene, cam, segmentation=False)[0]
    return rgb


def bench_render(lowpoly: bool, frames: int) -> dict[str, float]:
    t0 = time.perf_counter()
    env = make_env("T1", lowpoly=lowpoly)
    env.reset(seed=0)
    build_s = time.perf_counter() - t0
    u = env.unwrapped
    n = u.num_frames
    u.set_frame(0)
    _shoulder_image(u)  # warm-up (shader compilation, first upload)
    u.render_frame(segmentation=("shoulder",))
    image_ms, frame_ms = [], []
    for k in range(frames):
        u.set_frame(k % n)
        t0 = time.perf_counter()
        rgb = _shoulder_image(u)
        t1 = time.perf_counter()
        u.render_frame(segmentation=("shoulder",))
        t2 = time.perf_counter()
        image_ms.append((t1 - t0) * 1e3)
        frame_ms.append((t2 - t1) * 1e3)
    assert rgb.std() > 5, "blank render"
    env.close()
    return {
        "image_ms": float(np.median(image_ms)),
        "frame_ms": float(np.median(frame_ms)),
        "build_s": build_s,
    }


def bench_record(tasks: list[str], seeds: list[int]) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for task in tasks:
            t0 = time.perf_counter()
            env = make_env(task, lowpoly=True)
            build_s = time.perf_counter() - t0
            times = []
            for seed in seeds:
                t0 = time.perf_counter()
                record_episode(env, task, seed, tmp)
                times.append(time.perf_counter() - t0)
            env.close()
            out[task] = (float(np.median(times)), build_s)
            print(f"  recorded {task} x {len(seeds)}", file=sys.stderr, flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20, help="frames timed per visual mode")
    parser.add_argument("--tasks", default="all")
    parser.add_argument("--seeds", default="0-1", help="seeds recorded per task")
    args = parser.parse_args()

    print(
        "| Panda visuals | shoulder image median (ms) | recorded frame, 2 cameras + shoulder seg. (ms) | env build (s) |"
    )
    print("|---|---:|---:|---:|")
    for lowpoly in (True, False):
        r = bench_render(lowpoly, args.frames)
        name = "low-poly (collision meshes)" if lowpoly else "stock (textured .glb)"
        print(f"| {name} | {r['image_ms']:.1f} | {r['frame_ms']:.1f} | {r['build_s']:.1f} |", flush=True)

    tasks = parse_tasks(args.tasks)
    seeds = parse_seeds(args.seeds)
    rec = bench_record(tasks, seeds)
    print()
    print(f"| task | s per recorded episode (median of {len(seeds)}, low-poly) | env build (s) |")
    print("|---|---:|---:|")
    for task in tasks:
        med, build = rec[task]
        print(f"| {task} | {med:.2f} | {build:.1f} |")
    per_task = {t: rec[t][0] for t in tasks}
    if set(tasks) == set(TASKS):
        total = sum(50 * per_task[t] + rec[t][1] for t in tasks)
        print(
            f"\n8 conditions x 50 seeds, one process (extrapolated from the medians, env builds included): "
            f"{total / 60:.1f} min"
        )


if __name__ == "__main__":
    main()
