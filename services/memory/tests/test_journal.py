"""Crash-safe memory: the journal of accepted frames rebuilds the byte-identical snapshot."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from occ4m.memory.journal import Journal, JournalError, attach, restore
from occ4m.memory.store import MemoryStore
from occ4m.memory.stream import parse_frame
from occ4m.memory.synthetic import scene
from occ4m.memory.tracker import Memory
from occ4m.schemas import MemoryConfig


def episode(seed: int, frames: int = 120) -> list[bytes]:
    return [f.model_dump_json().encode() for f in scene(np.random.default_rng(seed), frames, push=0.05)]


def folded(payloads: list[bytes], config: MemoryConfig | None = None) -> bytes:
    store = MemoryStore(config)
    for p in payloads:
        store.ingest(p)
    return store.snapshot_json()


def test_restarted_store_rebuilds_the_byte_identical_snapshot(tmp_path):
    frames = episode(1)
    journal = Journal(tmp_path / "memory.db")
    store = MemoryStore()
    assert attach(store, journal).frames == 0
    for p in frames:
        store.ingest(p)
    before = store.snapshot_json()
    journal.close()

    again = MemoryStore()
    report = attach(again, Journal(tmp_path / "memory.db"))
    assert report.frames == len(frames) and not report.skipped
    assert again.snapshot_json() == before == folded(frames)
    assert len(json.loads(before)["objects"]) > 0


def test_rejected_frames_are_not_journalled(tmp_path):
    journal = Journal(tmp_path / "memory.db")
    store = MemoryStore()
    attach(store, journal)
    good = episode(2, 10)
    for p in good:
        store.ingest(p)
    store.ingest(b"not json")
    store.ingest(good[0])  # time goes backwards
    assert len(journal) == len(good)


def test_reset_empties_the_journal_and_records_the_new_config(tmp_path):
    path = tmp_path / "memory.db"
    store = MemoryStore()
    journal = Journal(path)
    attach(store, journal)
    for p in episode(3, 20):
        store.ingest(p)
    config = MemoryConfig(gate_m=0.2)
    store.reset(config)
    later = episode(4, 15)
    for p in later:
        store.ingest(p)
    journal.close()

    again = MemoryStore()  # started with the default config: the journal's wins while it holds frames
    report = attach(again, Journal(path))
    assert report.frames == len(later) and report.config_differs
    assert again.config == config
    assert again.snapshot_json() == folded(later, config)


def test_a_transaction_torn_by_a_crash_is_dropped_and_the_rest_replays(tmp_path):
    frames = episode(5, 40)
    journal = Journal(tmp_path / "live.db")
    for p in frames:
        journal.append(p)
    # the files as a crash leaves them (connection still open, WAL not checkpointed), then a torn tail
    crashed = tmp_path / "crashed.db"
    shutil.copy(tmp_path / "live.db", crashed)
    wal = tmp_path / "live.db-wal"
    data = wal.read_bytes()
    (tmp_path / "crashed.db-wal").write_bytes(data[: len(data) - 100])
    journal.close()

    memory, report = restore(Journal(crashed))
    kept = report.frames
    assert len(frames) - 2 <= kept < len(frames)  # only the torn commit is lost
    core = Memory()
    for p in frames[:kept]:
        core.step(parse_frame(p))
    assert memory.snapshot_json() == core.snapshot_json()


def test_a_second_memory_cannot_open_a_journal_in_use(tmp_path):
    journal = Journal(tmp_path / "memory.db")
    with pytest.raises(JournalError, match="in use by another memory process"):
        Journal(tmp_path / "memory.db")
    journal.close()
    Journal(tmp_path / "memory.db").close()


def test_a_file_that_is_not_a_journal_is_refused(tmp_path):
    path = tmp_path / "memory.db"
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(JournalError, match="not a usable memory journal"):
        Journal(path)


WRITER = textwrap.dedent(
    """
    import sys
    from occ4m.memory.journal import Journal, attach
    from occ4m.memory.store import MemoryStore
    store = MemoryStore()
    attach(store, Journal(sys.argv[1]))
    for n, line in enumerate(sys.stdin.buffer, start=1):
        store.ingest(line.strip())
        sys.stdout.write(f"{n}\\n")  # acknowledged: ingest returned
        sys.stdout.flush()
    """
)


def test_kill_9_mid_episode_loses_no_acknowledged_frame(tmp_path):
    frames = episode(6, 400)
    path = tmp_path / "memory.db"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    assert proc.stdin is not None and proc.stdout is not None
    acked = 0
    kill_after = 150
    for p in frames:
        proc.stdin.write(p + b"\n")
        proc.stdin.flush()
        if acked < kill_after:
            acked = int(proc.stdout.readline())
        else:
            os.kill(proc.pid, signal.SIGKILL)  # mid-episode, with frames still in flight
            break
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL

    again = MemoryStore()
    report = attach(again, Journal(path))
    assert report.frames >= acked  # every acknowledged frame survived
    assert again.snapshot_json() == folded(frames[: report.frames])
