"""Crash-safe memory: an append-only journal of every accepted DetectionFrame, replayed at start.

The memory is a pure function of its config and the frames it accepted (the same stream and config give a
byte-identical snapshot), so persisting those is enough to survive `kill -9`: at start the journal's
frames are folded into a fresh `Memory` again and the snapshot comes back byte for byte.

Storage is SQLite in WAL mode with `synchronous=FULL`: each accepted frame is one committed transaction,
durable before `ingest` returns. A durable commit costs what the disk's flush costs either way
(bench/journal.py, this machine: medians of 1.1-6 ms for SQLite and 2.7-4.1 ms for a JSONL line with
flush + fsync, varying with the machine's load), so SQLite was picked for what it adds: a transaction torn
by a crash is rolled back on the next open, never read back as half a frame, and a reset (drop the frames,
record the new config) is one atomic transaction.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from occ4m.memory.store import MemoryStore, Rejection, Update
from occ4m.memory.stream import parse_frame
from occ4m.memory.tracker import FrameRejected, Memory
from occ4m.schemas import MemoryConfig
from occ4m.validation import explain

log = logging.getLogger(__name__)

#: Journal layout version, stored in the file; a journal of another version is refused, not misread.
VERSION = "1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS frames (seq INTEGER PRIMARY KEY, body BLOB NOT NULL);
"""


class JournalError(RuntimeError):
    """The journal file cannot be used (not a journal, another version, unreadable config)."""


@dataclass
class Replay:
    """What opening a journal found."""

    frames: int = 0
    #: frames in the journal that the memory refused on replay (0 unless the file was edited by hand)
    skipped: list[str] = field(default_factory=list)
    #: the config recorded in the journal differs from the one the service was started with
    config_differs: bool = False


class Journal:
    """Append-only log of accepted frames (raw JSON payloads) and the config they were folded under.

    Thread-safe: appends from the Zenoh callback thread and resets from the HTTP thread are serialised.
    """

    def __init__(self, path: Path | str, *, synchronous: str = "FULL") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=1.0)
            # one writer per journal: the lock is taken by the first write below and held until close
            # (the OS drops it when the process dies), so a second memory on the same file fails here
            self._db.execute("PRAGMA locking_mode=EXCLUSIVE")
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._db.executescript(_SCHEMA)
            self._db.execute("INSERT OR IGNORE INTO meta VALUES ('created', datetime('now'))")
            version = self._meta("version")
        except sqlite3.OperationalError as exc:
            if "locked" in str(exc):
                raise JournalError(f"{self.path} is in use by another memory process") from None
            raise JournalError(f"{self.path} is not a usable memory journal: {exc}") from None
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{self.path} is not a usable memory journal: {exc}") from None
        if mode.lower() != "wal":
            raise JournalError(f"{self.path}: SQLite refused WAL mode (got {mode!r})")
        if version is None:
            self._db.execute("INSERT INTO meta VALUES ('version', ?)", (VERSION,))
        elif version != VERSION:
            raise JournalError(f"{self.path} is a journal of version {version}, this memory reads {VERSION}")

    def _meta(self, key: str) -> str | None:
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else str(row[0])

    # -- reading -------------------------------------------------------------------------------------------

    def config(self) -> MemoryConfig | None:
        """The config the journalled frames were folded under, or None for a fresh journal."""
        text = self._meta("config")
        if text is None:
            return None
        try:
            return MemoryConfig.model_validate_json(text)
        except ValidationError as exc:
            raise JournalError(
                f"{self.path}: the recorded memory config is invalid: {explain(exc)}"
            ) from None

    def frames(self) -> list[bytes]:
        """Every journalled frame payload, in acceptance order."""
        with self._lock:
            return [bytes(r[0]) for r in self._db.execute("SELECT body FROM frames ORDER BY seq")]

    def __len__(self) -> int:
        return int(self._db.execute("SELECT count(*) FROM frames").fetchone()[0])

    # -- writing -------------------------------------------------------------------------------------------

    def append(self, payload: bytes) -> None:
        """Persist one accepted frame; durable (committed, synced) when this returns."""
        with self._lock:
            self._db.execute("INSERT INTO frames (body) VALUES (?)", (payload,))

    def reset(self, config: MemoryConfig) -> None:
        """Start a new episode under `config`: forget every frame, atomically."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute("DELETE FROM frames")
                self._db.execute(
                    "INSERT OR REPLACE INTO meta VALUES ('config', ?)", (config.model_dump_json(),)
                )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def record_config(self, config: MemoryConfig) -> None:
        """Record the config of the journalled frames, keeping the frames."""
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('config', ?)", (config.model_dump_json(),))

    def close(self) -> None:
        with self._lock:
            self._db.close()


def _start(journal: Journal, config: MemoryConfig | None) -> tuple[MemoryConfig, list[bytes], Replay]:
    """The config to replay under and the frames to replay. A fresh (or empty) journal records `config`;
    a journal holding frames keeps the config they were accepted under (the history must not change
    across a restart) and `Replay.config_differs` says when that is not `config`; a reset applies one."""
    wanted = config or MemoryConfig()
    recorded = journal.config()
    payloads = journal.frames()
    report = Replay()
    if not payloads:
        if recorded != wanted:
            journal.reset(wanted)
        return wanted, [], report
    if recorded is None:  # frames journalled without a config (by hand): the given one applies
        journal.record_config(wanted)
        recorded = wanted
    report.config_differs = recorded != wanted
    if report.config_differs:
        log.warning(
            "%s: replaying %d frames under the journal's config, not the one given",
            journal.path,
            len(payloads),
        )
    return recorded, payloads, report


def restore(journal: Journal, config: MemoryConfig | None = None) -> tuple[Memory, Replay]:
    """A core `Memory` rebuilt from the journal: its frames folded in order (see `_start` for the config)."""
    cfg, payloads, report = _start(journal, config)
    memory = Memory(cfg)
    for seq, payload in enumerate(payloads):
        try:
            memory.step(parse_frame(payload))
        except (ValueError, FrameRejected) as exc:
            report.skipped.append(f"journal frame {seq}: {exc}")
            log.error("%s: journal frame %d refused on replay: %s", journal.path, seq, exc)
            continue
        report.frames += 1
    return memory, report


def attach(store: MemoryStore, journal: Journal) -> Replay:
    """Make a `MemoryStore` crash-safe: rebuild it from the journal, then journal every frame it accepts
    (committed before `ingest` returns, ahead of the store's other hooks) and every reset.

    Call it before the service takes frames. The store's other hooks (snapshot publisher, viewer) are not
    called for the replayed frames.
    """
    cfg, payloads, report = _start(journal, store.config)
    hooks, store.on_update = store.on_update, []
    resets, store.on_reset = store.on_reset, []
    try:
        store.reset(cfg)
        for seq, payload in enumerate(payloads):
            result = store.ingest(payload)
            if isinstance(result, Rejection):
                report.skipped.append(f"journal frame {seq}: {result.detail}")
                log.error("%s: journal frame %d refused on replay: %s", journal.path, seq, result.detail)
            else:
                report.frames += 1
    finally:
        store.on_update, store.on_reset = hooks, resets

    def record(update: Update) -> None:
        journal.append(update.frame.model_dump_json().encode())

    def forget() -> None:
        journal.reset(store.config)

    store.on_update.insert(0, record)
    store.on_reset.insert(0, forget)
    return report
