"""``occ4m demos``: cued atomic-skill demonstrations as a LeRobotDataset (paper App. A, "Unified executor").

    occ4m demos --tasks all --seeds 0-999 --out DIR --count-pick 700 --count-place 400

The paper's executor is a π0.5 checkpoint fine-tuned on atomic demonstrations collected in the task
environments, each frame showing the rendered target cue, with the skill word as the task. This module makes
that set with the motion-planning executor: per (task, seed) the observation phase is recorded (or taken from
the recordings folder), the memory warmed from it, the episode's ground-truth plan bound to its tracks and run
from the recording's end state with live simulator state feeding the memory (``occ4m.eval.e2e``'s
``StatePerception``), and every control step of a recorded skill becomes one frame of lerobot's
``LeRobotDataset`` (``create`` / ``add_frame`` / ``save_episode`` / ``finalize``; v3 layout, images as PNG):

- ``observation.images.shoulder``: the shoulder image with the cue ring drawn at the target's pixel
  (``occ4m.executor.draw_ring``, what the policy sees), ``observation.images.wrist``;
- ``observation.state``: the robot's joints [12] (base x, y, yaw; 7 arm joints; 2 fingers);
- ``action``: what the executor commanded at that step [11] (base x, y, yaw; 7 arm joints; gripper +1/-1),
  the rows ``occ4m.executor`` runs with ``run_actions``;
- ``target.point`` (world, m) and ``target.pixel`` (shoulder image; NaN where not in view): the cue;
- ``success``: 1 where the skill succeeded (only kept failures carry 0); ``task``: the skill word.

One episode per atomic skill, handed to lerobot when the skill has ended. Frame i pairs the observation taken after control step i-1 with the command of
step i, so a skill's first command (sent before any hook sees it) is not a frame. A failed skill is not
written unless ``--keep-failed``. Progress is kept in ``DIR/occ4m-demos.json`` beside lerobot's files: a rerun
continues where the last one stopped (a (task, seed) finished is skipped, the episodes already written of one
interrupted are not written again). The dataset is finalized on exit, also on SIGINT / SIGTERM; a run killed
harder leaves its last data file without its footer, and the rerun says so.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from occ4m import arguments
from occ4m.eval.e2e import StatePerception, executor_available
from occ4m.eval.episode import ground_truth_plan, make_env, resume, warm_memory
from occ4m.eval.harness import default_recordings
from occ4m.executor import Executor, StepResult, draw_ring
from occ4m.executor.pi05 import ACTION_NAMES, STATE_NAMES  # the features the π0.5 adapter serves
from occ4m.geometry import Calibration, reproject
from occ4m.recording import Episode, episode_dir, load_episode
from occ4m.schemas import PlanStep
from occ4m.sim.record import parse_seeds, parse_tasks, record_many

PROGRESS = "occ4m-demos.json"
RECORDED_SKILLS = ("pick", "place")  # the skills with a cued target the paper's executor learns
CAMERAS = ("shoulder", "wrist")


class DemosError(RuntimeError):
    """The output folder cannot take this run (it holds something else, or a dataset made otherwise)."""


def features(shapes: dict[str, tuple[int, int, int]]) -> dict[str, dict[str, Any]]:
    """The dataset's features for camera images of these (H, W, 3) shapes."""
    image = {"dtype": "image", "names": ["height", "width", "channels"]}
    out: dict[str, dict[str, Any]] = {
        f"observation.images.{cam}": {**image, "shape": tuple(shapes[cam])} for cam in CAMERAS
    }
    out["observation.state"] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES}
    out["action"] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    out["target.point"] = {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]}
    out["target.pixel"] = {"dtype": "float32", "shape": (2,), "names": ["u", "v"]}
    out["success"] = {"dtype": "int64", "shape": (1,), "names": None}
    return out


@dataclass
class Progress:
    """What ``DIR/occ4m-demos.json`` keeps: each written episode and each (task, seed) finished."""

    path: Path
    episodes: list[dict[str, Any]] = field(default_factory=list)
    done: list[list[Any]] = field(default_factory=list)

    @classmethod
    def load(cls, path: Path) -> Progress:
        data = json.loads(path.read_text())
        return cls(path, list(data["episodes"]), [list(d) for d in data["done"]])

    def save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"format": 1, "episodes": self.episodes, "done": self.done}, indent=1))
        os.replace(tmp, self.path)

    def written(self, task: str, seed: int, step: int) -> bool:
        return any((e["env_task"], e["seed"], e["step"]) == (task, seed, step) for e in self.episodes)

    def count(self, skill: str) -> int:
        return sum(e["skill"] == skill for e in self.episodes)


def check_out(out: Path) -> bool:
    """Whether `out` holds a dataset this command made (to continue); False when it is absent or empty;
    DemosError when it holds anything else."""
    if not out.exists():
        return False
    if not out.is_dir():
        raise DemosError(f"--out {out}: not a directory")
    if not any(out.iterdir()):
        return False
    if not (out / PROGRESS).is_file() or not (out / "meta" / "info.json").is_file():
        raise DemosError(
            f"--out {out}: holds something other than a dataset of occ4m demos ({PROGRESS} missing)"
        )
    return True


def open_dataset(out: Path, repo_id: str, fps: int, shapes: dict[str, tuple[int, int, int]]) -> Any:
    """lerobot's dataset at `out`: created when `out` is absent or empty, reopened to append when it is one
    this command made; DemosError for anything else."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if check_out(out):
        dataset = LeRobotDataset(repo_id, root=out)
        if dataset.fps != fps or set(dataset.features) < set(features(shapes)):
            raise DemosError(f"--out {out}: a dataset of other features or fps ({dataset.fps}) than this run")
        return dataset
    if out.exists():
        out.rmdir()  # lerobot creates the folder itself and refuses an existing one
    return LeRobotDataset.create(
        repo_id,
        fps=fps,
        features=features(shapes),
        root=out,
        use_videos=False,
        robot_type="occ4m_mobile_panda",
    )


class Recorder:
    """The executor's hooks that turn its control steps into lerobot frames (one episode per skill)."""

    def __init__(
        self, dataset: Any, progress: Progress, skills: dict[str, int | None], keep_failed: bool
    ) -> None:
        self.dataset, self.progress, self.skills, self.keep_failed = dataset, progress, skills, keep_failed
        self.task, self.seed = "", 0
        self.step: PlanStep | None = None
        self.index = -1
        self.pending: dict[str, Any] | None = None
        self.frames: list[
            dict[str, Any]
        ] = []  # the skill's frames, handed to lerobot once its outcome is known
        self.active = False

    def wanted(self, skill: str) -> bool:
        limit = self.skills.get(skill, 0)
        return skill in self.skills and (limit is None or self.progress.count(skill) < limit)

    def complete(self) -> bool:
        limits = list(self.skills.values())
        return all(n is not None for n in limits) and not any(self.wanted(s) for s in self.skills)

    def start(self, index: int, step: PlanStep) -> None:
        self.index, self.step, self.pending, self.frames = index, step, None, []
        self.active = self.wanted(step.skill) and not self.progress.written(self.task, self.seed, index)

    def observe(self, loop: Any) -> dict[str, Any]:
        """The observation now: both camera images (the cue ring on the shoulder one), the joints, the cue."""
        cam, shoulder = loop.render("shoulder")
        _, wrist = loop.render("wrist")
        point = np.full(3, np.nan)
        pixel = np.full(2, np.nan)
        if loop.binder is not None and loop.binder.world_point is not None:
            point = np.asarray(loop.binder.world_point, dtype=np.float64)
            projection = reproject(point, Calibration.from_camera(cam))
            if projection.visible:
                pixel = np.asarray(projection.pixel, dtype=np.float64)
        return {
            "observation.images.shoulder": draw_ring(
                shoulder, None if np.isnan(pixel).any() else pixel.tolist()
            ),
            "observation.images.wrist": wrist,
            "observation.state": np.asarray(loop.robot.qpos(), dtype=np.float32),
            "target.point": point.astype(np.float32),
            "target.pixel": pixel.astype(np.float32),
        }

    def on_control_step(self, loop: Any) -> None:
        if not self.active:
            return
        if self.pending is not None:
            action = np.concatenate([loop.base_cmd, loop.arm_cmd, [loop.gripper_cmd]]).astype(np.float32)
            assert self.step is not None
            self.frames.append({**self.pending, "action": action, "task": self.step.skill})
        self.pending = self.observe(loop)

    def end(self, result: StepResult) -> None:
        if not self.active:
            return
        self.active = False
        frames, self.frames, self.pending = self.frames, [], None
        if not frames or not (result.ok or self.keep_failed):
            return
        success = np.full(1, int(result.ok), np.int64)
        for frame in frames:
            self.dataset.add_frame({**frame, "success": success})
        index = self.dataset.meta.total_episodes
        self.dataset.save_episode()
        self.progress.episodes.append(
            {
                "episode_index": index,
                "env_task": self.task,
                "seed": self.seed,
                "step": self.index,
                "skill": result.skill,
                "ok": result.ok,
                "frames": len(frames),
            }
        )
        self.progress.save()


def _episodes(tasks: list[str], seeds: list[int], recordings: Path) -> Iterator[tuple[str, int, Episode]]:
    for task in tasks:
        for seed in seeds:
            record_many([task], [seed], recordings, progress=False)
            yield task, seed, load_episode(episode_dir(recordings, task, seed))


def make_demos(
    tasks: list[str],
    seeds: list[int],
    out: Path,
    skills: dict[str, int | None],
    recordings: Path,
    keep_failed: bool = False,
    repo_id: str = "occ4m/demos",
    progress_bar: bool = True,
) -> Progress:
    """Write (or continue) the dataset at `out`; returns its progress. `skills`: skill word -> how many
    episodes of it the dataset is to hold (None: as many as the seeds give)."""
    from tqdm import tqdm

    from occ4m.eval.lerobot_compat import import_lerobot

    check_out(out)  # before any work
    import_lerobot()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # the dataset is local: never ask the hub about it
    progress = Progress.load(out / PROGRESS) if (out / PROGRESS).is_file() else Progress(out / PROGRESS)
    bar = tqdm(
        total=len(tasks) * len(seeds), desc="demos", unit="seed", file=sys.stderr, disable=not progress_bar
    )
    dataset: Any = None
    recorder: Recorder | None = None
    envs: dict[str, Any] = {}
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        for task, seed, episode in _episodes(tasks, seeds, recordings):
            bar.update(1)
            if [task, seed] in progress.done:
                continue
            if recorder is not None and recorder.complete():
                break
            if task not in envs:
                for old in list(envs):
                    envs.pop(old).close()
                envs[task] = make_env(task)
            env = envs[task]
            if dataset is None:
                shapes = {
                    c: (episode.meta.cameras[c]["height"], episode.meta.cameras[c]["width"], 3)
                    for c in CAMERAS
                }
                dataset = open_dataset(
                    out, repo_id, round(1.0 / float(env.unwrapped.control_timestep)), shapes
                )
                if progress.episodes and len(progress.episodes) != dataset.meta.total_episodes:
                    raise DemosError(
                        f"--out {out}: {dataset.meta.total_episodes} episodes in the dataset but "
                        f"{len(progress.episodes)} in {PROGRESS} (a run killed while writing): start a new DIR"
                    )
                recorder = Recorder(dataset, progress, skills, keep_failed)
            assert recorder is not None
            _, memory = warm_memory(episode)  # live updates: simulator state
            plan = ground_truth_plan(episode, memory.snapshot())
            resume(env, episode)
            recorder.task, recorder.seed = task, seed
            executor = Executor(
                env, plan, memory, StatePerception(env, episode), on_step=recorder.on_control_step
            )
            executor.on_step_start.append(recorder.start)
            executor.on_step_end.append(recorder.end)
            executor.execute()
            progress.done.append([task, seed])
            progress.save()
            bar.set_postfix_str(" ".join(f"{s}={progress.count(s)}" for s in skills))
    finally:
        signal.signal(signal.SIGTERM, previous)
        bar.close()
        if dataset is not None:
            dataset.finalize()  # an interrupted skill's frames never reached lerobot's buffer
        for env in envs.values():
            env.close()
    return progress


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def parse_skills(text: str) -> list[str]:
    return arguments.names(RECORDED_SKILLS, "skill", every=None)(text)


def build_parser() -> arguments.ArgumentParser:
    ap = arguments.ArgumentParser(
        prog="occ4m demos", description="cued atomic-skill demonstrations as a LeRobotDataset (v3)"
    )
    ap.add_argument("--tasks", default="all", type=parse_tasks, help="T1,T1b,T1c,T2,T3,T4,T5,T6 or all")
    ap.add_argument("--seeds", required=True, type=parse_seeds, help="e.g. 0-999 or 0,3,7")
    ap.add_argument("--out", required=True, type=arguments.output_dir)
    ap.add_argument(
        "--skills", default="pick,place", type=parse_skills, help="the skills recorded: pick,place"
    )
    ap.add_argument("--count-pick", type=arguments.positive_int, default=None, help="stop at N pick episodes")
    ap.add_argument(
        "--count-place", type=arguments.positive_int, default=None, help="stop at M place episodes"
    )
    ap.add_argument("--keep-failed", action="store_true", help="write failed skills too (success = 0)")
    ap.add_argument("--recordings", type=arguments.output_dir, default=None, help="observation phases folder")
    ap.add_argument("--repo-id", default="occ4m/demos", help="the dataset's repo id (its name on a hub)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    why = executor_available()
    if why is not None:
        print(f"occ4m demos: the motion-planning executor cannot run here: {why}", file=sys.stderr)
        return 2
    counts = {"pick": args.count_pick, "place": args.count_place}
    skills = {s: counts.get(s) for s in args.skills}
    try:
        progress = make_demos(
            args.tasks,
            args.seeds,
            args.out,
            skills,
            args.recordings or default_recordings(),
            keep_failed=args.keep_failed,
            repo_id=args.repo_id,
            progress_bar=not args.no_progress,
        )
    except DemosError as exc:
        print(f"occ4m demos: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("occ4m demos: interrupted; the same command continues", file=sys.stderr)
        return 130
    summary = {s: progress.count(s) for s in skills}
    print(json.dumps({"out": str(args.out), "episodes": summary, "seeds_done": len(progress.done)}))
    missing = [s for s, n in skills.items() if n is not None and progress.count(s) < n]
    if missing:
        print(
            f"occ4m demos: the seeds gave fewer episodes than asked of {', '.join(missing)}", file=sys.stderr
        )
        return 1
    return 0
