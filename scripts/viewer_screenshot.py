"""Screenshot of the live memory viewer on a recorded episode (the picture in docs/viewer.md).

    .venv/bin/python -m occ4m record --task T4 --seeds 0 --out .cache/viewer-demo
    .venv/bin/python scripts/viewer_screenshot.py .cache/viewer-demo/T4_0 --detections ground_truth \
        --out docs/viewer.png

Serves the memory service's app (store + viewer) on a real uvicorn server, folds the episode's frames into
the store through perception (as the running loop does), publishes the last camera image, the rules
planner's plan for the episode's goal and the executor's cue for its first step (eq. 1 into that image),
then photographs the page in headless Chromium. `--replay` photographs the replay view at a frame instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from occ4m.geometry import Calibration, reproject
from occ4m.memory.api import create_app
from occ4m.memory.browser import CHROMIUM, headless_chromium
from occ4m.memory.service import HttpServer
from occ4m.memory.store import MemoryStore
from occ4m.memory.stream import BadLine
from occ4m.memory.viewer import ViewerHub, viewer_hook
from occ4m.memory.viewer_replay import Detections, ReplayLibrary, recording_frames
from occ4m.recording import load_episode
from occ4m.schemas import MemorySnapshot


def feed(
    store: MemoryStore, hub: ViewerHub, episode_dir: Path, upto: int | None, detections: Detections
) -> None:
    episode = load_episode(episode_dir)
    _, frames = recording_frames(episode, detections=detections)
    last = None
    for _, frame in frames:
        if isinstance(frame, BadLine):
            continue
        if upto is not None and frame.frame > upto:
            break
        store.ingest_frame(frame)
        last = frame
    if last is None:
        raise SystemExit(f"{episode_dir}: no frame could be folded in")
    k = last.frame
    hub.publish_camera(
        {"t": last.t, "frame": k, "camera": last.camera.model_dump(mode="json")},
        episode.frames["shoulder_rgb"][k],
    )
    snapshot = MemorySnapshot.model_validate_json(store.snapshot_json())
    try:  # the plan and its cue need the planner and the executor: without them, the memory alone
        from occ4m.executor.binding import resolve
        from occ4m.planner.core import plan
    except ModuleNotFoundError:
        return
    the_plan = plan(episode.meta.goal, snapshot)
    hub.publish_plan(the_plan.model_copy(update={"goal": episode.meta.goal}))
    step = next((i for i, s in enumerate(the_plan.steps) if s.target is not None), None)
    if step is None:
        return
    target = the_plan.steps[step].target
    assert target is not None
    point = resolve(target, snapshot)
    seen = reproject(point, Calibration.from_camera(last.camera))
    hub.publish_cue(
        {
            "step": step,
            "skill": the_plan.steps[step].skill,
            "target": target.model_dump(exclude_none=True),
            "world_point": [float(x) for x in point],
            "pixel": [float(x) for x in seen.pixel] if seen.in_front else None,
            "in_view": seen.visible,
            "camera": last.camera.name,
            "t": last.t,
            "frame": k,
            "seq": 1,
        }
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("episode", type=Path, help="recording folder DIR/<task>_<seed>")
    parser.add_argument("--out", type=Path, default=Path("docs/viewer.png"))
    parser.add_argument("--frame", type=int, help="last frame to fold in (default: all)")
    parser.add_argument("--replay", action="store_true", help="photograph the replay view instead")
    parser.add_argument(
        "--detections",
        choices=["auto", "file", "perception", "ground_truth"],
        default="auto",
        help="the memory's input: the folder's detections.jsonl, perception, or the recorded ground truth",
    )
    parser.add_argument("--chromium", default=str(CHROMIUM))
    args = parser.parse_args(argv)
    store = MemoryStore()
    library = ReplayLibrary([args.episode.parent], detections=args.detections)
    app = create_app(store, on_startup=[viewer_hook(library)])
    hub: ViewerHub = app.state.viewer_hub
    feed(store, hub, args.episode, args.frame, args.detections)
    server = HttpServer(app, "127.0.0.1", 0)
    server.start()
    try:
        with headless_chromium(args.chromium) as ctx:
            page = ctx.new_page()
            url = f"http://127.0.0.1:{server.port}/viewer"
            if args.replay:
                index = "" if args.frame is None else f"&index={args.frame}"
                page.goto(f"{url}?episode={args.episode.name}{index}")
                page.wait_for_function("document.body.dataset.replayIndex !== undefined", timeout=60_000)
            else:
                page.goto(url)
                page.wait_for_function("document.body.dataset.snapshotFrame !== ''", timeout=30_000)
                page.wait_for_function("document.getElementById('camera-img').complete", timeout=30_000)
            page.wait_for_timeout(300)  # let the image decode before the picture is taken
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            print(f"{args.out}: {page.inner_text('#track-count')} tracks, {page.inner_text('#source')}")
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
