"""The object-centric 4D memory (paper Section 2.2, Appendix A).

A pool of persistent object tracks in the world frame. Per frame, detections are matched to tracks within
each semantic class by Hungarian assignment on planar distance, gated around a constant-velocity
prediction; unmatched detections open tracks with fresh ids; unmatched tracks are kept, count a miss and
keep their last detected pose. Track histories then yield appearance order (`first_seen`), motion events
and containment edges (`occ4m.memory.relations`). Given the same frames and config, every update and every
serialised snapshot is identical.

    memory = Memory(MemoryConfig())
    snapshot = memory.update(frame)

The per-class assignments are solved together: pairs of different classes, and pairs outside the gate,
are never candidates, so the candidate graph splits into independent pieces. A piece with one track and
one detection is its own assignment; each larger piece is solved with scipy's `linear_sum_assignment`.
This is exactly per-class gated Hungarian assignment, at a cost that grows with the ambiguous pieces only.
"""

from __future__ import annotations

from collections import deque
from itertools import chain
from typing import Any

import numpy as np
from pydantic import TypeAdapter
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from occ4m.geometry import Calibration, project_points
from occ4m.memory.relations import nearest_covers, observe_motion
from occ4m.memory.table import MISSING, NO_COVER, OUT_OF_VIEW, STATE_NAMES, VISIBLE, TrackTable
from occ4m.schemas import CameraInfo, DetectionFrame, EventKind, MemoryConfig, MemoryEvent, MemorySnapshot
from occ4m.schemas.types import MAX_COORDINATE_M

#: Cost standing for "not a candidate" inside an ambiguous piece; exceeds any sum of gated distances.
_INFEASIBLE = 1e6
#: Above this many track x detection pairs, candidates come from a k-d tree instead of a dense matrix.
_DENSE_PAIRS = 4096
#: The event log kept for `events_since`; older events are dropped (their seq numbers are never reused).
EVENT_LOG_SIZE = 10_000

_JSON = TypeAdapter(dict[str, Any])
_EMPTY = np.zeros(0, np.int64)
#: Time steps (s) from which a velocity between two validated world points cannot overflow.
_SAFE_DT = 4 * MAX_COORDINATE_M / float(np.finfo(np.float64).max)


class FrameRejected(ValueError):
    """A frame that cannot be folded into the memory; the memory is left exactly as it was."""


class Memory:
    """Persistent object tracks, updated one DetectionFrame at a time."""

    def __init__(self, config: MemoryConfig | None = None) -> None:
        self.config = config or MemoryConfig()
        self._table = TrackTable()
        self._label_ids: dict[str, int] = {}
        self._covers = frozenset(self.config.cover_labels)
        self._allowed = frozenset(self.config.labels) if self.config.labels is not None else None
        self._t: float | None = None
        self._frame: int | None = None
        self._events: deque[MemoryEvent] = deque(maxlen=EVENT_LOG_SIZE)
        self._next_seq = 0
        self._camera_key: tuple[Any, ...] | None = None
        self._camera: tuple[Calibration, np.ndarray]

    # -- reading -------------------------------------------------------------------------------------------

    @property
    def t(self) -> float | None:
        return self._t

    def __len__(self) -> int:
        return self._table.n

    def events_since(self, seq: int = 0) -> list[MemoryEvent]:
        """Events with `seq >= seq`, oldest first (those still in the bounded log)."""
        return [e for e in self._events if e.seq >= seq]

    def snapshot_dict(self) -> dict[str, Any]:
        """The JSON object history as plain data, in docs/DESIGN.md's field order."""
        tb, n = self._table, self._table.n
        position = np.round(tb.position[:n], 6).tolist()
        first, last = tb.first_seen[:n].tolist(), tb.last_seen[:n].tolist()
        misses, state, cover = tb.misses[:n].tolist(), tb.state[:n].tolist(), tb.cover[:n].tolist()
        objects = []
        for i in range(n):
            events = []
            for ev in tb.motion_events[i]:
                now = position[i] if ev.position is None else [round(x, 6) for x in ev.position]
                pre = [round(x, 6) for x in ev.pre_motion_position]
                events.append({"start": ev.start, "pre_motion_position": pre, "position": now, "end": ev.end})
            c = cover[i]
            objects.append(
                {
                    "id": tb.ids[i],
                    "label": tb.labels[i],
                    "position": position[i],
                    "state": STATE_NAMES[state[i]],
                    "first_seen": first[i],
                    "last_seen": last[i],
                    "misses": misses[i],
                    "motion_events": events,
                    "contained_in": tb.ids[c] if c != NO_COVER else None,
                    "inferred_position": position[c] if c != NO_COVER else None,
                }
            )
        return {"t": self._t, "frame": self._frame, "objects": objects}

    def snapshot(self) -> MemorySnapshot:
        """The JSON object history (docs/DESIGN.md `MemorySnapshot`), validated."""
        return MemorySnapshot.model_validate(self.snapshot_dict())

    def snapshot_json(self) -> bytes:
        """The snapshot serialised once, byte-identical for identical histories (same bytes as
        `snapshot().model_dump_json()`)."""
        return _JSON.dump_json(self.snapshot_dict())

    # -- writing -------------------------------------------------------------------------------------------

    def update(self, frame: DetectionFrame) -> MemorySnapshot:
        """Fold one frame into the memory and return the resulting snapshot."""
        self.step(frame)
        return self.snapshot()

    def step(self, frame: DetectionFrame) -> list[MemoryEvent]:
        """Fold one frame into the memory; returns the events it caused. Raises FrameRejected, unchanged."""
        points, labels = self._checked(frame)
        cfg, tb, t, k = self.config, self._table, frame.t, frame.frame
        events: list[MemoryEvent] = []
        n, m = tb.n, len(labels)
        ids = self._label_ids
        det_label = [ids.setdefault(lb, len(ids)) for lb in labels]

        if n:
            ahead = np.minimum(t - tb.last_seen[:n], cfg.prediction_horizon_s)
            pred = tb.position[:n] + tb.velocity[:n] * ahead[:, None]
            if tb.contained:  # a contained object moves with its cover
                inside = sorted(tb.contained)
                pred[inside] = tb.position[tb.cover[inside]]
            rows, cols = self._associate(pred, tb.label_id[:n], points, det_label)
        else:
            rows = cols = _EMPTY
        if rows.size:
            self._observe(rows, points[cols], t, k, events)

        if rows.size < m:  # unmatched detections open tracks
            is_new = np.ones(m, bool)
            is_new[cols] = False
            created = [
                tb.add(f"obj-{tb.n}", labels[j], det_label[j], labels[j] in self._covers, points[j], t)
                for j in is_new.nonzero()[0].tolist()
            ]
            self._emit_many(events, "track_created", created, t, k)

        if rows.size < n:  # unmatched tracks are retained and record a miss
            missed = np.ones(n, bool)
            missed[rows] = False
            missed_idx = missed.nonzero()[0]
            seen = self._in_view(pred[missed_idx], frame)
            misses = tb.misses[missed_idx]
            tb.misses[missed_idx] = misses + 1
            tb.state[missed_idx] = np.where(seen, MISSING, OUT_OF_VIEW)
            if tb.cover_rows:
                # Containment starts at a track's first miss in view; a contained track has missed before.
                candidates = missed_idx[seen & (misses == 0) & ~tb.is_cover[missed_idx]].tolist()
                for i, c in zip(candidates, nearest_covers(tb, candidates, cfg.containment_m), strict=True):
                    if c is not None:
                        tb.cover[i] = c
                        tb.contained.add(i)
                        self._emit(events, "containment", i, t, k, cover_id=tb.ids[c])
        self._t, self._frame = t, k
        return events

    # -- internals -----------------------------------------------------------------------------------------

    def _checked(self, frame: DetectionFrame) -> tuple[np.ndarray, list[str]]:
        """Validate the frame against the memory's state and config before anything changes."""
        if self._t is not None and frame.t < self._t:
            raise FrameRejected(f"time goes backwards: t={frame.t} after t={self._t}")
        dets = frame.detections
        labels = [d.label for d in dets]
        if self._allowed is not None:
            unknown = sorted(set(labels) - self._allowed)
            if unknown:
                raise FrameRejected(f"unknown labels {unknown}; this memory accepts {sorted(self._allowed)}")
        if self.config.coordinates == "world":
            flat = chain.from_iterable([d.position for d in dets])  # each a validated [x, y, z]
            return np.fromiter(flat, np.float64, 3 * len(dets)).reshape(-1, 3), labels
        w, h = frame.camera.width, frame.camera.height
        points = np.zeros((len(dets), 3))
        for j, d in enumerate(dets):
            if d.pixel is None:
                raise FrameRejected(f"detections[{j}] has no pixel, which image-plane coordinates need")
            points[j, :2] = d.pixel[0] / w, d.pixel[1] / h
        return points, labels

    def _associate(
        self, pred: np.ndarray, track_label: np.ndarray, obs: np.ndarray, det_label: list[int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-class Hungarian assignment on planar distance, gated at `gate_m` around the predictions.
        Returns matched (track rows, detection columns)."""
        n, m = len(pred), len(obs)
        if n == 0 or m == 0:
            return _EMPTY, _EMPTY
        gate, labels = self.config.gate_m, np.array(det_label, np.int64)
        if n * m <= _DENSE_PAIRS:
            dist = np.hypot(pred[:, 0, None] - obs[:, 0], pred[:, 1, None] - obs[:, 1])
            r, c = np.nonzero((dist <= gate) & (track_label[:, None] == labels))
        else:
            pairs = cKDTree(pred[:, :2]).sparse_distance_matrix(
                cKDTree(obs[:, :2]), gate, output_type="ndarray"
            )
            same = track_label[pairs["i"]] == labels[pairs["j"]]
            r, c, d = pairs["i"][same], pairs["j"][same], pairs["v"][same]
            order = np.lexsort((c, r))  # the tree's pair order is not part of the contract
            r, c, d = r[order].astype(np.int64), c[order].astype(np.int64), d[order]
        if r.size == 0:
            return _EMPTY, _EMPTY
        rl, cl = r.tolist(), c.tolist()
        if len(set(rl)) == len(rl) and len(set(cl)) == len(cl):
            return r, c  # every candidate pair is a piece of its own: one track, one detection
        if n * m <= _DENSE_PAIRS:
            d = dist[r, c]
        lone = (np.bincount(r, minlength=n)[r] == 1) & (np.bincount(c, minlength=m)[c] == 1)
        rows, cols = [r[lone]], [c[lone]]
        ar, ac, ad = r[~lone], c[~lone], d[~lone]
        graph = coo_matrix((np.ones(ar.size), (ar, ac + n)), shape=(n + m, n + m))
        _, piece = connected_components(graph, directed=False)
        for p in np.unique(piece[ar]).tolist():
            sel = piece[ar] == p
            pr, pc = np.unique(ar[sel]), np.unique(ac[sel])
            cost = np.full((pr.size, pc.size), _INFEASIBLE)
            cost[np.searchsorted(pr, ar[sel]), np.searchsorted(pc, ac[sel])] = ad[sel]
            i, j = linear_sum_assignment(cost)
            ok = cost[i, j] < _INFEASIBLE
            rows.append(pr[i[ok]])
            cols.append(pc[j[ok]])
        return np.concatenate(rows), np.concatenate(cols)

    def _observe(
        self, idx: np.ndarray, p: np.ndarray, t: float, frame: int, events: list[MemoryEvent]
    ) -> None:
        """Detections matched tracks `idx`: the only way a track's `position` changes."""
        tb = self._table
        previous = tb.position[idx]
        misses = tb.misses[idx]
        dt = t - tb.last_seen[idx]
        tb.velocity[idx] = self._velocity(p - previous, dt, (misses == 0) & (dt > 0))
        tb.position[idx] = p
        tb.last_seen[idx] = t
        # A track without misses is visible already. A contained track has missed at least once
        # (containment starts at a miss), so `misses > 0` finds every reappearance, which clears the edge.
        back = idx[misses > 0]
        reappeared = back.tolist()
        if reappeared:
            tb.misses[back] = 0
            tb.state[back] = VISIBLE
        if tb.contained:
            tb.cover[idx] = NO_COVER
            tb.contained.difference_update(reappeared)
        if reappeared:
            self._emit_many(events, "reappearance", reappeared, t, frame)
        onsets, ends = observe_motion(tb, idx, p, previous, t, self.config)
        if onsets:
            self._emit_many(events, "motion_onset", onsets, t, frame)
        if ends:
            self._emit_many(events, "motion_end", ends, t, frame)

    def _velocity(self, step: np.ndarray, dt: np.ndarray, consecutive: np.ndarray) -> np.ndarray:
        """Constant velocity from consecutive detections only, else zero. World coordinates are bounded
        (`MAX_COORDINATE_M`), so with a time step of at least `_SAFE_DT` the quotient is finite; a smaller
        step, or unbounded image coordinates, may overflow, and a track with no finite velocity gets none."""
        velocity = np.zeros_like(step)
        if self.config.coordinates == "world" and not (dt < _SAFE_DT).any():
            return np.divide(step, dt[:, None], out=velocity, where=consecutive[:, None])
        with np.errstate(over="ignore", invalid="ignore"):
            np.divide(step, dt[:, None], out=velocity, where=consecutive[:, None])
        velocity[~np.isfinite(velocity).all(axis=1)] = 0.0
        return velocity

    def _in_view(self, points: np.ndarray, frame: DetectionFrame) -> np.ndarray:
        """Whether each predicted point lies in front of the frame's camera and inside its image."""
        if self.config.coordinates == "image":
            return np.asarray(
                (points[:, 0] >= 0) & (points[:, 0] < 1) & (points[:, 1] >= 0) & (points[:, 1] < 1)
            )
        calib, upper = self._calibration(frame.camera)
        pix, depth = project_points(points, calib)
        inside = (pix >= -0.5) & (pix < upper)  # a point behind the camera has a NaN pixel: False
        return (depth > 0) & inside[:, 0] & inside[:, 1]

    def _calibration(self, camera: CameraInfo) -> tuple[Calibration, np.ndarray]:
        """The camera's Calibration and its image's upper pixel bounds, kept while the camera stays put."""
        key = (camera.K, camera.world_to_camera, camera.width, camera.height)
        if self._camera_key != key:
            calib = Calibration.from_camera(camera)
            self._camera = calib, np.array([calib.width - 0.5, calib.height - 0.5])
            self._camera_key = ([r[:] for r in camera.K], [r[:] for r in camera.world_to_camera], *key[2:])
        return self._camera

    def _emit(
        self,
        events: list[MemoryEvent],
        kind: EventKind,
        i: int,
        t: float,
        frame: int,
        cover_id: str | None = None,
    ) -> None:
        self._emit_many(events, kind, [i], t, frame, cover_id)

    def _emit_many(
        self,
        events: list[MemoryEvent],
        kind: EventKind,
        rows: list[int],
        t: float,
        frame: int,
        cover_id: str | None = None,
    ) -> None:
        """One event of `kind` per track row, in the order given, with the tracks' current positions."""
        tb = self._table
        for i, position in zip(rows, tb.position[rows].tolist(), strict=True):
            event = _event(
                {
                    "seq": self._next_seq,
                    "kind": kind,
                    "t": t,
                    "frame": frame,
                    "track_id": tb.ids[i],
                    "label": tb.labels[i],
                    "position": [round(x, 6) for x in position],
                    "cover_id": cover_id,
                }
            )
            self._next_seq += 1
            self._events.append(event)
            events.append(event)


def _event(fields: dict[str, Any]) -> MemoryEvent:
    """`MemoryEvent.model_construct(**fields)` for trusted values of all its fields, in declaration order,
    without its per-field alias and default lookups (the same instance; a test holds them equal)."""
    event = _new_event(MemoryEvent)
    _set(event, "__dict__", fields)
    _set(event, "__pydantic_fields_set__", set(fields))
    _set(event, "__pydantic_extra__", None)
    _set(event, "__pydantic_private__", None)
    return event


_new_event = MemoryEvent.__new__
_set = object.__setattr__
