"""A thread-safe home for one live `Memory`: what the Zenoh shell and the HTTP façade share.

Frames arrive as raw bytes from the network; `MemoryStore.ingest` validates them (pydantic), folds them into
the core under a lock, serialises the snapshot once and keeps those bytes for every reader (`GET /history`,
the `memory/history` queryable, the snapshot publisher). Every input is counted as accepted or rejected with
its reason; a bad input never changes the memory and never raises out of `ingest`.

Hooks, for the parts built on top (journal, live viewer): each callable in `on_update` is called after
every accepted frame with an `Update`, outside the lock, in the order frames were accepted; `on_reset` after
`reset()`. A hook that raises is logged and counted, never propagated.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from occ4m.memory.tracker import FrameRejected, Memory
from occ4m.schemas import DetectionFrame, MemoryConfig, MemoryEvent
from occ4m.validation import explain

log = logging.getLogger("occ4m.memory.store")

#: Largest DetectionFrame payload accepted, bytes (1024 detections of ~200 bytes fit well within it).
MAX_FRAME_BYTES = 1 << 20


@dataclass(frozen=True)
class Update:
    """One accepted frame: the frame, the events it caused, and the snapshot after it (serialised)."""

    frame: DetectionFrame
    events: list[MemoryEvent]
    snapshot_json: bytes
    received: float  # time.monotonic() when the payload arrived


@dataclass(frozen=True)
class Rejection:
    reason: str  # "too_large" | "invalid" | "rejected"
    detail: str


class MemoryStore:
    """One `Memory` behind a lock, its serialised snapshot, input counters and update hooks."""

    def __init__(self, config: MemoryConfig | None = None) -> None:
        self.config = config or MemoryConfig()
        self._lock = threading.Lock()
        self._hook_lock = threading.Lock()  # keeps hook calls in acceptance order
        self._memory = Memory(self.config)
        self._json = self._memory.snapshot_json()
        self._objects: dict[str, bytes] | None = None
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.hook_errors = 0
        self.last_rejection: Rejection | None = None
        self.on_update: list[Callable[[Update], None]] = []
        self.on_reset: list[Callable[[], None]] = []

    # -- writing -------------------------------------------------------------------------------------------

    def ingest(self, payload: bytes | str) -> Update | Rejection:
        """Validate and fold in one DetectionFrame given as JSON; never raises for bad input."""
        received = time.monotonic()
        if len(payload) > MAX_FRAME_BYTES:
            return self._reject("too_large", f"frame of {len(payload)} bytes exceeds {MAX_FRAME_BYTES}")
        try:
            frame = DetectionFrame.model_validate_json(payload)
        except ValidationError as exc:
            return self._reject(
                "invalid", f"invalid DetectionFrame: {explain(exc, whole='(frame)', limit=5)}"
            )
        return self.ingest_frame(frame, received)

    def ingest_frame(self, frame: DetectionFrame, received: float | None = None) -> Update | Rejection:
        """Fold in an already validated frame (the in-process path)."""
        received = time.monotonic() if received is None else received
        with self._hook_lock:
            with self._lock:
                refused: str | None = None
                try:
                    events = self._memory.step(frame)
                except FrameRejected as exc:
                    refused = f"frame {frame.frame} rejected: {exc}"
            if refused is not None:
                return self._reject("rejected", refused)
            with self._lock:
                self._json = self._memory.snapshot_json()
                self._objects = None
                self.accepted += 1
                update = Update(frame=frame, events=events, snapshot_json=self._json, received=received)
            for hook in list(self.on_update):
                self._call(hook, update)
        return update

    def reset(self, config: MemoryConfig | None = None) -> None:
        """Start over with an empty memory (same config unless given); counters are kept."""
        with self._hook_lock:
            with self._lock:
                if config is not None:
                    self.config = config
                self._memory = Memory(self.config)
                self._json = self._memory.snapshot_json()
                self._objects = None
            for hook in list(self.on_reset):
                self._call(hook)

    def _reject(self, reason: str, detail: str) -> Rejection:
        with self._lock:
            self.rejected[reason] += 1
            self.last_rejection = Rejection(reason, detail)
        log.warning("input rejected (%s): %s", reason, detail)
        return Rejection(reason, detail)

    def _call(self, hook: Callable[..., None], *args: Any) -> None:
        try:
            hook(*args)
        except Exception:
            self.hook_errors += 1
            log.exception("memory hook %r failed", hook)

    # -- reading -------------------------------------------------------------------------------------------

    @property
    def memory(self) -> Memory:
        """The core itself, for a reader in the thread that feeds the store (tests, tools)."""
        return self._memory

    def snapshot_json(self) -> bytes:
        """The current MemorySnapshot, serialised once per accepted frame."""
        return self._json

    def object_json(self, track_id: str) -> bytes | None:
        """One ObjectRecord as JSON, or None for an unknown id."""
        with self._lock:
            if self._objects is None:
                data = json.loads(self._json)
                self._objects = {
                    o["id"]: json.dumps(o, separators=(",", ":")).encode() for o in data["objects"]
                }
            return self._objects.get(track_id)

    def events_since(self, seq: int = 0) -> list[MemoryEvent]:
        with self._lock:
            return self._memory.events_since(seq)

    def stats(self) -> dict[str, Any]:
        """Counters for `GET /healthz`."""
        with self._lock:
            last = self.last_rejection
            return {
                "frames_accepted": self.accepted,
                "frames_rejected": sum(self.rejected.values()),
                "rejected_by_reason": dict(self.rejected),
                "last_rejection": None if last is None else {"reason": last.reason, "detail": last.detail},
                "hook_errors": self.hook_errors,
                "tracks": len(self._memory),
                "t": self._memory.t,
            }
