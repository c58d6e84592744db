"""`occ4m perceive DIR --out OUTDIR [--config CFG.json]`: run perception over recorded episodes.

Writes one DetectionFrame stream `OUTDIR/<task>_<seed>.jsonl` per episode found in DIR (or for DIR itself
when it is one episode), which `occ4m memory replay` folds into a memory: the offline loop. An episode that
cannot be read or perceived, and a frame the detector refuses, is reported on stderr and skipped; the
others are written. Exit status: 0, 3 if any episode or frame was skipped, 2 for unusable arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tqdm import tqdm

from occ4m.perception.config import PerceptionConfig, load_config
from occ4m.perception.detector import Detector
from occ4m.perception.episodes import perceive_episode, perception_for
from occ4m.perception.pipeline import build_detector
from occ4m.recording import list_episodes, load_episode

EXIT_SKIPPED = 3


def _episodes(root: Path, tasks: set[str] | None) -> list[Path]:
    found = [root] if (root / "episode.json").is_file() else list_episodes(root)
    if tasks:
        found = [p for p in found if p.name.rsplit("_", 1)[0] in tasks]
    return found


def perceive_dir(
    root: Path,
    out: Path,
    config: PerceptionConfig,
    *,
    camera: str = "shoulder",
    tasks: set[str] | None = None,
    progress: bool = True,
    detector: Detector | None = None,
) -> tuple[list[Path], list[str]]:
    """Perceive every episode under `root` into `out`; (streams written, problems reported)."""
    out.mkdir(parents=True, exist_ok=True)
    detector = detector if detector is not None else build_detector(config)  # once: SAM 3 loads weights
    written: list[Path] = []
    problems: list[str] = []
    episodes = _episodes(root, tasks)
    bar = tqdm(episodes, desc="perceive", unit="episode", disable=not progress, file=sys.stderr)
    for path in bar:
        bar.set_postfix_str(path.name)
        try:
            episode = load_episode(path)
            perception = perception_for(episode, config, detector)
            name = f"{episode.meta.task}_{episode.meta.seed}"
            target = out / f"{name}.jsonl"
            tmp = target.with_suffix(".jsonl.part")

            def bad_frame(frame: int, why: str, _name: str = name) -> None:
                problems.append(f"{_name} frame {frame}: {why}")

            with open(tmp, "w") as f:
                for df in perceive_episode(episode, perception, camera, on_bad_frame=bad_frame):
                    f.write(df.model_dump_json(exclude_none=True) + "\n")
            os.replace(tmp, target)
            written.append(target)
        except Exception as exc:  # one bad episode must not stop the others
            problems.append(
                f"{path.name}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            )
    bar.close()
    return written, problems


def perceive_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="occ4m perceive", description=__doc__.split("\n\n")[0])
    parser.add_argument("dir", type=Path, help="folder of recorded episodes (occ4m record), or one episode")
    parser.add_argument("--out", type=Path, required=True, help="folder for the <task>_<seed>.jsonl streams")
    parser.add_argument("--config", type=Path, help="PerceptionConfig JSON (all keys optional)")
    parser.add_argument("--camera", default="shoulder", help="camera to perceive (default: shoulder)")
    parser.add_argument("--tasks", help="only these tasks, e.g. T1,T4")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except ValueError as exc:
        print(f"occ4m perceive: {exc}", file=sys.stderr)
        return 2
    if not args.dir.is_dir():
        print(f"occ4m perceive: no such folder: {args.dir}", file=sys.stderr)
        return 2
    tasks = {t.strip() for t in args.tasks.split(",") if t.strip()} if args.tasks else None
    try:
        written, problems = perceive_dir(
            args.dir, args.out, config, camera=args.camera, tasks=tasks, progress=not args.no_progress
        )
    except (OSError, ValueError, ImportError) as exc:  # the detector or the output folder is unusable
        print(f"occ4m perceive: {exc}", file=sys.stderr)
        return 2
    for problem in problems:
        print(f"occ4m perceive: skipped {problem}", file=sys.stderr)
    print(f"occ4m perceive: wrote {len(written)} stream(s) to {args.out}", file=sys.stderr)
    if not written and not problems:
        print(f"occ4m perceive: no episodes found in {args.dir}", file=sys.stderr)
        return 2
    return EXIT_SKIPPED if problems else 0
