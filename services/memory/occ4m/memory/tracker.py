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
from typing import Any

import numpy as np
from pydantic import TypeAdapter
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from occ4m.geometry import Calibration, project_points
from occ4m.memory.relations import nearest_cover, observe_motion
from occ4m.memory.table import MISSING, NO_COVER, OUT_OF_VIEW, STATE_NAMES, VISIBLE, TrackTable
from occ4m.schemas import DetectionFrame, EventKind, MemoryConfig, MemoryEvent, MemorySnapshot

#: Cost standing for "not a candidate" inside an ambiguous piece; exceeds any sum of gated distances.
_INFEASIBLE = 1e6
#: Above this many track x detection pairs, candidates come from a k-d tree instead of a dense matrix.
_DENSE_PAIRS = 4096
#: The event log kept for `events_since`; older events are dropped (their seq numbers are never reused).
EVENT_LOG_SIZE = 10_000

_JSON = TypeAdapter(dict[str, Any])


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
        """The JSON object history as plain data, in DESIGN.md's field order."""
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
        """The JSON object history (DESIGN.md `MemorySnapshot`), validated."""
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
        n = tb.n
        det_label = np.fromiter((self._label_id(lb) for lb in labels), np.int64, len(labels))

        pred = (
            tb.position[:n]
            + tb.velocity[:n] * np.minimum(t - tb.last_seen[:n], cfg.prediction_horizon_s)[:, None]
        )
        contained = np.flatnonzero(tb.cover[:n] != NO_COVER)
        pred[contained] = tb.position[tb.cover[contained]]  # a contained object moves with its cover
        rows, cols = self._associate(pred, tb.label_id[:n], points, det_label)

        if rows.size:
            self._observe(rows, points[cols], t, k, events)
        is_new = np.ones(len(labels), bool)
        is_new[cols] = False
        for j in np.flatnonzero(is_new).tolist():
            lb = labels[j]
            i = tb.add(f"obj-{tb.n}", lb, int(det_label[j]), lb in self._covers, points[j], t)
            self._emit(events, "track_created", i, t, k)

        missed = np.ones(n, bool)
        missed[rows] = False
        missed_idx = np.flatnonzero(missed)
        if missed_idx.size:
            seen = self._in_view(pred[missed_idx], frame)
            tb.misses[missed_idx] += 1
            tb.state[missed_idx] = np.where(seen, MISSING, OUT_OF_VIEW)
            candidates = missed_idx[
                seen
                & (tb.misses[missed_idx] == 1)
                & (tb.cover[missed_idx] == NO_COVER)
                & ~tb.is_cover[missed_idx]
            ]
            if candidates.size:
                covers = np.flatnonzero(tb.is_cover[: tb.n])
                for i in candidates.tolist():
                    c = nearest_cover(tb, i, covers, cfg.containment_m)
                    if c is not None:
                        tb.cover[i] = c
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
            return np.array([d.position for d in dets], dtype=np.float64).reshape(-1, 3), labels
        w, h = frame.camera.width, frame.camera.height
        points = np.zeros((len(dets), 3))
        for j, d in enumerate(dets):
            if d.pixel is None:
                raise FrameRejected(f"detections[{j}] has no pixel, which image-plane coordinates need")
            points[j, :2] = d.pixel[0] / w, d.pixel[1] / h
        return points, labels

    def _label_id(self, label: str) -> int:
        return self._label_ids.setdefault(label, len(self._label_ids))

    def _associate(
        self, pred: np.ndarray, track_label: np.ndarray, obs: np.ndarray, det_label: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-class Hungarian assignment on planar distance, gated at `gate_m` around the predictions.
        Returns matched (track rows, detection columns)."""
        n, m = len(pred), len(obs)
        empty = np.zeros(0, np.int64)
        if n == 0 or m == 0:
            return empty, empty
        gate = self.config.gate_m
        if n * m <= _DENSE_PAIRS:
            diff = pred[:, None, :2] - obs[None, :, :2]
            dist = np.hypot(diff[..., 0], diff[..., 1])
            r, c = np.nonzero((dist <= gate) & (track_label[:, None] == det_label[None, :]))
            d = dist[r, c]
        else:
            pairs = cKDTree(pred[:, :2]).sparse_distance_matrix(
                cKDTree(obs[:, :2]), gate, output_type="ndarray"
            )
            same = track_label[pairs["i"]] == det_label[pairs["j"]]
            r, c, d = pairs["i"][same], pairs["j"][same], pairs["v"][same]
            order = np.lexsort((c, r))  # the tree's pair order is not part of the contract
            r, c, d = r[order].astype(np.int64), c[order].astype(np.int64), d[order]
        if r.size == 0:
            return empty, empty
        lone = (np.bincount(r, minlength=n)[r] == 1) & (np.bincount(c, minlength=m)[c] == 1)
        if lone.all():
            return r, c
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
        previous = tb.position[idx].copy()
        dt = t - tb.last_seen[idx]
        consecutive = (tb.misses[idx] == 0) & (dt > 0)  # constant velocity from consecutive detections only
        velocity = np.zeros_like(p)
        with np.errstate(over="ignore", invalid="ignore"):
            velocity[consecutive] = (p[consecutive] - previous[consecutive]) / dt[consecutive, None]
        velocity[~np.isfinite(velocity).all(axis=1)] = 0.0  # a subnormal dt gives no usable velocity
        reappeared = idx[(tb.misses[idx] > 0) | (tb.cover[idx] != NO_COVER)].tolist()
        tb.position[idx] = p
        tb.velocity[idx] = velocity
        tb.last_seen[idx] = t
        tb.misses[idx] = 0
        tb.state[idx] = VISIBLE
        tb.cover[idx] = NO_COVER  # reappearance clears the containment edge
        for i in reappeared:
            self._emit(events, "reappearance", i, t, frame)
        onsets, ends = observe_motion(tb, idx, p, previous, t, self.config)
        for i in onsets:
            self._emit(events, "motion_onset", i, t, frame)
        for i in ends:
            self._emit(events, "motion_end", i, t, frame)

    def _in_view(self, points: np.ndarray, frame: DetectionFrame) -> np.ndarray:
        """Whether each predicted point lies in front of the frame's camera and inside its image."""
        if self.config.coordinates == "image":
            return np.asarray(
                (points[:, 0] >= 0) & (points[:, 0] < 1) & (points[:, 1] >= 0) & (points[:, 1] < 1)
            )
        calib = Calibration.from_camera(frame.camera)
        pix, depth = project_points(points, calib)
        with np.errstate(invalid="ignore"):
            return np.asarray(
                (depth > 0)
                & (pix[:, 0] >= -0.5)
                & (pix[:, 0] < calib.width - 0.5)
                & (pix[:, 1] >= -0.5)
                & (pix[:, 1] < calib.height - 0.5)
            )

    def _emit(
        self,
        events: list[MemoryEvent],
        kind: EventKind,
        i: int,
        t: float,
        frame: int,
        cover_id: str | None = None,
    ) -> None:
        tb = self._table
        event = MemoryEvent.model_construct(
            seq=self._next_seq,
            kind=kind,
            t=t,
            frame=frame,
            track_id=tb.ids[i],
            label=tb.labels[i],
            position=[round(x, 6) for x in tb.position[i].tolist()],
            cover_id=cover_id,
        )
        self._next_seq += 1
        self._events.append(event)
        events.append(event)
