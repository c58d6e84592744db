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

`MemoryConfig.tracking` picks the rule. `"paper"` is the paper's: the cost is the planar distance to the
prediction, the velocity comes from consecutive detections, every track is reported at its first detection
and containment is judged once, at an object's first miss. `"uncertainty-aware"` (the default) keeps the
per-class Hungarian solve around the same constant-velocity prediction and changes what the paper leaves
to chance where identical objects meet (docs/memory.md has the T4 cases behind each rule):

- each prediction has a spread, `position_sigma_m` plus `step_sigma` times its step (planar speed x time
  since the track's last detection, so it grows while a moving track is unseen); a pair's cost is the
  -2 log-likelihood of a planar Gaussian of that spread, (distance / spread)^2 + 4 log(spread /
  position_sigma_m), and the gate grows with the spread (`gate_m` + spread - `position_sigma_m`). A track
  at rest (no motion event open, and no velocity or its last detection within `rest_m` of its rest pose)
  is predicted at its rest pose, tightly; any other from its last detection along its velocity, loosely,
  so an object that has just started to move is followed before its motion event opens;
- a detection shared with a track left unmatched (where two objects' images merge into one) moves the
  track it is matched to but leaves its velocity as it was: a merged blob is no measure of motion;
- a velocity is estimated across up to `velocity_max_misses` missed frames;
- a track is tentative until `confirm_hits` consistent detections: each after the first within
  `confirm_sigmas` x `position_sigma_m` of its prediction (a gate that follows the detector's stated
  noise), at most `confirm_max_misses` missed frames after the one before (a short miss pauses the count,
  a longer one restarts it), and not beside a confirmed track of its label detected in the same frame (a
  duplicated detection is no new object); the prediction is its rest pose or, as well, its last detection
  moved on along its velocity (a track just seen may be at rest or moving). A detection that is not
  consistent restarts the count and the track with it: at rest there, with no motion of its own (a noisy
  first detection is no motion). It is listed under the snapshot's `tentative`, not in `objects`,
  announcing nothing until `track_created` at its confirmation. A cover seen once while it is lowered,
  back-projected onto the table plane far from where it lands, stays a tentative track and never reaches
  the planner;
- a motion onset needs `confirm_hits` detections in a row beyond `motion_onset_m` of the rest pose (one
  outlying detection, a false positive taken in a missed frame or a jitter's tail, moves nothing); the
  event starts at the first of them. A track with such a departure to confirm is predicted from its last
  detection, not at its rest pose;
- a containment edge (made at a miss in view of a track without one, to the nearest cover among the
  confirmed ones and the tentative ones detected in that frame, measured from the object's rest pose if
  it is at rest, else from its last pose) stays pending while its cover has not settled (its last
  detection within `rest_m`, or `confirm_sigmas` x `position_sigma_m` where that is larger, of the one
  before: the detector's noise): at every further miss the nearest cover within `containment_m` takes it.
  A cube hidden by a cover still in the air is bound to the cover that lands on it, not to whichever
  back-projected cover was nearest when it vanished; one that vanished while its cover was missed too is
  bound at its next miss. The containment is announced when the edge is final and both tracks are
  confirmed;
- every record carries a planar `covariance` (the detector's `position_sigma_m`^2 at a detection, growing by
  `process_noise_m2_per_s` per second unseen; a contained object's, its covers' mixture), and a contained
  one its `containment`, a probability per candidate cover, made at the edge from the covers' distances
  and carried along every ambiguous assignment of cover tracks (`_mix_containment`); `contained_in` is the
  most probable (docs/memory.md, "Uncertainty per track").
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
from occ4m.memory.relations import cover_distributions, nearest_covers, observe_motion
from occ4m.memory.table import MISSING, NO_COVER, OUT_OF_VIEW, STATE_NAMES, VISIBLE, TrackTable
from occ4m.schemas import CameraInfo, DetectionFrame, EventKind, MemoryConfig, MemoryEvent, MemorySnapshot
from occ4m.schemas.memory import MAX_COVER_CANDIDATES
from occ4m.schemas.types import MAX_COORDINATE_M

#: Cost standing for "not a candidate" inside an ambiguous piece; exceeds any sum of gated distances (of
#: uncertainty-aware costs, a piece's own sum of costs when that is larger).
_INFEASIBLE = 1e6
#: Most an uncertainty-aware spread grows (twice the world's extent: further says nothing more).
_MAX_SPREAD = 4 * MAX_COORDINATE_M
#: Largest planar variance reported (a spread of _MAX_SPREAD).
_MAX_VAR = _MAX_SPREAD**2
#: A cover's probability of holding a contained object below this is dropped (the rest renormalised).
_MIN_P = 1e-6
#: Most assignment hypotheses weighed for one ambiguous piece holding a contained object's cover; a piece
#: with more keeps its hard assignment (6 covers exchanged in one frame: 720), as does one whose search
#: for them takes more than _MAX_SEARCH steps.
_MAX_HYPOTHESES = 720
_MAX_SEARCH = 20 * _MAX_HYPOTHESES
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
        """The JSON object history as plain data, in docs/DESIGN.md's field order; tentative tracks, if
        any, under `tentative`."""
        tb, n = self._table, self._table.n
        position = np.round(tb.position[:n], 6).tolist()
        first, last = tb.first_seen[:n].tolist(), tb.last_seen[:n].tolist()
        misses, state, cover = tb.misses[:n].tolist(), tb.state[:n].tolist(), tb.cover[:n].tolist()
        objects: list[dict[str, Any]] = []
        tentative: list[dict[str, Any]] = []
        confirmed = tb.confirmed[:n].tolist()
        var = None if self._paper or not n else self._variances()
        variance = [] if var is None else var.tolist()  # Python floats serialise fastest
        isotropic: dict[float, list[list[float]]] = {}  # one covariance per distinct variance, shared
        yaw = np.clip(np.round(tb.yaw[:n], 6), -np.pi, np.pi).tolist()  # rounding may pass pi
        for i in range(n):
            events = []
            for ev in tb.motion_events[i]:
                now = position[i] if ev.position is None else [round(x, 6) for x in ev.position]
                pre = [round(x, 6) for x in ev.pre_motion_position]
                events.append({"start": ev.start, "pre_motion_position": pre, "position": now, "end": ev.end})
            c = cover[i]
            if c != NO_COVER and not confirmed[c]:
                c = NO_COVER  # an edge to a tentative cover is not reported
            record: dict[str, Any] = {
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
            if yaw[i] == yaw[i]:  # measured (not NaN); omitted otherwise
                record["yaw"] = yaw[i]
            if var is not None:
                if c != NO_COVER and i in tb.cover_p:
                    record["covariance"], record["containment"] = self._containment(i, c, var)
                else:
                    v = variance[i]
                    cov = isotropic.get(v)
                    if cov is None:
                        cov = isotropic[v] = [[v, 0.0], [0.0, v]]
                    record["covariance"] = cov
            (objects if confirmed[i] else tentative).append(record)
        if tentative:
            return {"t": self._t, "frame": self._frame, "objects": objects, "tentative": tentative}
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
        yaw = _yaws(frame)
        events: list[MemoryEvent] = []
        n, m = tb.n, len(labels)
        ids = self._label_ids
        det_label = [ids.setdefault(lb, len(ids)) for lb in labels]

        if n:
            ahead = np.minimum(t - tb.last_seen[:n], cfg.prediction_horizon_s)
            step = tb.velocity[:n] * ahead[:, None]
            spread = None
            if not self._paper:  # a track at rest is predicted at its rest pose
                rest = tb.rest_sum[:n] / tb.rest_count[:n, None]
                # at rest: no motion event open, and no velocity or the last detection at the rest pose
                off = tb.position[:n, :2] - rest[:, :2]
                still = ~tb.velocity[:n, :2].any(axis=1) | (np.hypot(off[:, 0], off[:, 1]) <= cfg.rest_m)
                resting = ~tb.moving[:n] & (tb.departed[:n] == 0) & still  # nor a departure to confirm
                step[resting] = 0.0
                base = np.where(resting[:, None], rest, tb.position[:n])
                # capped: a step beyond the world's extent says nothing more
                grown = np.minimum(cfg.step_sigma * np.hypot(step[:, 0], step[:, 1]), _MAX_SPREAD)
                spread = cfg.position_sigma_m + grown
            pred = (tb.position[:n] if spread is None else base) + step
            if tb.contained:  # a contained object moves with its cover
                inside = sorted(tb.contained)
                pred[inside] = tb.position[tb.cover[inside]]
                if spread is not None:
                    spread[inside] = cfg.position_sigma_m
            pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] | None = [] if tb.cover_p else None
            rows, cols, shared = self._associate(pred, tb.label_id[:n], points, det_label, spread, pieces)
        else:
            rows = cols = _EMPTY
            shared = pieces = None
        if rows.size:
            self._observe(rows, points[cols], pred[rows], shared, t, k, events)
            if yaw is not None:  # a detection without a heading leaves the last one
                measured = ~np.isnan(yaw[cols])
                tb.yaw[rows[measured]] = yaw[cols[measured]]
            if pieces and tb.cover_p:
                self._mix_containment(pieces, rows, cols, t, k, events)

        if rows.size < m:  # unmatched detections open tracks
            is_new = np.ones(m, bool)
            is_new[cols] = False
            confirmed = self._confirm_hits <= 1
            fresh = is_new.nonzero()[0]
            created = [
                tb.add(
                    f"obj-{tb.n}", labels[j], det_label[j], labels[j] in self._covers, points[j], t, confirmed
                )
                for j in fresh.tolist()
            ]
            if yaw is not None:
                tb.yaw[created] = yaw[fresh]
            if confirmed:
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
                # Uncertainty-aware, at any miss in view of a track without an edge: the cover it vanished
                # under may have been missed itself in that frame.
                first = (misses == 0) if self._paper else (tb.cover[missed_idx] == NO_COVER)
                candidates = missed_idx[seen & first & ~tb.is_cover[missed_idx]].tolist()
                if candidates or tb.pending:
                    self._contain(candidates, missed_idx, t, k, events)
        if tb.pending and rows.size:
            tb.pending.difference_update(rows.tolist())  # seen again: its edge is gone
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

    @property
    def _paper(self) -> bool:
        return self.config.tracking == "paper"

    @property
    def _still_m(self) -> float:
        """Uncertainty-aware: the most two consecutive detections of an object at rest are apart, `rest_m`
        or, where the detector is noisier, `confirm_sigmas` x `position_sigma_m` (their offset spreads by
        sqrt(2) x position_sigma_m per axis: 4 sigma keeps about 98 %), the confirmation's gate."""
        cfg = self.config
        return max(cfg.rest_m, cfg.confirm_sigmas * cfg.position_sigma_m)

    @property
    def _confirm_hits(self) -> int:
        return 1 if self._paper else self.config.confirm_hits

    def _contain(
        self, candidates: list[int], missed: np.ndarray, t: float, frame: int, events: list[MemoryEvent]
    ) -> None:
        """Containment edges for the tracks `candidates` that vanished in view in this frame (no cover
        among them): the nearest cover within `containment_m` of each one's last pose. Uncertainty-aware,
        the candidates are the tracks missed in view without an edge, measured from their rest poses when
        at rest, the covers are the confirmed ones and the tentative ones detected in this frame, and an
        edge whose cover has not settled (`settled`: its last detection within `_still_m` of the one before) is pending:
        judged again at every further miss (`missed`), the nearest cover taking it, until its cover
        settles. A final edge is announced once both tracks are confirmed (`_announce_containment`)."""
        tb, radius = self._table, self.config.containment_m
        if self._paper:
            for i, c in zip(candidates, nearest_covers(tb, candidates, radius), strict=True):
                if c is not None:
                    tb.cover[i] = c
                    tb.contained.add(i)
                    self._emit(events, "containment", i, t, frame, cover_id=tb.ids[c])
            return
        covers = [c for c in tb.cover_rows if tb.confirmed[c] or tb.state[c] == VISIBLE]
        waiting = sorted(tb.pending.intersection(missed.tolist()).union(candidates))
        sigma = self.config.position_sigma_m
        # an object at rest is where its rest pose is (the mean of its detections at rest), not where its
        # last detection, partly hidden by the cover coming down on it, put it
        rest = tb.rest_sum[waiting, :2] / tb.rest_count[waiting, None]
        where = np.where(tb.moving[waiting, None], tb.position[waiting, :2], rest)
        found_all = cover_distributions(tb, waiting, radius, covers, sigma, where)
        for i, found in zip(waiting, found_all, strict=True):
            if found is not None:
                tb.cover[i], tb.cover_p[i] = found
                tb.contained.add(i)
                tb.pending.add(i)
        final = [i for i in sorted(tb.pending.intersection(waiting)) if tb.settled[tb.cover[i]]]
        tb.pending.difference_update(final)
        self._announce_containment(final, t, frame, events)

    def _announce_containment(self, rows: list[int], t: float, frame: int, events: list[MemoryEvent]) -> None:
        """A containment event for each of the contained `rows` whose edge is final and whose track and
        cover are both confirmed (a tentative one announces nothing)."""
        tb = self._table
        for i in rows:
            c = int(tb.cover[i])
            if tb.confirmed[i] and tb.confirmed[c] and i not in tb.pending:
                self._emit(events, "containment", i, t, frame, cover_id=tb.ids[c])

    def _associate(
        self,
        pred: np.ndarray,
        track_label: np.ndarray,
        obs: np.ndarray,
        det_label: list[int],
        spread: np.ndarray | None = None,
        pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Per-class Hungarian assignment, gated at `gate_m` (planar) around the predictions, on planar
        distance, or with the tracks' `spread` on the -2 log-likelihood of a planar Gaussian of that
        spread, (distance / spread)^2 + 4 log(spread / position_sigma_m). Returns matched (track rows,
        detection columns) and, with `spread`, which matched detections were shared: candidates of a
        track left unmatched (None: none was). Each ambiguous piece solved (track rows, detection columns,
        costs, the cost standing for "not a candidate") is appended to `pieces` when given."""
        n, m = len(pred), len(obs)
        if n == 0 or m == 0:
            return _EMPTY, _EMPTY, None
        gate, labels = self.config.gate_m, np.array(det_label, np.int64)
        gates = None if spread is None else gate + (spread - self.config.position_sigma_m)
        if n * m <= _DENSE_PAIRS:
            dist = np.hypot(pred[:, 0, None] - obs[:, 0], pred[:, 1, None] - obs[:, 1])
            inside = dist <= (gate if gates is None else gates[:, None])
            r, c = np.nonzero(inside & (track_label[:, None] == labels))
        else:
            pairs = cKDTree(pred[:, :2]).sparse_distance_matrix(
                cKDTree(obs[:, :2]), gate if gates is None else float(gates.max()), output_type="ndarray"
            )
            same = track_label[pairs["i"]] == labels[pairs["j"]]
            if gates is not None:
                same &= pairs["v"] <= gates[pairs["i"]]
            r, c, d = pairs["i"][same], pairs["j"][same], pairs["v"][same]
            order = np.lexsort((c, r))  # the tree's pair order is not part of the contract
            r, c, d = r[order].astype(np.int64), c[order].astype(np.int64), d[order]
        if r.size == 0:
            return _EMPTY, _EMPTY, None
        rl, cl = r.tolist(), c.tolist()
        if len(set(rl)) == len(rl) and len(set(cl)) == len(cl):
            return r, c, None  # every candidate pair is a piece of its own: one track, one detection
        if n * m <= _DENSE_PAIRS:
            d = dist[r, c]
        if spread is not None:  # -2 log-likelihood of a planar Gaussian, relative to a track at rest
            sigma = spread[r]
            d = (d / sigma) ** 2 + 4.0 * np.log(sigma / self.config.position_sigma_m)
        lone = (np.bincount(r, minlength=n)[r] == 1) & (np.bincount(c, minlength=m)[c] == 1)
        rows, cols = [r[lone]], [c[lone]]
        ar, ac, ad = r[~lone], c[~lone], d[~lone]
        graph = coo_matrix((np.ones(ar.size), (ar, ac + n)), shape=(n + m, n + m))
        _, piece = connected_components(graph, directed=False)
        for p in np.unique(piece[ar]).tolist():
            sel = piece[ar] == p
            pr, pc = np.unique(ar[sel]), np.unique(ac[sel])
            infeasible = _INFEASIBLE if spread is None else max(_INFEASIBLE, 1.0 + float(ad[sel].sum()))
            cost = np.full((pr.size, pc.size), infeasible)
            cost[np.searchsorted(pr, ar[sel]), np.searchsorted(pc, ac[sel])] = ad[sel]
            i, j = linear_sum_assignment(cost)
            if pieces is not None:
                pieces.append((pr, pc, cost, infeasible))
            ok = cost[i, j] < infeasible
            rows.append(pr[i[ok]])
            cols.append(pc[j[ok]])
        matched_rows, matched_cols = np.concatenate(rows), np.concatenate(cols)
        if spread is None:
            return matched_rows, matched_cols, None
        left = ~np.isin(r, matched_rows)  # candidate pairs of tracks left unmatched
        return matched_rows, matched_cols, np.isin(matched_cols, c[left])

    def _observe(
        self,
        idx: np.ndarray,
        p: np.ndarray,
        pred: np.ndarray,
        shared: np.ndarray | None,
        t: float,
        frame: int,
        events: list[MemoryEvent],
    ) -> None:
        """Detections `p` matched tracks `idx` (predicted at `pred`): the only way a track's `position`
        changes. A `shared` detection (one an unmatched track could have taken: where two objects' images
        merge) leaves the velocity as it was."""
        tb, cfg = self._table, self.config
        previous = tb.position[idx]
        misses = tb.misses[idx]
        dt = t - tb.last_seen[idx]
        gap = 0 if self._paper else cfg.velocity_max_misses
        moved_on = None
        if not self._paper and not tb.confirmed[idx].all():  # a tentative track's moving hypothesis
            moved_on = previous + tb.velocity[idx] * np.minimum(dt, cfg.prediction_horizon_s)[:, None]
        velocity = self._velocity(p - previous, dt, (misses <= gap) & (dt > 0))
        if shared is not None and shared.any():
            velocity[shared] = tb.velocity[idx[shared]]
        tb.velocity[idx] = velocity
        tb.position[idx] = p
        tb.last_seen[idx] = t
        confirmed = tb.confirmed[idx]
        if not confirmed.all():
            confirmed = self._confirm(idx, p, pred, misses, t, frame, events, moved_on)
        if not self._paper:
            moved = p[:, :2] - previous[:, :2]
            tb.settled[idx] = (misses == 0) & (np.hypot(moved[:, 0], moved[:, 1]) < self._still_m)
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
            for i in reappeared:
                tb.cover_p.pop(i, None)
        onsets, ends = observe_motion(tb, idx, p, previous, t, cfg, self._confirm_hits)
        if not confirmed.all():  # tentative tracks announce nothing
            hidden = set(idx[~confirmed].tolist())
            reappeared = [i for i in reappeared if i not in hidden]
            onsets = [i for i in onsets if i not in hidden]
            ends = [i for i in ends if i not in hidden]
        if reappeared:
            self._emit_many(events, "reappearance", reappeared, t, frame)
        if onsets:
            self._emit_many(events, "motion_onset", onsets, t, frame)
        if ends:
            self._emit_many(events, "motion_end", ends, t, frame)

    def _confirm(
        self,
        idx: np.ndarray,
        p: np.ndarray,
        pred: np.ndarray,
        misses: np.ndarray,
        t: float,
        frame: int,
        events: list[MemoryEvent],
        moved_on: np.ndarray | None = None,
    ) -> np.ndarray:
        """Count the tentative tracks' consistent detections (within `confirm_sigmas` x `position_sigma_m`
        of the prediction, at most `confirm_max_misses` missed frames after the last one, not within that
        gate of a confirmed track of the label detected in this frame; any other restarts the count, and the
        track with it: at rest at this detection, with no motion event, as a track at its first detection);
        confirm those that reach `confirm_hits` and announce them (with a motion they are in, and
        containments they hold as covers). Returns which of `idx` are confirmed now."""
        tb, cfg = self._table, self.config
        tentative = ~tb.confirmed[idx]
        rows = idx[tentative]
        off = p[tentative, :2] - pred[tentative, :2]
        gate = cfg.confirm_sigmas * cfg.position_sigma_m
        near = np.hypot(off[:, 0], off[:, 1]) <= gate
        if moved_on is not None:  # or of its last detection moved on along its velocity
            off = p[tentative, :2] - moved_on[tentative, :2]
            near |= np.hypot(off[:, 0], off[:, 1]) <= gate
        consistent = (misses[tentative] <= cfg.confirm_max_misses) & near
        if (~tentative).any():  # a second detection of an object confirmed in this frame is no new object
            twin = p[tentative, None, :2] - p[None, ~tentative, :2]
            same = tb.label_id[rows][:, None] == tb.label_id[idx[~tentative]][None, :]
            consistent &= ~((np.hypot(twin[..., 0], twin[..., 1]) <= gate) & same).any(axis=1)
        tb.run[rows] = np.where(consistent, tb.run[rows] + 1, 1)
        for i in rows[~consistent].tolist():  # starts again here: at rest, no motion of its own yet
            tb.motion_events[i] = []
            tb.start_rest(i)
        now = rows[tb.run[rows] >= self._confirm_hits]
        if now.size:
            tb.confirmed[now] = True
            self._emit_many(events, "track_created", now.tolist(), t, frame)
            moving = now[tb.moving[now]].tolist()
            if moving:  # a motion that began while the track was tentative is announced now
                self._emit_many(events, "motion_onset", moving, t, frame)
            covers = set(now[tb.is_cover[now]].tolist())
            if covers and tb.contained:  # edges made final while their cover was tentative
                inside = [i for i in sorted(tb.contained) if int(tb.cover[i]) in covers]
                self._announce_containment(inside, t, frame, events)
        return np.asarray(tb.confirmed[idx])

    def _mix_containment(
        self,
        pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]],
        rows: np.ndarray,
        cols: np.ndarray,
        t: float,
        frame: int,
        events: list[MemoryEvent],
    ) -> None:
        """Carry the contained objects' cover probabilities along the ambiguous pieces of this frame's
        assignment: in a piece holding a candidate cover, every assignment of the detections the solve
        matched to the piece's tracks is a hypothesis of likelihood exp(-cost / 2) (the costs are -2
        log-likelihoods); under each, the cover a track followed is now followed by the track the solve
        gave that detection to (a cover missed under it: by a track the solve left unmatched). A cover's
        probability moves accordingly; the most probable cover becomes the edge, announced anew when it
        changes on a final edge."""
        tb = self._table
        owner = dict(zip(cols.tolist(), rows.tolist(), strict=True))  # detection -> track, as solved
        for pr, pc, cost, infeasible in pieces:
            tracks = pr.tolist()
            held = {c for dist in tb.cover_p.values() for c in dist}
            if held.isdisjoint(tracks):
                continue
            transfer = _transfer(tracks, pc.tolist(), cost, infeasible, owner)
            if transfer is None:
                continue
            for i, dist in tb.cover_p.items():
                if held.isdisjoint(dist.keys() & transfer.keys()):
                    continue
                mixed: dict[int, float] = {}
                for a, p in dist.items():
                    for b, w in transfer.get(a, {a: 1.0}).items():
                        mixed[b] = mixed.get(b, 0.0) + p * w
                tb.cover_p[i] = _normalised(mixed)
        changed = []
        for i, dist in tb.cover_p.items():
            best = max(dist, key=lambda c: (dist[c], -c))
            if best != tb.cover[i]:
                tb.cover[i] = best
                changed.append(i)
        self._announce_containment(sorted(changed), t, frame, events)

    def _variances(self) -> np.ndarray:
        """Each track's planar position variance per axis now (uncertainty-aware): the detector's,
        position_sigma_m^2, grown by process_noise_m2_per_s for every second since its last detection."""
        cfg, n = self.config, self._table.n
        age = (self._t or 0.0) - self._table.last_seen[:n]
        grown = np.minimum(cfg.process_noise_m2_per_s * age, _MAX_VAR)
        return np.round(cfg.position_sigma_m**2 + grown, 10)

    def _containment(self, i: int, c: int, var: np.ndarray) -> tuple[list[list[float]], list[dict[str, Any]]]:
        """A contained track's covariance and its candidate covers (the most probable confirmed ones, at most
        MAX_COVER_CANDIDATES, renormalised, most probable first). The covariance is that of the mixture of its covers' places about the reported
        one, `c`'s: sum over covers k of p_k (var_k I + (x_k - x_c)(x_k - x_c)^T), so it follows its
        container and grows with the spread of the candidates."""
        tb = self._table
        dist = {k: p for k, p in tb.cover_p[i].items() if tb.confirmed[k]}
        keys = sorted(dist, key=lambda k: (-dist[k], k))[:MAX_COVER_CANDIDATES]
        p = np.array([dist[k] for k in keys])
        p /= p.sum()
        off = tb.position[keys, :2] - tb.position[c, :2]
        cov = (p * var[keys]).sum() * np.eye(2) + np.einsum("k,ki,kj->ij", p, off, off)
        (xx, xy), (_, yy) = np.round(cov, 10).tolist()
        covers = [{"cover_id": tb.ids[k], "p": q} for k, q in zip(keys, np.round(p, 6).tolist(), strict=True)]
        return [[xx, xy], [xy, yy]], [entry for entry in covers if entry["p"] > 0]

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


def _transfer(
    tracks: list[int], dets: list[int], cost: np.ndarray, infeasible: float, owner: dict[int, int]
) -> dict[int, dict[int, float]] | None:
    """Where the cover each of a piece's `tracks` followed is now, as probabilities over the piece's
    tracks, from every assignment of the detections the solve matched (`owner`: detection -> track) to
    the tracks (`cost`, -2 log-likelihoods, over `tracks` x `dets`). None: more than _MAX_HYPOTHESES, or a
    search of more than _MAX_SEARCH steps."""
    feasible = cost < infeasible
    local = {r: a for a, r in enumerate(tracks)}
    solved = [(j, local[owner[d]]) for j, d in enumerate(dets) if d in owner]
    hypotheses: list[tuple[float, dict[int, int]]] = []  # (cost, track -> detection)
    steps = [0]

    def assign(k: int, total: float, chosen: dict[int, int]) -> None:
        steps[0] += 1
        if len(hypotheses) > _MAX_HYPOTHESES or steps[0] > _MAX_SEARCH:
            return
        if k == len(solved):
            hypotheses.append((total, dict(chosen)))
            return
        j = solved[k][0]
        for a in np.flatnonzero(feasible[:, j]).tolist():
            if a not in chosen:
                chosen[a] = j
                assign(k + 1, total + float(cost[a, j]), chosen)
                del chosen[a]

    assign(0, 0.0, {})
    if not hypotheses or len(hypotheses) > _MAX_HYPOTHESES or steps[0] > _MAX_SEARCH:
        return None
    follower = {j: a for j, a in solved}  # detection -> the track the solve gave it to
    unmatched = sorted(set(range(len(tracks))) - set(follower.values()))
    best = min(total for total, _ in hypotheses)
    out: dict[int, dict[int, float]] = {r: {} for r in tracks}
    weight = 0.0
    for total, chosen in hypotheses:
        w = float(np.exp(-(total - best) / 2.0))
        weight += w
        dest = {a: follower[j] for a, j in chosen.items()}
        missed = sorted(set(range(len(tracks))) - set(chosen))  # as many as `unmatched`
        stay = set(missed) & set(unmatched)
        dest.update({a: a for a in stay})
        rest = [a for a in unmatched if a not in stay]
        dest.update(zip([a for a in missed if a not in stay], rest, strict=True))
        for a, b in dest.items():
            row = out[tracks[a]]
            row[tracks[b]] = row.get(tracks[b], 0.0) + w
    return {a: {b: w / weight for b, w in row.items()} for a, row in out.items()}


def _normalised(dist: dict[int, float]) -> dict[int, float]:
    """A distribution without its entries below _MIN_P, renormalised, in row order."""
    total = sum(dist.values())
    kept = {k: p for k, p in sorted(dist.items()) if p >= _MIN_P * total}
    total = sum(kept.values())
    return {k: p / total for k, p in kept.items()}


def _yaws(frame: DetectionFrame) -> np.ndarray | None:
    """Each detection's measured heading (NaN where it has none); None when no detection has one."""
    dets = frame.detections
    if all(d.yaw is None for d in dets):
        return None
    return np.array([np.nan if d.yaw is None else d.yaw for d in dets], np.float64)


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
