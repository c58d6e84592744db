"""The memory's tracks as a table of arrays, one row per persistent object (a `Track` of the paper)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

VISIBLE, MISSING, OUT_OF_VIEW = 0, 1, 2
STATE_NAMES = ("visible", "missing", "out_of_view")
NO_COVER = -1


@dataclass
class MotionRecord:
    """A motion event: onset time, the rest pose before it, and — once it has ended — its final pose and
    end time. While it lasts its current pose is the track's position."""

    start: float
    pre_motion_position: tuple[float, float, float]
    position: tuple[float, float, float] | None = None
    end: float | None = None


class TrackTable:
    """Rows are tracks in creation order; a row is never deleted, so `id` and row stay bound."""

    def __init__(self, capacity: int = 16) -> None:
        self.n = 0
        self.ids: list[str] = []
        self.labels: list[str] = []
        self.motion_events: list[list[MotionRecord]] = []
        self.cover_rows: list[int] = []  # rows of the tracks whose label is a cover label
        self.contained: set[int] = set()  # rows with a containment edge (`cover` != NO_COVER)
        self.pending: set[int] = set()  # contained rows whose edge waits for its cover to settle
        # uncertainty-aware: each contained row's probability per cover row (`cover` is the most probable)
        self.cover_p: dict[int, dict[int, float]] = {}
        self._alloc(capacity)

    def _alloc(self, capacity: int) -> None:
        def grow(old: np.ndarray | None, shape: tuple[int, ...], dtype: type, fill: object = 0) -> np.ndarray:
            new: np.ndarray = np.full(shape, fill, dtype=dtype)
            if old is not None:
                new[: self.n] = old[: self.n]
            return new

        get = self.__dict__.get
        self.position = grow(get("position"), (capacity, 3), np.float64)  # last detected pose
        self.velocity = grow(get("velocity"), (capacity, 3), np.float64)
        self.first_seen = grow(get("first_seen"), (capacity,), np.float64)
        self.last_seen = grow(get("last_seen"), (capacity,), np.float64)
        self.misses = grow(get("misses"), (capacity,), np.int64)
        self.state = grow(get("state"), (capacity,), np.int8)
        self.cover = grow(get("cover"), (capacity,), np.int64, NO_COVER)  # containment edge: row of the cover
        self.label_id = grow(get("label_id"), (capacity,), np.int64)
        self.is_cover = grow(get("is_cover"), (capacity,), np.bool_, False)
        self.rest_sum = grow(get("rest_sum"), (capacity, 3), np.float64)
        self.rest_count = grow(get("rest_count"), (capacity,), np.int64)
        self.moving = grow(get("moving"), (capacity,), np.bool_, False)
        self.still = grow(get("still"), (capacity,), np.int64)
        # uncertainty-aware: a resting track's detections in a row beyond the motion onset, since when, and the
        # rest pose they left (the onset is confirmed by `confirm_hits` of them)
        self.departed = grow(get("departed"), (capacity,), np.int64)
        self.departed_t = grow(get("departed_t"), (capacity,), np.float64)
        self.departed_from = grow(get("departed_from"), (capacity, 3), np.float64)
        self.confirmed = grow(get("confirmed"), (capacity,), np.bool_, True)  # reported in `objects`
        self.run = grow(get("run"), (capacity,), np.int64)  # a tentative track's consistent detections
        self.yaw = grow(get("yaw"), (capacity,), np.float64, np.nan)  # last measured heading (NaN: none)
        self.settled = grow(get("settled"), (capacity,), np.bool_, False)  # confirmed, last step still
        self.capacity = capacity

    def add(
        self,
        track_id: str,
        label: str,
        label_id: int,
        is_cover: bool,
        p: np.ndarray,
        t: float,
        confirmed: bool = True,
    ) -> int:
        if self.n == self.capacity:
            self._alloc(2 * self.capacity)
        i = self.n
        self.n += 1
        self.ids.append(track_id)
        self.labels.append(label)
        self.motion_events.append([])
        self.position[i] = p
        self.velocity[i] = 0.0
        self.first_seen[i] = self.last_seen[i] = t
        self.misses[i] = 0
        self.state[i] = VISIBLE
        self.cover[i] = NO_COVER
        self.label_id[i] = label_id
        self.is_cover[i] = is_cover
        self.confirmed[i] = confirmed
        self.run[i] = 1
        self.yaw[i] = np.nan
        self.settled[i] = False
        if is_cover:
            self.cover_rows.append(i)
        self.start_rest(i)
        return i

    def start_rest(self, i: int) -> None:
        self.rest_sum[i] = self.position[i]
        self.rest_count[i] = 1
        self.moving[i] = False
        self.still[i] = 0
        self.departed[i] = 0
