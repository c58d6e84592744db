"""The object-centric 4D memory (paper Section 2.2, Appendix A).

A pool of persistent object tracks in the world frame. Per frame, detections are matched to tracks within
each semantic class by Hungarian assignment on planar distance, gated around a constant-velocity
prediction; unmatched detections open tracks with fresh ids; unmatched tracks are kept, count a miss and
keep their last detected pose. Track histories then yield appearance order (`first_seen`), motion events
and containment edges (`occ4m.memory.relations`). Given the same frames and config, every update and every
serialised snapshot is identical.

    memory = Memory(MemoryConfig())
    snapshot = memory.update(frame)
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np
from scipy.optimize import linear_sum_assignment

from occ4m.geometry import Calibration, project_points
from occ4m.memory.relations import Track, attach_to_cover, observe_motion, start_rest
from occ4m.schemas import DetectionFrame, EventKind, MemoryConfig, MemoryEvent, MemorySnapshot, ObjectRecord

#: Cost standing for "outside the gate" in the assignment; larger than any sum of gated distances.
_INFEASIBLE = 1e6
#: The event log kept for `events_since`; older events are dropped (their seq numbers are never reused).
EVENT_LOG_SIZE = 10_000


class FrameRejected(ValueError):
    """A frame that cannot be folded into the memory; the memory is left exactly as it was."""


class Memory:
    """Persistent object tracks, updated one DetectionFrame at a time."""

    def __init__(self, config: MemoryConfig | None = None) -> None:
        self.config = config or MemoryConfig()
        self._tracks: list[Track] = []
        self._by_id: dict[str, Track] = {}
        self._by_label: dict[str, list[Track]] = {}
        self._covers = frozenset(self.config.cover_labels)
        self._next_id = 0
        self._t: float | None = None
        self._frame: int | None = None
        self._events: deque[MemoryEvent] = deque(maxlen=EVENT_LOG_SIZE)
        self._next_seq = 0

    # -- reading -------------------------------------------------------------------------------------------

    @property
    def tracks(self) -> list[Track]:
        return list(self._tracks)

    @property
    def t(self) -> float | None:
        return self._t

    def events_since(self, seq: int = 0) -> list[MemoryEvent]:
        """Events with `seq >= seq`, oldest first (those still in the bounded log)."""
        return [e for e in self._events if e.seq >= seq]

    def snapshot(self) -> MemorySnapshot:
        """The JSON object history (DESIGN.md `MemorySnapshot`)."""
        return MemorySnapshot(t=self._t, frame=self._frame, objects=[_record(tr) for tr in self._tracks])

    def snapshot_json(self) -> bytes:
        """The snapshot serialised once, byte-identical for identical histories."""
        return self.snapshot().model_dump_json().encode()

    # -- writing -------------------------------------------------------------------------------------------

    def update(self, frame: DetectionFrame) -> MemorySnapshot:
        """Fold one frame into the memory and return the resulting snapshot."""
        self.step(frame)
        return self.snapshot()

    def step(self, frame: DetectionFrame) -> list[MemoryEvent]:
        """Fold one frame into the memory; returns the events it caused. Raises FrameRejected, unchanged."""
        points = self._checked_points(frame)
        t, cfg = frame.t, self.config
        events: list[MemoryEvent] = []

        by_label: dict[str, list[int]] = {}
        for i, det in enumerate(frame.detections):
            by_label.setdefault(det.label, []).append(i)

        matched: set[int] = set()
        for label in sorted(by_label.keys() | self._by_label.keys()):
            tracks = self._by_label.get(label, [])
            dets = by_label.get(label, [])
            pairs = self._associate(tracks, [points[i] for i in dets], t) if tracks and dets else []
            claimed = set()
            for ti, dj in pairs:
                track = tracks[ti]
                self._observe(track, points[dets[dj]], t, frame.frame, events)
                matched.add(id(track))
                claimed.add(dj)
            for dj, i in enumerate(dets):
                if dj not in claimed:
                    self._create(label, points[i], t, frame.frame, events)
                    matched.add(id(self._tracks[-1]))

        missed = [tr for tr in self._tracks if id(tr) not in matched]
        if missed:
            in_view = self._in_view([self._predict(tr, t) for tr in missed], frame)
            for track, seen in zip(missed, in_view, strict=True):
                newly_missing = track.misses == 0
                track.misses += 1
                track.state = "missing" if seen else "out_of_view"
                if newly_missing and seen and track.cover is None and track.label not in self._covers:
                    cover = attach_to_cover(track, self._cover_tracks(), cfg.containment_m)
                    if cover is not None:
                        self._emit(events, "containment", track, t, frame.frame, cover_id=cover.id)
        self._t, self._frame = t, frame.frame
        return events

    # -- internals -----------------------------------------------------------------------------------------

    def _checked_points(self, frame: DetectionFrame) -> list[np.ndarray]:
        """Validate the frame against the memory's state and config before anything changes."""
        if self._t is not None and frame.t < self._t:
            raise FrameRejected(f"time goes backwards: t={frame.t} after t={self._t}")
        allowed = self.config.labels
        if allowed is not None:
            unknown = sorted({d.label for d in frame.detections} - set(allowed))
            if unknown:
                raise FrameRejected(f"unknown labels {unknown}; this memory accepts {sorted(allowed)}")
        if self.config.coordinates == "world":
            return [np.array(d.position, dtype=np.float64) for d in frame.detections]
        w, h = frame.camera.width, frame.camera.height
        points = []
        for k, d in enumerate(frame.detections):
            if d.pixel is None:
                raise FrameRejected(f"detections[{k}] has no pixel, which image-plane coordinates need")
            points.append(np.array([d.pixel[0] / w, d.pixel[1] / h, 0.0]))
        return points

    def _predict(self, track: Track, t: float) -> np.ndarray:
        """Where the track should be at time t: its cover's pose if contained, else constant velocity."""
        if track.cover is not None:
            return track.cover.position
        dt = min(t - track.last_seen, self.config.prediction_horizon_s)
        return track.position + track.velocity * dt

    def _associate(self, tracks: list[Track], dets: list[np.ndarray], t: float) -> list[tuple[int, int]]:
        """Hungarian assignment on planar distance, gated at `gate_m` around each track's prediction."""
        gate = self.config.gate_m
        if len(tracks) == 1 and len(dets) == 1:
            p, d = self._predict(tracks[0], t), dets[0]
            return [(0, 0)] if np.hypot(p[0] - d[0], p[1] - d[1]) <= gate else []
        pred = np.array([self._predict(tr, t)[:2] for tr in tracks])
        obs = np.array([d[:2] for d in dets])
        cost = np.linalg.norm(pred[:, None, :] - obs[None, :, :], axis=2)
        gated = cost > gate
        cost[gated] = _INFEASIBLE
        rows, cols = linear_sum_assignment(cost)
        return [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if not gated[r, c]]

    def _observe(self, track: Track, p: np.ndarray, t: float, frame: int, events: list[MemoryEvent]) -> None:
        """A detection matched this track: the only way its `position` changes."""
        if track.misses == 0 and t > track.last_seen:
            track.velocity = (p - track.position) / (t - track.last_seen)
        else:
            track.velocity = np.zeros(3)  # constant velocity is estimated from consecutive detections only
        reappeared = track.misses > 0
        was_contained = track.cover is not None
        track.position = p
        track.last_seen = t
        track.misses = 0
        track.state = "visible"
        track.cover = None
        if reappeared or was_contained:
            self._emit(events, "reappearance", track, t, frame)
        change = observe_motion(track, p, t, self.config)
        if change is not None:
            self._emit(events, change, track, t, frame)

    def _create(self, label: str, p: np.ndarray, t: float, frame: int, events: list[MemoryEvent]) -> None:
        track = Track(id=f"obj-{self._next_id}", label=label, position=p, first_seen=t, last_seen=t)
        self._next_id += 1
        start_rest(track, p)
        self._tracks.append(track)
        self._by_id[track.id] = track
        self._by_label.setdefault(label, []).append(track)
        self._emit(events, "track_created", track, t, frame)

    def _cover_tracks(self) -> Iterable[Track]:
        for label in sorted(self._covers):
            yield from self._by_label.get(label, [])

    def _in_view(self, points: list[np.ndarray], frame: DetectionFrame) -> list[bool]:
        """Whether each predicted point lies in front of the frame's camera and inside its image."""
        pts = np.array(points)
        if self.config.coordinates == "image":
            inside = (pts[:, 0] >= 0) & (pts[:, 0] < 1) & (pts[:, 1] >= 0) & (pts[:, 1] < 1)
            return [bool(x) for x in inside]
        calib = Calibration.from_camera(frame.camera)
        pix, depth = project_points(pts, calib)
        with np.errstate(invalid="ignore"):
            inside = (
                (depth > 0)
                & (pix[:, 0] >= -0.5)
                & (pix[:, 0] < calib.width - 0.5)
                & (pix[:, 1] >= -0.5)
                & (pix[:, 1] < calib.height - 0.5)
            )
        return [bool(x) for x in inside]

    def _emit(
        self,
        events: list[MemoryEvent],
        kind: EventKind,
        track: Track,
        t: float,
        frame: int,
        cover_id: str | None = None,
    ) -> None:
        event = MemoryEvent.model_construct(
            seq=self._next_seq,
            kind=kind,
            t=t,
            frame=frame,
            track_id=track.id,
            label=track.label,
            position=_vec(track.position),
            cover_id=cover_id,
        )
        self._next_seq += 1
        self._events.append(event)
        events.append(event)


def _vec(p: np.ndarray) -> list[float]:
    return [round(float(x), 6) for x in p]


def _record(track: Track) -> ObjectRecord:
    cover = track.cover
    return ObjectRecord.model_construct(
        id=track.id,
        label=track.label,
        position=_vec(track.position),
        state=track.state,
        first_seen=track.first_seen,
        last_seen=track.last_seen,
        misses=track.misses,
        motion_events=[ev.to_schema() for ev in track.motion_events],
        contained_in=track.contained_in,
        inferred_position=_vec(cover.position) if cover is not None else None,
    )
