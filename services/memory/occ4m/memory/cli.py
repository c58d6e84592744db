"""`occ4m memory replay STREAM.jsonl [--config CFG.json]`: fold a DetectionFrame stream into a fresh memory
and print the final MemorySnapshot JSON on stdout.

A malformed line, or a frame the memory rejects (time going backwards, unknown label), is reported on
stderr with its line number and reason and skipped. Exit status: 0, or 3 if any line was rejected,
2 for unusable arguments (unreadable stream, invalid config).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from occ4m.memory.stream import BadLine, load_config, read_stream
from occ4m.memory.tracker import FrameRejected, Memory

EXIT_REJECTED_LINES = 3


def replay_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="occ4m memory replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("stream", type=Path, help="DetectionFrame stream, one JSON object per line")
    parser.add_argument("--config", type=Path, help="MemoryConfig JSON (all keys optional)")
    args = parser.parse_args(argv)
    try:
        memory = Memory(load_config(args.config))
    except ValueError as exc:
        print(f"occ4m memory replay: {exc}", file=sys.stderr)
        return 2
    if not args.stream.is_file():
        print(f"occ4m memory replay: no such stream file: {args.stream}", file=sys.stderr)
        return 2
    rejected = 0
    try:
        for lineno, item in read_stream(args.stream):
            if isinstance(item, BadLine):
                rejected += 1
                print(f"{args.stream}: {item}", file=sys.stderr)
                continue
            try:
                memory.step(item)
            except FrameRejected as exc:
                rejected += 1
                print(f"{args.stream}: {BadLine(lineno, str(exc))}", file=sys.stderr)
    except OSError as exc:
        print(f"occ4m memory replay: cannot read {args.stream}: {exc.strerror}", file=sys.stderr)
        return 2
    sys.stdout.write(memory.snapshot_json().decode() + "\n")
    if rejected:
        print(f"occ4m memory replay: {rejected} line(s) rejected", file=sys.stderr)
        return EXIT_REJECTED_LINES
    return 0
