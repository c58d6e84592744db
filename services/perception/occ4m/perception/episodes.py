"""Perception over recorded episodes (`occ4m perceive`): one DetectionFrame stream per episode.

An episode (`occ4m.recording`) carries the vocabulary, the objects' heights and the support height the
ray-plane back-projection needs; `perception_for` builds the matching `Perception`, `perceive_episode`
runs it over every frame of one camera. A frame the core refuses (`ImageError`, an invalid calibration)
is reported through `on_bad_frame` and skipped, never raised.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from statistics import median

from pydantic import ValidationError

from occ4m.perception.config import PerceptionConfig
from occ4m.perception.detector import Detector, ImageError
from occ4m.perception.pipeline import Perception
from occ4m.recording import Episode
from occ4m.schemas import CameraInfo, DetectionFrame
from occ4m.validation import explain


def object_heights(episode: Episode) -> dict[str, float]:
    """Label -> the centre height above the support of that class's objects (median when several)."""
    by_label: dict[str, list[float]] = {}
    for obj in episode.meta.objects:
        by_label.setdefault(obj.label, []).append(float(obj.height_m))
    return {label: float(median(hs)) for label, hs in by_label.items()}


def perception_for(
    episode: Episode, config: PerceptionConfig | None = None, detector: Detector | None = None
) -> Perception:
    """A Perception for one episode: its vocabulary and object heights, and its support height unless
    the config sets one."""
    config = config or PerceptionConfig()
    if "support_z" not in config.model_fields_set:
        config = config.model_copy(update={"support_z": float(episode.meta.support_z)})
    return Perception(
        config,
        vocabulary=episode.meta.vocabulary,
        object_heights=object_heights(episode),
        detector=detector,
    )


def perceive_episode(
    episode: Episode,
    perception: Perception,
    camera: str = "shoulder",
    on_bad_frame: Callable[[int, str], None] | None = None,
) -> Iterator[DetectionFrame]:
    """The episode's DetectionFrame stream from one camera, frame by frame."""
    key = f"{camera}_rgb"
    if key not in episode.frames:
        raise ValueError(f"episode {episode.path.name} has no {camera!r} camera (no {key} array)")
    images = episode.frames[key]
    times = episode.frames["t"]
    for f in range(len(images)):
        try:
            info = CameraInfo.model_validate(episode.camera(f, camera))
            yield perception.perceive_frame(images[f], info, float(times[f]), f)
        except (ImageError, ValidationError) as exc:
            if on_bad_frame is not None:
                on_bad_frame(f, str(exc).splitlines()[0] if isinstance(exc, ImageError) else _first(exc))


def _first(exc: ValidationError) -> str:
    return f"invalid calibration: {explain(exc, whole='(camera)', limit=1)}"


def replay_detections(episode: Episode, camera: str = "shoulder") -> Iterator[tuple[int, DetectionFrame]]:
    """The memory viewer's "perception" replay source (entry point ``occ4m.replay_detections``): the
    episode's frames through the embedded defaults, numbered from 1."""
    for frame in perceive_episode(episode, perception_for(episode), camera):
        yield frame.frame + 1, frame
