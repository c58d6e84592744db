"""Reading DetectionFrame streams (`.jsonl`, one frame per line) and memory configuration files."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from occ4m.schemas import DetectionFrame, MemoryConfig

#: A line longer than this is rejected unread (a frame of 1,024 detections is about 150 kB).
MAX_LINE_BYTES = 4 * 1024 * 1024


@dataclass(frozen=True)
class BadLine:
    lineno: int
    reason: str

    def __str__(self) -> str:
        return f"line {self.lineno}: {self.reason}"


def explain(exc: ValidationError) -> str:
    """A validation error in one line: every failing field with its location and message."""
    parts = []
    for err in exc.errors(include_url=False):
        loc = ".".join(str(x) for x in err["loc"]) or "(message)"
        parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)


def parse_frame(data: bytes | str) -> DetectionFrame:
    """Validate one DetectionFrame from JSON; raises ValueError with a readable reason."""
    if len(data) > MAX_LINE_BYTES:
        raise ValueError(f"message of {len(data)} bytes exceeds the limit of {MAX_LINE_BYTES}")
    try:
        return DetectionFrame.model_validate_json(data)
    except ValidationError as exc:
        raise ValueError(explain(exc)) from None


def read_stream(path: Path) -> Iterator[tuple[int, DetectionFrame | BadLine]]:
    """(line number, frame) for each line of a `.jsonl` stream, in order; a malformed line gives a BadLine
    instead of a frame. Blank lines are skipped."""
    with path.open("rb") as fh:
        for lineno, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line:
                continue
            try:
                yield lineno, parse_frame(line)
            except ValueError as exc:
                yield lineno, BadLine(lineno, str(exc))


def load_config(path: Path | None) -> MemoryConfig:
    """A MemoryConfig from a JSON file (all keys optional); raises ValueError naming what is wrong."""
    if path is None:
        return MemoryConfig()
    try:
        return MemoryConfig.model_validate_json(path.read_bytes())
    except OSError as exc:
        raise ValueError(f"cannot read memory config {path}: {exc.strerror}") from None
    except ValidationError as exc:
        raise ValueError(f"invalid memory config {path}: {explain(exc)}") from None
