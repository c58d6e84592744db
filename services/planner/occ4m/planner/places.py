"""Named places (fixed task geometry: tables, bins) of a recorded episode, for `plan(..., places=...)`.

episode.json carries tables as ``"tables": {"table_a": [x, y, z], ...}`` and bins as fixtures
``{"name": "bin_left", "kind": "bin", "position": [x, y, z]}``; goals call them "table A" and "the left bin".
Reads the episode metadata only (a dict or `occ4m.recording.EpisodeMeta`), no simulator import.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def place_name(name: str, kind: str | None = None) -> str:
    """The goal's words for a fixture name: "table_a" -> "table A", "bin_left" (kind "bin") -> "left bin"."""
    parts = [p for p in name.replace("-", "_").split("_") if p]
    if len(parts) == 2 and parts[0] == "table" and len(parts[1]) == 1:
        return f"table {parts[1].upper()}"
    if kind and parts and parts[0] == kind:
        return " ".join([*parts[1:], kind])
    return " ".join(parts)


def episode_places(meta: Any) -> dict[str, list[float]]:
    """name -> [x, y, z] for every table and fixture of an episode's metadata."""
    data: Mapping[str, Any] = meta if isinstance(meta, Mapping) else meta.model_dump()
    places: dict[str, list[float]] = {}
    for name, pos in (data.get("tables") or {}).items():
        places[place_name(name, "table")] = [float(v) for v in pos]
    for fixture in data.get("fixtures") or []:
        places[place_name(str(fixture["name"]), fixture.get("kind"))] = [
            float(v) for v in fixture["position"]
        ]
    return places
