"""Perception: offline detector speed at 224x224 on one core, and planar error over recorded episodes (issue 4).

Speed: every recorded shoulder frame through `OfflineDetector.detect_all` with its episode's vocabulary,
and through the whole `Perception.perceive_frame` (detector, back-projection, DetectionFrame), pinned to
one CPU core with OpenCV single-threaded; frames/s is the median over passes, in CPU time of the process
(what one core delivers, whatever else the machine runs) and in wall-clock time. Accuracy: planar error of
every evaluable object-frame (resting, whole in view, nothing hovering over it; `occ4m.perception.scoring`)
against the episodes' `object_poses`, with misses and unexplained detections counted.

Recordings: `--recordings DIR` (e.g. made with `occ4m record --task all --seeds 2-9 --out DIR`); by
default the test cache `.cache/test-recordings/<newest>` that the session fixture `recordings` fills, or,
when there is none, two seeds of every task recorded once into `.cache/bench-recordings`.
Figure (`--figure`, default `out/bench/perception.png`): one frame per task, ground truth and detections.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from occ4m.geometry import Calibration, project_points
from occ4m.perception import OfflineDetector
from occ4m.perception.episodes import perceive_episode, perception_for
from occ4m.perception.scoring import object_views, score_episode
from occ4m.recording import Episode, list_episodes, load_episode
from occ4m.schemas import CameraInfo
from occ4m.sim.record import record_many

ROOT = Path(__file__).resolve().parents[1]


def default_recordings() -> Path | None:
    cache = ROOT / ".cache" / "test-recordings"
    found = sorted(
        (p for p in cache.glob("*") if p.is_dir() and list_episodes(p)), key=lambda p: p.stat().st_mtime
    )
    return found[-1] if found else None


def one_core() -> str:
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"core {core}"
    return "OpenCV single-threaded"


def speed(episodes: list[Episode], passes: int) -> dict[str, float]:
    det = OfflineDetector()
    jobs = []
    for ep in episodes:
        perception = perception_for(ep, detector=det)
        for f in range(ep.num_frames):
            cam = CameraInfo.model_validate(ep.camera(f))
            jobs.append((perception, ep.frames["shoulder_rgb"][f], cam, float(ep.frames["t"][f]), f))
    detect_fps, detect_wall_fps, frame_fps, frame_ms = [], [], [], []
    for _ in range(passes):
        c0, t0 = time.process_time(), time.perf_counter()
        for perception, rgb, _, _, _ in jobs:
            det.detect_all(rgb, perception.vocabulary)
        c1, t1 = time.process_time(), time.perf_counter()
        for perception, rgb, cam, t, f in jobs:
            s = time.process_time()
            perception.perceive_frame(rgb, cam, t, f)
            frame_ms.append((time.process_time() - s) * 1e3)
        c2 = time.process_time()
        detect_fps.append(len(jobs) / (c1 - c0))
        detect_wall_fps.append(len(jobs) / (t1 - t0))
        frame_fps.append(len(jobs) / (c2 - c1))
    return {
        "frames": len(jobs),
        "phrases": float(np.mean([len(p.vocabulary) for p, *_ in jobs])),
        "detect_fps": float(np.median(detect_fps)),
        "detect_wall_fps": float(np.median(detect_wall_fps)),
        "frame_fps": float(np.median(frame_fps)),
        "frame_ms_median": float(np.median(frame_ms)),
        "frame_ms_p90": float(np.percentile(frame_ms, 90)),
    }


def accuracy(episodes: list[Episode]) -> tuple[dict[str, list[float]], int, int, int]:
    det = OfflineDetector()
    errors: dict[str, list[float]] = {}
    missed = unexplained = evaluable = 0
    for ep in episodes:
        score = score_episode(ep, perceive_episode(ep, perception_for(ep, detector=det)))
        errors.setdefault(ep.meta.task, []).extend(score.errors)
        for f in score.frames:
            missed += len(f.missed)
            unexplained += len(f.unexplained)
            evaluable += len(f.errors) + len(f.missed)
    return errors, missed, unexplained, evaluable


def figure(episodes: list[Episode], path: Path) -> None:
    """One frame per task (its latest most crowded one), 3x upscaled: ground truth centres (green rings), detections
    (yellow crosses with their labels)."""
    det = OfflineDetector()
    tiles = []
    for task in dict.fromkeys(ep.meta.task for ep in episodes):
        ep = next(e for e in episodes if e.meta.task == task)
        counts = [sum(v.evaluable for v in object_views(ep, i)) for i in range(ep.num_frames)]
        f = ep.num_frames - 1 - int(np.argmax(counts[::-1]))  # the latest of the most crowded
        cam = CameraInfo.model_validate(ep.camera(f))
        frame = perception_for(ep, detector=det).perceive_frame(ep.frames["shoulder_rgb"][f], cam, 0.0, f)
        img = cv2.cvtColor(
            cv2.resize(ep.frames["shoulder_rgb"][f], None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST),
            cv2.COLOR_RGB2BGR,
        )
        for v in object_views(ep, f):
            if v.visible:
                cv2.circle(img, (round(3 * v.pixel[0]), round(3 * v.pixel[1])), 9, (60, 200, 60), 2)
        calib = Calibration.from_camera(cam)
        for d in frame.detections:
            pix, _ = project_points(np.asarray(d.position), calib)
            u, v = round(3 * pix[0, 0]), round(3 * pix[0, 1])
            cv2.drawMarker(img, (u, v), (0, 220, 255), cv2.MARKER_CROSS, 14, 2)
            cv2.putText(
                img, d.label, (u + 8, v - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
            )
        cv2.putText(
            img,
            f"{task}_{ep.meta.seed} frame {f}",
            (8, 20),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.6,
            (255, 255, 255),
            2,
        )
        tiles.append(img)
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + 4]) for i in range(0, len(tiles), 4)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))
    print(f"\nfigure: {path}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recordings", type=Path, default=None)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--figure", type=Path, default=ROOT / "out" / "bench" / "perception.png")
    args = parser.parse_args()
    folder = args.recordings or default_recordings()
    if folder is None:  # a fresh checkout: record two seeds of every task once (a few minutes)
        folder = ROOT / ".cache" / "bench-recordings"
        record_many(["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"], [0, 1], folder, jobs=2)
    if not list_episodes(folder):
        print(f"no recorded episodes in {folder} (occ4m record --task all --seeds 0-1 --out DIR)")
        return 1
    episodes = [load_episode(p) for p in list_episodes(folder)]
    where = one_core()
    print(f"recordings: {folder} ({len(episodes)} episodes); speed on {where}\n")

    s = speed(episodes, args.passes)
    print(
        "| 224x224 frames | phrases / frame | detector frames/s (CPU time) | detector frames/s (wall) | "
        "perceive_frame frames/s (CPU time) | perceive_frame ms median | p90 |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {s['frames']} | {s['phrases']:.1f} | {s['detect_fps']:.0f} | {s['detect_wall_fps']:.0f} | "
        f"{s['frame_fps']:.0f} | {s['frame_ms_median']:.2f} | {s['frame_ms_p90']:.2f} |"
    )

    errors, missed, unexplained, evaluable = accuracy(episodes)
    print("\n| task | object-frames | planar error median (mm) | p90 | p99 | max |")
    print("|---|---:|---:|---:|---:|---:|")
    everything = [e for v in errors.values() for e in v]
    for task, errs in [*errors.items(), ("all", everything)]:
        if not errs:
            continue
        mm = np.asarray(errs) * 1e3
        p50, p90, p99 = np.percentile(mm, [50, 90, 99])
        print(f"| {task} | {len(mm)} | {p50:.1f} | {p90:.1f} | {p99:.1f} | {mm.max():.1f} |")
    print(
        f"\nevaluable object-frames found within 2 cm: {evaluable - missed}/{evaluable}; "
        f"unexplained detections (false positives): {unexplained}"
    )
    figure(episodes, args.figure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
