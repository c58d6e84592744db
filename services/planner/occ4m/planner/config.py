"""Planner configuration: backend choice, model names, endpoints and keys (from the environment by default),
and the thresholds of the rules backend and its memory queries.

JSON config files (`occ4m plan --config CFG.json`) use the same field names and reject unknown keys:
`{"gemini": {"model": "gemini-2.5-flash"}, "openai": {"base_url": "http://localhost:11434/v1",
"model": "qwen2.5:7b"}, "retries": 0, "queries": {"colocated_radius_m": 0.05}}`.
"""

from __future__ import annotations

import os
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from occ4m.planner.registry import BACKENDS, backend_names
from occ4m.queries import QueryConfig

_CONFIG = ConfigDict(extra="forbid")


def _registered(name: str) -> str:
    if name not in BACKENDS:
        raise ValueError(f"unknown planner backend {name!r}; choose one of {backend_names()}")
    return name


#: A registered backend's name (`occ4m.planner.registry`).
BackendName = Annotated[str, AfterValidator(_registered)]


class _ModelConfig(BaseModel):
    """What every model client takes besides its model, endpoint and key."""

    model_config = _CONFIG

    api_key: str | None = None
    timeout_s: float = Field(120.0, gt=0)
    temperature: float = Field(0.0, ge=0)


class GeminiConfig(_ModelConfig):
    """google-genai client settings. The key comes from `api_key`, else $GEMINI_API_KEY, else
    $GOOGLE_API_KEY; `base_url` (else $OCC4M_GEMINI_BASE_URL) points the client at another endpoint."""

    model: str = Field(default_factory=lambda: os.environ.get("OCC4M_GEMINI_MODEL", "gemini-2.5-flash"))
    base_url: str | None = Field(default_factory=lambda: os.environ.get("OCC4M_GEMINI_BASE_URL") or None)

    def key(self) -> str | None:
        return self.api_key or os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY")


class OpenAIConfig(_ModelConfig):
    """openai client settings for any OpenAI-compatible server (OpenAI, Ollama, vLLM, llama.cpp server).

    `base_url` else $OPENAI_BASE_URL (e.g. http://localhost:11434/v1 for Ollama); key from `api_key`, else
    $OPENAI_API_KEY (local servers usually need none); model else $OCC4M_OPENAI_MODEL.
    `response_format` picks how JSON is requested: a JSON Schema (structured output), plain JSON mode, or
    nothing (the answer is still validated)."""

    model: str = Field(default_factory=lambda: os.environ.get("OCC4M_OPENAI_MODEL", "gpt-4o-mini"))
    base_url: str | None = Field(default_factory=lambda: os.environ.get("OPENAI_BASE_URL") or None)
    response_format: Literal["json_schema", "json_object", "none"] = "json_schema"

    def key(self) -> str | None:
        return self.api_key or os.environ.get("OPENAI_API_KEY")


class PlannerConfig(BaseModel):
    """Everything a planner call needs besides the goal, the memory and the places (which come from the
    caller, e.g. `EpisodeMeta.places()`: the planner knows no scene layout of its own)."""

    model_config = _CONFIG

    backend: BackendName = "rules"
    gemini: GeminiConfig = Field(default_factory=GeminiConfig)
    openai: OpenAIConfig = Field(default_factory=OpenAIConfig)
    retries: int = Field(
        0,
        ge=0,
        le=5,
        description="re-ask a model after a malformed answer this many times (paper: 0, not re-prompted)",
    )
    copy_tolerance_m: float | None = Field(
        0.005,
        gt=0,
        description="a model's point must lie this close to a coordinate in memory or the places "
        "(it copies, never estimates); null disables the check",
    )
    navigate: bool | None = Field(
        None, description="rules: navigate before every pick/place (default: only when the goal names tables)"
    )
    bin_slot_m: float = Field(
        0.034,
        gt=0,
        allow_inf_nan=False,
        description="rules, sorting into bins (T6): two to four objects sharing a bin go to the corners of a "
        "square this far from its centre along x and y, beside each other instead of stacked. The paper gives "
        "no value; 3.4 cm fits 5 cm cubes in a bin 14.8 cm wide inside, 4.8 cm from the centre, well inside "
        "the 12 cm success radius (Appendix C)",
    )
    queries: QueryConfig = Field(
        default_factory=QueryConfig, description="thresholds of the memory queries (occ4m.queries)"
    )
