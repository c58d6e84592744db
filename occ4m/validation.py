"""What every part says about a message or a config file that does not validate: one line, naming fields.

>>> from occ4m.schemas import MemoryConfig
>>> try:
...     MemoryConfig.model_validate({"gate_m": -1})
... except ValueError as exc:
...     print(explain(exc))
gate_m: Input should be greater than 0
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


def explain(exc: ValidationError, *, whole: str = "(message)", limit: int | None = None) -> str:
    """A validation error in one line: each failing field's location and message (at most `limit` of them),
    `whole` standing for the message itself where the location is empty."""
    return "; ".join(
        f"{'.'.join(str(x) for x in err['loc']) or whole}: {err['msg']}"
        for err in exc.errors(include_url=False)[:limit]
    )


def load_config(model: type[M], path: Path | None, what: str) -> M:
    """A `model` from the JSON file at `path` (every key optional), its defaults when `path` is None.
    A ValueError names the file: `cannot read <what> <path>: ...` or `invalid <what> <path>: ...`."""
    if path is None:
        return model()
    try:
        return model.model_validate_json(path.read_bytes())
    except OSError as exc:
        raise ValueError(f"cannot read {what} {path}: {exc.strerror}") from None
    except ValidationError as exc:
        raise ValueError(f"invalid {what} {path}: {explain(exc, whole='(config)')}") from None


class RateLimitedLog:
    """At most one warning per kind of rejection and `every_s`, saying how many were left out meanwhile: a
    flood of bad inputs is counted in full but logged sparsely."""

    def __init__(self, logger: logging.Logger, every_s: float = 1.0) -> None:
        self.logger, self.every_s = logger, every_s
        self._last: dict[str, float] = {}
        self._skipped: Counter[str] = Counter()

    def warning(self, kind: str, msg: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -math.inf) < self.every_s:
            self._skipped[kind] += 1
            return
        self._last[kind] = now
        skipped = self._skipped.pop(kind, 0)
        self.logger.warning(msg + (f" ({skipped} more since)" if skipped else ""), *args)
