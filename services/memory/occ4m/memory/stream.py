"""Reading DetectionFrame streams (`.jsonl`, one frame per line) and memory configuration files, and
folding a stream into a fresh memory (`replay`)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from occ4m import validation
from occ4m.memory.tracker import Memory
from occ4m.schemas import DetectionFrame, MemoryConfig
from occ4m.validation import explain

#: A line longer than this is rejected unread (a frame of 1,024 detections is about 150 kB).
MAX_LINE_BYTES = 4 * 1024 * 1024


@dataclass(frozen=True)
class BadLine:
    lineno: int
    reason: str

    def __str__(self) -> str:
        return f"line {self.lineno}: {self.reason}"


def parse_frame(data: bytes | str) -> DetectionFrame:
    """Validate one DetectionFrame from JSON; raises ValueError with a readable reason."""
    if len(data) > MAX_LINE_BYTES:
        raise ValueError(f"message of {len(data)} bytes exceeds the limit of {MAX_LINE_BYTES}")
    try:
        return DetectionFrame.model_validate_json(data)
    except ValidationError as exc:
        raise ValueError(explain(exc)) from None


def parse_lines(lines: Iterable[bytes]) -> Iterator[tuple[int, DetectionFrame | BadLine]]:
    """(line number, frame) for each line of a stream, in order; a malformed line gives a BadLine instead
    of a frame. Blank lines are skipped."""
    for lineno, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line:
            continue
        try:
            yield lineno, parse_frame(line)
        except ValueError as exc:
            yield lineno, BadLine(lineno, str(exc))


def read_stream(path: Path) -> Iterator[tuple[int, DetectionFrame | BadLine]]:
    """`parse_lines` over a `.jsonl` file."""
    with path.open("rb") as fh:
        yield from parse_lines(fh)


def replay(frames: Iterable[DetectionFrame | bytes | str], config: MemoryConfig | None = None) -> Memory:
    """A fresh Memory with `frames` (DetectionFrames or their JSON) folded in, in order. A frame that does
    not validate raises ValueError; one the memory refuses, FrameRejected."""
    memory = Memory(config)
    for frame in frames:
        memory.step(frame if isinstance(frame, DetectionFrame) else parse_frame(frame))
    return memory


def load_config(path: Path | None) -> MemoryConfig:
    """A MemoryConfig from a JSON file (all keys optional); raises ValueError naming what is wrong."""
    return validation.load_config(MemoryConfig, path, "memory config")
