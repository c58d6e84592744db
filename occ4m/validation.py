"""What every part says about a message or a config file that does not validate: one line, naming fields.

>>> from occ4m.schemas import MemoryConfig
>>> try:
...     MemoryConfig.model_validate({"gate_m": -1})
... except ValueError as exc:
...     print(explain(exc))
gate_m: Input should be greater than 0
"""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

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
