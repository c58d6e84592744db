"""Executor figures (issue 7, paper Section 2.3 / Appendix A): the cue update rate on the CPU excluding
rendering (goal >= 30 Hz; the paper reports 10.6 Hz), and the seconds per pick and per place in the sim.

Cue update: one live cycle on an already rendered shoulder frame (recorded T1 frames, cycled): perception
(offline detector + back-projection), the memory update, re-grounding the track target from the snapshot
(every cycle, the worst case; the executor does it every 0.8 s), reprojection (eq. 1) and drawing the ring.

Pick and place: T1 episodes resumed from their recordings' end state, the ground-truth plan (pick the red
cube's track, place at the green cube's last location) run by the motion-planning executor with live
perception and memory; wall-clock seconds on this machine and simulated seconds, medians over seeds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from occ4m.eval.episode import ground_truth_plan, make_env, nearest_track, resume, warm_memory
from occ4m.executor.binding import CueBinder
from occ4m.executor.core import Executor
from occ4m.executor.render import draw_ring
from occ4m.geometry import Calibration
from occ4m.recording import load_episode
from occ4m.schemas import CameraInfo, PlanStep, Target
from occ4m.sim.record import parse_seeds, record_many

ROOT = Path(__file__).resolve().parent.parent


def cue_rate(episode, cycles: int) -> dict[str, float]:
    perception, memory = warm_memory(episode)
    pick = episode.meta.ground_truth["transfers"][0]["pick"]
    track = nearest_track(memory.snapshot(), pick["label"], pick["position"])
    binder = CueBinder(0, PlanStep(skill="pick", target=Target(track_id=track)), chunk_s=0.0)
    images = episode.frames["shoulder_rgb"]
    cams = [CameraInfo.model_validate(episode.camera(i)) for i in range(len(images))]
    t = float(episode.frames["t"][-1])
    total, cue_only = [], []
    for k in range(cycles):
        i = k % len(images)
        t += 0.1
        t0 = time.perf_counter()
        frame = perception.perceive_frame(images[i], cams[i], t=t, frame=1000 + k)
        memory.step(frame)
        t1 = time.perf_counter()
        cue = binder.cue(t, 1000 + k, memory.snapshot(), Calibration.from_camera(cams[i]), "shoulder")
        draw_ring(images[i], cue.pixel)
        t2 = time.perf_counter()
        total.append(t2 - t0)
        cue_only.append(t2 - t1)
    med, med_cue = statistics.median(total), statistics.median(cue_only)
    return {"cycle_ms": med * 1e3, "hz": 1 / med, "cue_ms": med_cue * 1e3, "cue_hz": 1 / med_cue}


def pick_and_place(episodes) -> list[dict[str, float]]:
    env = make_env("T1")
    rows = []
    # one untimed warm-up run: the first renders of a fresh env compile shaders
    for k, episode in enumerate(tqdm([episodes[0], *episodes], desc="pick+place", file=sys.stderr)):
        perception, memory = warm_memory(episode)
        plan = ground_truth_plan(episode, memory.snapshot())
        resume(env, episode)
        result = Executor(env, plan, memory, perception).execute()
        if k == 0:
            continue
        pick, place = result.steps[0], result.steps[1] if len(result.steps) > 1 else None
        rows.append(
            {
                "seed": episode.meta.seed,
                "success": float(result.success),
                "pick_wall": pick.wall_s,
                "pick_sim": pick.sim_s,
                "place_wall": place.wall_s if place else float("nan"),
                "place_sim": place.sim_s if place else float("nan"),
                "cue_updates": float(result.cue_updates),
            }
        )
    env.close()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0-4", help="T1 seeds for pick and place")
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--out", type=Path, default=ROOT / ".cache" / "bench-recordings")
    args = parser.parse_args()

    seeds = parse_seeds(args.seeds)
    paths = record_many(["T1"], seeds, args.out, jobs=1, progress=True)
    episodes = [load_episode(p) for p in paths]

    r = cue_rate(episodes[0], args.cycles)
    print("| cue update, CPU, no rendering | median (ms) | rate (Hz) |")
    print("|---|---:|---:|")
    print(f"| perception + memory + re-ground + reproject + ring | {r['cycle_ms']:.2f} | {r['hz']:.0f} |")
    print(f"| re-ground + reproject + ring alone | {r['cue_ms']:.3f} | {r['cue_hz']:.0f} |")
    print()
    rows = pick_and_place(episodes)
    med = {k: float(np.nanmedian([row[k] for row in rows])) for k in rows[0] if k != "seed"}
    ok = sum(int(row["success"]) for row in rows)
    print(f"| T1, {len(rows)} seeds ({ok} succeeded) | median wall (s) | median simulated (s) |")
    print("|---|---:|---:|")
    print(f"| pick | {med['pick_wall']:.2f} | {med['pick_sim']:.2f} |")
    print(f"| place | {med['place_wall']:.2f} | {med['place_sim']:.2f} |")
    print(f"\nmedian cue updates per episode: {med['cue_updates']:.0f}")


if __name__ == "__main__":
    main()
