"""Replay of a recorded episode for the memory viewer: every frame's MemorySnapshot, ready to scrub.

An episode is either a DetectionFrame stream (`.jsonl`, one frame per line) or a recording folder of
`occ4m record` (`DIR/<task>_<seed>/`, see `occ4m.recording`). The frames are folded once through a
fresh `Memory`, and the snapshot after each frame is kept serialised, so scrubbing to frame i is a lookup.
A recording folder brings its own camera images; its detections come from a `detections.jsonl` beside
`episode.json` when there is one, else from the perception core on the shoulder images (the offline
detector, when `occ4m.perception` is installed), else from the recorded ground truth (every object the
shoulder camera sees, at its true pose) — the replay names which one it used.

Plain Python and numpy: no HTTP here (`occ4m.memory.viewer` serves it).
"""

from __future__ import annotations

import bisect
import json
import threading
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import TypeAdapter

from occ4m.memory.stream import BadLine, parse_lines, read_stream
from occ4m.memory.tracker import FrameRejected, Memory
from occ4m.recording import load_episode
from occ4m.schemas import DetectionFrame, MemoryConfig, MemoryEvent

#: An episode longer than this is refused (a replay keeps one serialised snapshot per frame).
MAX_REPLAY_FRAMES = 50_000
#: A trail point is kept when the track moved at least this far (metres) since the previous kept point.
TRAIL_STEP_M = 0.005
#: Replays kept open at once; the least recently used is dropped first.
OPEN_REPLAYS = 4

_SNAPSHOT_JSON = TypeAdapter(dict[str, Any])

SOURCE_STREAM = "stream"
SOURCE_DETECTIONS_FILE = "detections.jsonl"
SOURCE_PERCEPTION = "perception"
SOURCE_GROUND_TRUTH = "ground truth"


class ReplayError(ValueError):
    """An episode that cannot be replayed; the message names the file and what is wrong with it."""


@dataclass
class EpisodeReplay:
    """The memory's history over one episode: snapshot, events and camera of every frame."""

    name: str
    source: str
    snapshots: list[bytes] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    frame_numbers: list[int] = field(default_factory=list)
    cameras: list[dict[str, Any] | None] = field(default_factory=list)
    events: list[MemoryEvent] = field(default_factory=list)
    event_index: list[int] = field(default_factory=list)  # replay index at which each event happened
    event_dicts: list[dict[str, Any]] = field(default_factory=list)  # the events as JSON, with that index
    rejected: list[str] = field(default_factory=list)
    #: per track: the replay indices at which a trail point was added, and those points [x, y]
    trails: dict[str, tuple[list[int], list[list[float]]]] = field(default_factory=dict)
    images: np.ndarray | None = None  # [N, H, W, 3] uint8, aligned with snapshots
    goal: str | None = None

    @property
    def n_frames(self) -> int:
        return len(self.snapshots)

    @classmethod
    def from_frames(
        cls,
        name: str,
        source: str,
        frames: Iterable[tuple[int, DetectionFrame | BadLine]],
        config: MemoryConfig | None = None,
    ) -> EpisodeReplay:
        """Fold (line number, frame) pairs through a fresh Memory; bad lines and refused frames are
        recorded in `rejected` and skipped, as `occ4m memory replay` does."""
        replay = cls(name=name, source=source)
        memory = Memory(config)
        last_trail: dict[str, tuple[float, float]] = {}
        for lineno, item in frames:
            if isinstance(item, BadLine):
                replay.rejected.append(str(item))
                continue
            try:
                events = memory.step(item)
            except FrameRejected as exc:
                replay.rejected.append(str(BadLine(lineno, str(exc))))
                continue
            if replay.n_frames >= MAX_REPLAY_FRAMES:
                raise ReplayError(f"{name}: more than {MAX_REPLAY_FRAMES} frames; cut the episode")
            index = replay.n_frames
            snap = memory.snapshot_dict()
            replay.snapshots.append(_SNAPSHOT_JSON.dump_json(snap))  # = memory.snapshot_json(), built once
            replay.times.append(item.t)
            replay.frame_numbers.append(item.frame)
            replay.cameras.append(item.camera.model_dump(mode="json"))
            replay.events.extend(events)
            replay.event_index.extend([index] * len(events))
            replay.event_dicts.extend({**e.model_dump(mode="json"), "index": index} for e in events)
            for obj in snap["objects"]:
                x, y = float(obj["position"][0]), float(obj["position"][1])
                prev = last_trail.get(obj["id"])
                if prev is None or np.hypot(x - prev[0], y - prev[1]) >= TRAIL_STEP_M:
                    ks, pts = replay.trails.setdefault(obj["id"], ([], []))
                    ks.append(index)
                    pts.append([round(x, 4), round(y, 4)])
                    last_trail[obj["id"]] = (x, y)
        if not replay.snapshots:
            reasons = "; ".join(replay.rejected[:3]) or "it is empty"
            raise ReplayError(f"{name}: no frame could be folded into the memory ({reasons})")
        return replay

    def frame_json(self, index: int, image_url: str | None = None) -> bytes:
        """Everything the viewer shows at replay index `index`, as JSON bytes (the snapshot is spliced in
        pre-serialised): snapshot, the events so far, trails so far, camera, times."""
        if not 0 <= index < self.n_frames:
            raise IndexError(f"frame index {index} outside 0..{self.n_frames - 1}")
        upto = bisect.bisect_right(self.event_index, index)
        trails = {}
        for tid, (ks, pts) in self.trails.items():
            n = bisect.bisect_right(ks, index)
            if n:
                trails[tid] = pts[:n]
        head = {
            "name": self.name,
            "source": self.source,
            "index": index,
            "n_frames": self.n_frames,
            "t": self.times[index],
            "frame": self.frame_numbers[index],
            "t_end": self.times[-1],
            "camera": self.cameras[index],
            "image": image_url if self.images is not None else None,
            "events": self.event_dicts[:upto],
            "trails": trails,
            "rejected": self.rejected[:20],
            "n_rejected": len(self.rejected),
            "goal": self.goal,
        }
        head_json = json.dumps(head, separators=(",", ":"))
        return head_json[:-1].encode() + b',"snapshot":' + self.snapshots[index] + b"}"

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": self.source,
            "n_frames": self.n_frames,
            "t_end": self.times[-1],
            "has_images": self.images is not None,
            "n_rejected": len(self.rejected),
            "goal": self.goal,
        }


# -- reading episodes --------------------------------------------------------------------------------------


def replay_stream(path: Path, config: MemoryConfig | None = None, name: str | None = None) -> EpisodeReplay:
    """Replay a DetectionFrame `.jsonl` stream."""
    try:
        return EpisodeReplay.from_frames(name or path.name, SOURCE_STREAM, read_stream(path), config)
    except OSError as exc:
        raise ReplayError(f"cannot read {path}: {exc.strerror}") from None


def replay_lines(name: str, data: bytes, config: MemoryConfig | None = None) -> EpisodeReplay:
    """Replay a DetectionFrame stream given as bytes (an uploaded `.jsonl`)."""

    return EpisodeReplay.from_frames(name, SOURCE_STREAM, parse_lines(data.splitlines()), config)


#: Entry-point group of the detection sources a recording folder can be replayed with: "perception" (the
#: perception core, registered by occ4m-perception) and "ground_truth" (registered by occ4m-sim). Each is a
#: callable (episode, camera) -> iterable of (frame number, DetectionFrame). The memory imports neither:
#: whatever is installed beside it is found through its distribution's metadata.
REPLAY_SOURCES = "occ4m.replay_detections"


def _replay_source(name: str) -> Any | None:
    found = entry_points(group=REPLAY_SOURCES, name=name)
    return next(iter(found)).load() if found else None


Detections = Literal["auto", "file", "perception", "ground_truth"]


def recording_frames(
    episode: Any, camera: str = "shoulder", detections: Detections = "auto"
) -> tuple[str, Iterable[tuple[int, DetectionFrame | BadLine]]]:
    """The memory's input for a loaded recording (`occ4m.recording.Episode`): (source name,
    (line or frame number, DetectionFrame) pairs). "auto" takes the first available of the folder's
    `detections.jsonl`, the perception core, the ground truth."""
    detections_file = Path(episode.path) / "detections.jsonl"
    if detections == "auto":
        if detections_file.is_file():
            detections = "file"
        else:
            detections = "perception" if _replay_source("perception") else "ground_truth"
    if detections == "file":
        if not detections_file.is_file():
            raise ReplayError(f"recording {episode.path} has no detections.jsonl")
        return SOURCE_DETECTIONS_FILE, read_stream(detections_file)
    source = _replay_source(detections)
    if source is None:
        raise ReplayError(f"no {detections!r} detection source is installed ({REPLAY_SOURCES} entry points)")
    name = SOURCE_PERCEPTION if detections == "perception" else SOURCE_GROUND_TRUTH
    return name, source(episode, camera)


def replay_recording(
    path: Path,
    config: MemoryConfig | None = None,
    name: str | None = None,
    camera: str = "shoulder",
    detections: Detections = "auto",
) -> EpisodeReplay:
    """Replay a recording folder of `occ4m record`. `detections` picks the memory's input: "auto" takes
    the first available of `detections.jsonl`, the perception core, the ground truth (module docstring)."""
    try:
        episode = load_episode(path)
    except (OSError, ValueError, KeyError) as exc:
        raise ReplayError(f"cannot load recording {path}: {exc}") from None
    if f"{camera}_rgb" not in episode.frames:
        raise ReplayError(f"recording {path} has no {camera!r} camera")
    name = name or path.name
    source, frames = recording_frames(episode, camera, detections)
    replay = EpisodeReplay.from_frames(name, source, frames, config)
    if len(replay.snapshots) == episode.num_frames:
        replay.images = episode.frames[f"{camera}_rgb"]
    replay.goal = episode.meta.goal
    return replay


# -- the catalogue the viewer offers ------------------------------------------------------------------------


class ReplayLibrary:
    """Episodes under a few root folders, opened by name only (never by a client-given path), and the
    replays opened so far (a few, least recently used dropped first). Thread-safe."""

    def __init__(
        self, roots: Iterable[Path] = (), config: MemoryConfig | None = None, detections: Detections = "auto"
    ) -> None:
        self.roots = [Path(r) for r in roots]
        self.config = config
        self.detections: Detections = detections
        self._open: OrderedDict[str, EpisodeReplay] = OrderedDict()
        self._lock = threading.Lock()
        self._uploads = 0

    def catalogue(self) -> dict[str, Path]:
        """name -> path of every stream (`*.jsonl`) and recording folder under the roots (one level deep);
        where two share a name, the first root wins."""
        found: dict[str, Path] = {}
        for root in self.roots:
            if root.is_file() and root.suffix == ".jsonl":
                found.setdefault(root.name, root)
                continue
            if (root / "episode.json").is_file():
                found.setdefault(root.name, root)
                continue
            if not root.is_dir():
                continue
            for p in sorted(root.glob("*.jsonl")) + sorted(root.glob("*/*.jsonl")):
                if p.name != "detections.jsonl":
                    found.setdefault(p.relative_to(root).as_posix(), p)
            for p in sorted(root.glob("*/episode.json")):
                found.setdefault(p.parent.relative_to(root).as_posix(), p.parent)
        return found

    def names(self) -> list[dict[str, Any]]:
        with self._lock:
            opened = dict(self._open)
        out = []
        for name, path in self.catalogue().items():
            out.append(
                {"name": name, "kind": "recording" if path.is_dir() else "stream", "open": name in opened}
            )
        out += [
            {"name": n, "kind": "upload", "open": True} for n, r in opened.items() if r.source == "upload"
        ]
        return out

    def get(self, name: str) -> EpisodeReplay:
        """The replay of episode `name`, replaying it on first use. KeyError for an unknown name."""
        with self._lock:
            if name in self._open:
                self._open.move_to_end(name)
                return self._open[name]
        path = self.catalogue().get(name)
        if path is None:
            raise KeyError(name)
        if path.is_dir():
            replay = replay_recording(path, self.config, name=name, detections=self.detections)
        else:
            replay = replay_stream(path, self.config, name=name)
        return self._keep(name, replay)

    def add_upload(self, filename: str, data: bytes) -> EpisodeReplay:
        with self._lock:
            self._uploads += 1
            name = f"upload-{self._uploads}:{Path(filename).name or 'stream.jsonl'}"
        replay = replay_lines(name, data, self.config)
        replay.source = "upload"
        return self._keep(name, replay)

    def _keep(self, name: str, replay: EpisodeReplay) -> EpisodeReplay:
        with self._lock:
            self._open[name] = replay
            self._open.move_to_end(name)
            while len(self._open) > OPEN_REPLAYS:
                self._open.popitem(last=False)
        return replay
