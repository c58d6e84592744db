"""Crash-safe memory journal (`occ4m.memory.journal`): the cost of making one accepted frame durable, for
the two candidate stores, and the time to rebuild a memory from a journal at start.

    JSONL   append one line, flush, fsync                        (the simple alternative)
    SQLite  one INSERT committed in WAL mode, synchronous=FULL    (what the journal uses)
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from occ4m.memory.journal import Journal, attach
from occ4m.memory.store import MemoryStore
from occ4m.memory.synthetic import scene

N_COMMIT = 500
N_REPLAY = 10_000


def quantiles(samples: list[float]) -> tuple[float, float]:
    ordered = sorted(samples)
    return statistics.median(ordered) * 1e3, ordered[int(0.99 * (len(ordered) - 1))] * 1e3


def main() -> int:
    frames = [f.model_dump_json().encode() for f in scene(np.random.default_rng(0), N_REPLAY)]
    rows = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("OCC4M_BENCH_DIR")) as tmp:
        times = []
        with Path(tmp, "j.jsonl").open("ab") as jsonl:
            for payload in frames[:N_COMMIT]:
                t0 = time.perf_counter()
                jsonl.write(payload + b"\n")
                jsonl.flush()
                os.fsync(jsonl.fileno())
                times.append(time.perf_counter() - t0)
        rows.append(("JSONL append + fsync", *quantiles(times)))

        journal = Journal(Path(tmp, "j.db"))
        times = []
        for payload in frames[:N_COMMIT]:
            t0 = time.perf_counter()
            journal.append(payload)
            times.append(time.perf_counter() - t0)
        rows.append(("SQLite WAL, synchronous=FULL", *quantiles(times)))
        journal.close()

        journal = Journal(Path(tmp, "replay.db"), synchronous="OFF")
        for payload in frames:
            journal.append(payload)
        journal.close()
        t0 = time.perf_counter()
        store = MemoryStore()
        replay = attach(store, Journal(Path(tmp, "replay.db")))
        replay_s = time.perf_counter() - t0
    print(f"durable commit of one {len(frames[0])}-byte frame, {N_COMMIT} frames, this machine's disk\n")
    print("| store | median ms | p99 ms |\n|---|---|---|")
    for name, med, p99 in rows:
        print(f"| {name} | {med:.2f} | {p99:.2f} |")
    print(f"\nrestart: {replay.frames} journalled frames replayed into a MemoryStore in {replay_s:.2f} s "
          f"({replay.frames / replay_s:.0f} frames/s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
