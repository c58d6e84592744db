"""Facts induced from track histories (paper Section 2.2): motion events and containment edges.

Appearance order needs no code of its own: it is `first_seen`. The functions here work on the track table
(`occ4m.memory.table.TrackTable`) for a batch of tracks at once, so the cost of a frame stays flat in the
number of tracks; the per-event Python work happens only when an event actually starts or ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from occ4m.schemas import MemoryConfig

if TYPE_CHECKING:
    from occ4m.memory.table import TrackTable

IntArray = np.ndarray


@dataclass
class MotionRecord:
    """A motion event: onset time, the rest pose before it, and — once it has ended — its final pose and
    end time. While it lasts its current pose is the track's position."""

    start: float
    pre_motion_position: tuple[float, float, float]
    position: tuple[float, float, float] | None = None
    end: float | None = None


def observe_motion(
    table: TrackTable, idx: IntArray, p: np.ndarray, previous: np.ndarray, t: float, config: MemoryConfig
) -> tuple[list[int], list[int]]:
    """Fold new detections `p` of tracks `idx` (already stored as their positions) into their motion history.

    The rest pose is the mean of the detections within `rest_m` of it, which averages detection noise out.
    Onset: a track departs its rest pose by more than `motion_onset_m`. A moving track comes to rest after
    `rest_frames` consecutive detections each within `rest_m` of the previous one (`previous`); its new
    rest pose starts there, so a later departure opens a new event. Returns (onsets, ends) as track indices.
    """
    moving = table.moving[idx]
    resting_idx, resting_p = idx[~moving], p[~moving]
    rest = table.rest_sum[resting_idx] / table.rest_count[resting_idx, None]
    departure = np.linalg.norm(resting_p - rest, axis=1)
    onset = departure > config.motion_onset_m
    settle = departure <= config.rest_m  # detections of an object starting to move do not bias its rest pose
    table.rest_sum[resting_idx[settle]] += resting_p[settle]
    table.rest_count[resting_idx[settle]] += 1
    onsets = resting_idx[onset].tolist()
    for i, pre in zip(onsets, rest[onset].tolist(), strict=True):
        table.motion_events[i].append(MotionRecord(start=t, pre_motion_position=(pre[0], pre[1], pre[2])))
    table.moving[resting_idx[onset]] = True
    table.still[resting_idx[onset]] = 0

    moving_idx = idx[moving]
    step = np.linalg.norm(p[moving] - previous[moving], axis=1)
    still = np.where(step < config.rest_m, table.still[moving_idx] + 1, 0)
    table.still[moving_idx] = still
    ends = moving_idx[still >= config.rest_frames].tolist()
    for i in ends:
        event = table.motion_events[i][-1]
        x, y, z = table.position[i].tolist()
        event.position, event.end = (x, y, z), t
        table.start_rest(i)
    return onsets, ends


def nearest_cover(table: TrackTable, i: int, covers: IntArray, radius: float) -> int | None:
    """Containment: the nearest cover track within `radius` (planar) of track i's last pose, if any."""
    covers = covers[covers != i]
    if covers.size == 0:
        return None
    d = np.hypot(*(table.position[covers, :2] - table.position[i, :2]).T)
    k = int(np.argmin(d))
    return int(covers[k]) if d[k] <= radius else None
