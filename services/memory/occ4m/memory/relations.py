"""Facts induced from track histories (paper Section 2.2): motion events and containment edges.

Appearance order needs no code of its own: it is `first_seen`. The functions here work on the track table
(`occ4m.memory.table.TrackTable`) for a batch of tracks at once, so the cost of a frame stays flat in the
number of tracks; the per-event Python work happens only when an event actually starts or ends.
"""

from __future__ import annotations

import numpy as np

from occ4m.memory.table import MotionRecord, TrackTable
from occ4m.schemas import MemoryConfig

IntArray = np.ndarray


def observe_motion(
    table: TrackTable,
    idx: IntArray,
    p: np.ndarray,
    previous: np.ndarray,
    t: float,
    config: MemoryConfig,
    onset_hits: int = 1,
) -> tuple[list[int], list[int]]:
    """Fold new detections `p` of tracks `idx` (already stored as their positions) into their motion history.

    The rest pose is the mean of the detections within `rest_m` of it, which averages detection noise out.
    Onset: a track departs its rest pose by more than `motion_onset_m`. A moving track comes to rest after
    `rest_frames` consecutive detections each within `rest_m` of the previous one (`previous`); its new
    rest pose starts there, so a later departure opens a new event. With `onset_hits`
    > 1 an onset needs that many detections in a row beyond `motion_onset_m` (a miss between them pauses the
    row, a detection within it restarts it): one outlying detection (a false positive taken in a missed
    frame, a jitter's tail) moves no object. The event then starts at the first of them, from the rest pose
    it left. Returns (onsets, ends) as track indices.
    """
    moving = table.moving[idx]
    any_moving = bool(moving.any())
    rest_sum, rest_count = table.rest_sum[idx], table.rest_count[idx]
    rest = rest_sum / rest_count[:, None]
    departure = _norm(p - rest)
    onset = departure > config.motion_onset_m
    settle = departure <= config.rest_m  # an object starting to move does not bias its rest pose
    if any_moving:  # both rules are for resting tracks
        onset &= ~moving
        settle &= ~moving
    table.rest_sum[idx] = np.where(settle[:, None], rest_sum + p, rest_sum)
    table.rest_count[idx] = rest_count + settle
    start = None
    departed = table.departed[idx] if onset_hits > 1 else None
    if departed is not None and (onset.any() or departed.any()):  # a departure to count or to forget
        first = idx[onset & (departed == 0)]
        table.departed_t[first] = t
        table.departed_from[first] = rest[onset & (departed == 0)]
        departed = np.where(onset, departed + 1, 0)
        table.departed[idx] = departed
        onset = departed >= onset_hits
        start, rest = table.departed_t[idx], table.departed_from[idx]
    onsets = idx[onset].tolist()
    if onsets:
        starts = [t] * len(onsets) if start is None else start[onset].tolist()
        for i, s, pre in zip(onsets, starts, rest[onset].tolist(), strict=True):
            table.motion_events[i].append(MotionRecord(start=s, pre_motion_position=(pre[0], pre[1], pre[2])))
        table.moving[onsets] = True  # `still` is 0 already: a resting track's count is always 0
        table.departed[onsets] = 0
    if not any_moving:
        return onsets, []
    still = np.where(moving & (_norm(p - previous) < config.rest_m), table.still[idx] + 1, 0)
    table.still[idx] = still
    ends = idx[moving & (still >= config.rest_frames)].tolist()
    for i in ends:
        event = table.motion_events[i][-1]
        x, y, z = table.position[i].tolist()
        event.position, event.end = (x, y, z), t
        table.start_rest(i)
    return onsets, ends


def _norm(v: np.ndarray) -> np.ndarray:
    """Row lengths, as `np.linalg.norm(v, axis=1)` computes them, without its dispatch."""
    return np.sqrt(np.add.reduce(v * v, axis=1))


def nearest_covers(
    table: TrackTable, rows: list[int], radius: float, covers: list[int] | None = None
) -> list[int | None]:
    """Containment: for each of the tracks `rows` (none of them a cover), the nearest cover track within
    `radius` (planar) of its last pose, if any; among `covers` (rows of cover tracks) when given, else
    among all cover tracks."""
    covers = table.cover_rows if covers is None else covers
    if not covers or not rows:
        return [None] * len(rows)
    d = _cover_distances(table, rows, covers)
    nearest = d.argmin(axis=0)
    within = d.min(axis=0) <= radius
    return [covers[k] if ok else None for k, ok in zip(nearest.tolist(), within.tolist(), strict=True)]


def cover_distributions(
    table: TrackTable,
    rows: list[int],
    radius: float,
    covers: list[int],
    sigma: float,
    where: np.ndarray | None = None,
) -> list[tuple[int, dict[int, float]] | None]:
    """Containment as a distribution: for each of the tracks `rows`, the nearest of the cover tracks
    `covers` within `radius` (planar) of its last pose, as `nearest_covers` finds it, and the probability
    of each cover within `radius` that the object is under it. Each cover's last detection and the
    object's are taken to scatter by `sigma` about one place, so their planar offset d has a spread of
    sqrt(2) x sigma: p ~ exp(-d^2 / (4 sigma^2)). `where`: the tracks' places to measure from (planar,
    one row per track; default their last poses). None where no cover is within `radius`."""
    if not covers or not rows:
        return [None] * len(rows)
    d = _cover_distances(table, rows, covers, where)
    out: list[tuple[int, dict[int, float]] | None] = []
    for col in d.T:
        near = np.flatnonzero(col <= radius)
        if not near.size:
            out.append(None)
            continue
        sq = col[near] ** 2
        w = np.exp(-(sq - sq.min()) / (4.0 * sigma * sigma))
        p = (w / w.sum()).tolist()
        out.append(
            (covers[int(col.argmin())], {covers[k]: pk for k, pk in zip(near.tolist(), p, strict=True)})
        )
    return out


def _cover_distances(
    table: TrackTable, rows: list[int], covers: list[int], where: np.ndarray | None = None
) -> np.ndarray:
    """Planar distances (covers, rows) between the cover tracks' last poses and the tracks' (or `where`)."""
    cover_xy, xy = table.position[covers, :2], table.position[rows, :2] if where is None else where
    return np.asarray(np.hypot(cover_xy[:, 0, None] - xy[:, 0], cover_xy[:, 1, None] - xy[:, 1]))
