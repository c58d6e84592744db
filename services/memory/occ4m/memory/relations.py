"""Facts induced from track histories (paper Section 2.2): motion events and containment edges.

Appearance order needs no code of its own: it is `first_seen`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from occ4m.schemas import MemoryConfig, MotionEvent, TrackState


@dataclass
class MotionRecord:
    """A motion event being recorded: onset time, rest pose before it, latest pose, end once at rest."""

    start: float
    pre_motion_position: np.ndarray
    position: np.ndarray
    end: float | None = None

    def to_schema(self) -> MotionEvent:
        return MotionEvent.model_construct(
            start=self.start,
            pre_motion_position=[round(float(x), 6) for x in self.pre_motion_position],
            position=[round(float(x), 6) for x in self.position],
            end=self.end,
        )


@dataclass(eq=False)
class Track:
    """One persistent object instance. `position` is its last detected pose and changes only on detection."""

    id: str
    label: str
    position: np.ndarray
    first_seen: float
    last_seen: float
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    misses: int = 0
    state: TrackState = "visible"
    cover: Track | None = None  # the containment edge: the cover this object vanished beneath
    motion_events: list[MotionRecord] = field(default_factory=list)
    # rest bookkeeping: the rest pose is the mean of the detections since the object last came to rest
    rest_sum: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rest_count: int = 0
    moving: bool = False
    still_count: int = 0

    @property
    def contained_in(self) -> str | None:
        return self.cover.id if self.cover is not None else None

    @property
    def rest_position(self) -> np.ndarray:
        return self.rest_sum / max(self.rest_count, 1)


def start_rest(track: Track, p: np.ndarray) -> None:
    track.rest_sum = p.copy()
    track.rest_count = 1
    track.moving = False
    track.still_count = 0


def observe_motion(
    track: Track, p: np.ndarray, t: float, config: MemoryConfig
) -> Literal["motion_onset", "motion_end"] | None:
    """Update the track's motion history with a new detection `p` (already stored as its position).

    The rest pose is the mean of the detections within `rest_m` of it, which averages detection noise out.
    Onset: the object departs its rest pose by more than `motion_onset_m`. The event then follows the
    object; it ends when `rest_frames` consecutive detections move less than `rest_m` each, and the object's
    new rest pose starts there, so a later departure opens a new event.
    """
    if not track.moving:
        rest = track.rest_position
        departure = float(np.linalg.norm(p - rest))
        if departure > config.motion_onset_m:
            track.motion_events.append(MotionRecord(start=t, pre_motion_position=rest, position=p.copy()))
            track.moving = True
            track.still_count = 0
            return "motion_onset"
        if departure <= config.rest_m:  # detections of an object starting to move do not bias its rest pose
            track.rest_sum = track.rest_sum + p
            track.rest_count += 1
        return None
    event = track.motion_events[-1]
    step = float(np.linalg.norm(p - event.position))
    event.position = p.copy()
    track.still_count = track.still_count + 1 if step < config.rest_m else 0
    if track.still_count >= config.rest_frames:
        event.end = t
        start_rest(track, p)
        return "motion_end"
    return None


def attach_to_cover(track: Track, covers: Iterable[Track], radius: float) -> Track | None:
    """Containment: a track that just went missing in view, within `radius` (planar) of a cover's pose,
    now lies beneath the nearest such cover. Returns the cover, or None."""
    best, best_d = None, radius
    for cover in covers:
        if cover is track:
            continue
        d = float(np.hypot(*(cover.position[:2] - track.position[:2])))
        if d <= best_d:
            best, best_d = cover, d
    track.cover = best
    return best
