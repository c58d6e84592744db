"""Public queries over the JSON object history (paper Sections 2.2-2.3): what the rules planner compiles a
goal into, and what the memory service can expose over HTTP for an LLM with tool calling.

Pure functions of a `MemorySnapshot`; no I/O. A query either answers or raises a `MemoryQueryError`
(nothing matches) or `AmbiguousMemory` (several equally good answers: the planner never guesses).

Objects are named by *phrases* such as "red cube", "cube", "grey cover" or "gray cups": a phrase matches a
track when the nouns agree and every modifier of the phrase is a word of the track's label (so "cube"
matches "red cube" and "blue cube", "red cube" matches only "red cube"). Spelling variants are folded
(grey/gray, colour/color, plurals, cup/container -> cover, block -> cube).

Nothing here knows a scene's layout: where "on table B" is judged comes from the caller's `places` (name ->
[x, y, z], e.g. `EpisodeMeta.places()`), and the thresholds from a `QueryConfig`.

`QUERIES` lists the queries with string parameters, for a generic HTTP route or tool-calling schema:
`run_query(snapshot, name, params)` answers with plain JSON; `on` takes its places from a `places`
parameter (a JSON object).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from occ4m.schemas import MemorySnapshot, ObjectRecord

#: Named fixed places of a scene (tables, bins): name -> [x, y, z], world frame.
Places = Mapping[str, Sequence[float]]

#: Words folded to one spelling on both sides of a match (goal phrases and memory labels).
SYNONYMS: dict[str, str] = {
    "gray": "grey",
    "colour": "color",
    "block": "cube",
    "cup": "cover",
    "container": "cover",
    "lid": "cover",
    "bowl": "cover",
    "mark": "marker",
    "placard": "sign",
    "card": "sign",
}


class QueryConfig(BaseModel):
    """The thresholds of the queries (part of `PlannerConfig`; `run_query` takes one too)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    colocated_radius_m: float = Field(
        0.05,
        gt=0,
        allow_inf_nan=False,
        description="a visible track of another label within this planar distance of an object's last pose "
        "is that object recoloured in place (T6). The paper gives no value; 5 cm is its memory-success "
        "threshold (Appendix C)",
    )


class MemoryQueryError(LookupError):
    """A memory query has no answer: nothing in memory matches it."""


class AmbiguousMemory(MemoryQueryError):
    """A memory query has several equally good answers; the caller must not guess between them."""


class QueryParamError(MemoryQueryError):
    """A query was called with unknown, missing or malformed parameters (HTTP 400, not 404)."""


#: Order of preference among track states when a phrase must name one current object.
_STATE_RANK = {"visible": 0, "missing": 1, "out_of_view": 2}


def canonical_word(word: str) -> str:
    """One spelling per word: lower case, plural folded, synonyms folded."""
    w = word.lower().strip(".,;:!?'\"()")
    if w.endswith("'s"):
        w = w[:-2]
    if len(w) > 3 and w.endswith("es") and w[:-2] in {"box", "glass"}:
        w = w[:-2]
    elif len(w) > 3 and w.endswith("s") and not w.endswith("ss"):
        w = w[:-1]
    return SYNONYMS.get(w, w)


@dataclass(frozen=True)
class Phrase:
    """A noun phrase naming a class of tracks: a noun (last word) and modifiers (colours and the like)."""

    noun: str
    modifiers: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, text: str) -> Phrase:
        words = [canonical_word(w) for w in text.split()]
        words = [w for w in words if w and w not in {"the", "a", "an"}]
        if not words:
            raise MemoryQueryError(f"empty object phrase {text!r}")
        return cls(noun=words[-1], modifiers=frozenset(words[:-1]))

    def matches(self, label: str) -> bool:
        other = Phrase.parse(label)
        return other.noun == self.noun and self.modifiers <= other.modifiers

    def __str__(self) -> str:
        return " ".join([*sorted(self.modifiers), self.noun])


def _phrase(what: str | Phrase) -> Phrase:
    return what if isinstance(what, Phrase) else Phrase.parse(what)


def _ids(objects: Iterable[ObjectRecord]) -> str:
    return ", ".join(f"{o.id} ({o.label}, {o.state})" for o in objects)


def _planar(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


# -- places (fixed task geometry: tables, bins) ---------------------------------------------------------


def normalise_place_name(name: str) -> str:
    return " ".join(canonical_word(w) for w in name.split())


def place_lookup(places: Places, name: str) -> tuple[str, list[float]]:
    """The place a phrase names: an exact (normalised) name, else the one place whose name's words all
    occur in the phrase, or whose words include all of the phrase's."""
    wanted = normalise_place_name(name)
    table = {normalise_place_name(k): (k, [float(x) for x in v]) for k, v in places.items()}
    if wanted in table:
        return table[wanted]
    words = set(wanted.split()) - {"the"}
    hits = [v for k, v in table.items() if set(k.split()) <= words or words <= set(k.split())]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise MemoryQueryError(f"no place named {name!r}; known places: {sorted(places) or 'none'}")
    raise AmbiguousMemory(f"{name!r} names several places: {sorted(h[0] for h in hits)}")


def nearest_place(position: Sequence[float], places: Places) -> str:
    """Name of the place (e.g. a table centre) planar-nearest to a position."""
    if not places:
        raise MemoryQueryError("no places given to locate objects by")
    return min(places, key=lambda k: (_planar(position, places[k]), k))


# -- selecting tracks --------------------------------------------------------------------------------------


def find(
    snapshot: MemorySnapshot,
    what: str | Phrase,
    *,
    on: str | None = None,
    places: Places | None = None,
) -> list[ObjectRecord]:
    """Every track the phrase matches, in memory order; `on` keeps those nearest to that place."""
    phrase = _phrase(what)
    found = [o for o in snapshot.objects if phrase.matches(o.label)]
    if on is not None:
        if not places:
            raise MemoryQueryError(f"the goal names {on!r}, but no places (table positions) were given")
        name, _ = place_lookup(places, on)
        found = [o for o in found if nearest_place(o.position, places) == name]
    return found


def _unique(candidates: list[ObjectRecord], what: str, rank: Callable[[ObjectRecord], int]) -> ObjectRecord:
    if not candidates:
        raise MemoryQueryError(f"no {what} in memory")
    best = min(rank(o) for o in candidates)
    top = [o for o in candidates if rank(o) == best]
    if len(top) > 1:
        raise AmbiguousMemory(f"several equally good candidates for {what}: {_ids(top)}")
    return top[0]


def _where(on: str | None) -> str:
    return f" on {on}" if on else ""


def the_object(
    snapshot: MemorySnapshot,
    what: str | Phrase,
    *,
    on: str | None = None,
    places: Places | None = None,
) -> ObjectRecord:
    """The one current object a phrase names ("pick the red cube"): visible tracks before unseen ones."""
    found = find(snapshot, what, on=on, places=places)
    return _unique(found, f"{_phrase(what)}{_where(on)}", lambda o: _STATE_RANK[o.state])


def vanished_object(
    snapshot: MemorySnapshot,
    what: str | Phrase,
    *,
    on: str | None = None,
    places: Places | None = None,
) -> ObjectRecord:
    """The one object a phrase names in the past tense ("where the green cube was"): tracks no longer
    visible before visible ones."""
    found = find(snapshot, what, on=on, places=places)
    return _unique(found, f"{_phrase(what)}{_where(on)}", lambda o: 0 if o.state != "visible" else 1)


def last_location(
    snapshot: MemorySnapshot,
    what: str | Phrase,
    *,
    on: str | None = None,
    places: Places | None = None,
) -> list[float]:
    """The last independently detected pose of the object a phrase names (the vanished one, if any)."""
    return list(vanished_object(snapshot, what, on=on, places=places).position)


def _kth(ordered: list[tuple[float, ObjectRecord]], k: int, what: str) -> ObjectRecord:
    """The k-th (1-based; -1 = last) of objects ordered by a time key; a tie at the k-th place is ambiguous."""
    n = len(ordered)
    if k == 0 or k > n or -k > n:
        held = f"memory holds {n}" if n else "memory holds none"
        raise MemoryQueryError(f"the goal needs the {ordinal_word(k)} {what}, but {held}")
    i = k - 1 if k > 0 else n + k
    key, obj = ordered[i]
    tied = [o for t, o in ordered if t == key]
    if len(tied) > 1:
        raise AmbiguousMemory(
            f"the {ordinal_word(k)} {what} is ambiguous: {_ids(tied)} share the same time {key}"
        )
    return obj


def kth_appeared(snapshot: MemorySnapshot, what: str | Phrase, k: int) -> ObjectRecord:
    """The k-th object of a class to appear (first observation time, paper Section 2.2)."""
    found = find(snapshot, what)
    ordered = sorted(((o.first_seen, o) for o in found), key=lambda p: p[0])
    return _kth(ordered, k, f"{_phrase(what)} to appear")


def movers(snapshot: MemorySnapshot, what: str | Phrase | None = None) -> list[tuple[float, ObjectRecord]]:
    """Objects with a motion event, ordered by their first motion onset."""
    found = snapshot.objects if what is None else find(snapshot, what)
    moved = [(o.motion_events[0].start, o) for o in found if o.motion_events]
    return sorted(moved, key=lambda p: p[0])


def kth_mover(snapshot: MemorySnapshot, k: int, what: str | Phrase | None = None) -> ObjectRecord:
    """The k-th object (of a class, if given) to start moving."""
    name = f"{_phrase(what)} to move" if what is not None else "object to move"
    return _kth(movers(snapshot, what), k, name)


def pre_motion_pose(obj: ObjectRecord, event: int = 0) -> list[float]:
    """The rest pose an object left at its (first, by default) motion onset."""
    if not obj.motion_events:
        raise MemoryQueryError(f"{obj.id} ({obj.label}) never moved, so it has no pre-motion pose")
    if not -len(obj.motion_events) <= event < len(obj.motion_events):
        raise MemoryQueryError(f"{obj.id} has {len(obj.motion_events)} motion events, not {event + 1}")
    return list(obj.motion_events[event].pre_motion_position)


def cover_containing(
    snapshot: MemorySnapshot, what: str | Phrase, cover: str | Phrase | None = None
) -> ObjectRecord:
    """The cover the named object vanished beneath (its containment edge), optionally of a cover class."""
    found = find(snapshot, what)
    if not found:
        raise MemoryQueryError(f"no {_phrase(what)} in memory")
    contained = [o for o in found if o.contained_in is not None]
    if not contained:
        raise MemoryQueryError(
            f"no cover contains the {_phrase(what)}: {_ids(found)} has no containment edge"
        )
    by_id = snapshot.by_id()
    covers: dict[str, ObjectRecord] = {}
    for o in contained:
        assert o.contained_in is not None
        c = by_id.get(o.contained_in)
        if c is None:
            raise MemoryQueryError(f"{o.id} is contained in {o.contained_in}, which is not in memory")
        covers[c.id] = c
    if len(covers) > 1:
        raise AmbiguousMemory(f"several covers contain a {_phrase(what)}: {_ids(covers.values())}")
    (result,) = covers.values()
    if cover is not None and not _phrase(cover).matches(result.label):
        raise MemoryQueryError(
            f"the {_phrase(what)} is under {result.id} ({result.label}), which is not a {_phrase(cover)}"
        )
    return result


def colocated(
    snapshot: MemorySnapshot, obj: ObjectRecord, *, radius: float, exclude: Iterable[str] = ()
) -> ObjectRecord | None:
    """The visible track (of another label) now at an object's last pose, within `radius` (planar,
    `QueryConfig.colocated_radius_m`): after a recolouring (T6) it is the same physical object under its new
    label. None if there is none; several equally near within radius is ambiguous."""
    skip = set(exclude) | {obj.id}
    near = [
        (_planar(o.position, obj.position), o)
        for o in snapshot.objects
        if o.id not in skip and o.state == "visible" and o.label != obj.label
    ]
    near = sorted((p for p in near if p[0] <= radius), key=lambda p: p[0])
    if not near:
        return None
    if len(near) > 1 and near[1][0] == near[0][0]:
        raise AmbiguousMemory(f"two tracks are equally near {obj.id}: {_ids([near[0][1], near[1][1]])}")
    return near[0][1]


def recoloured(
    snapshot: MemorySnapshot, what: str | Phrase, claimed: Iterable[str] = (), *, radius: float
) -> list[tuple[ObjectRecord, ObjectRecord]]:
    """Sorting by original colour (T6): (original track, its current track) for every track the phrase
    names ("red cube": the originally red cubes), in order of appearance. The current track is the visible
    track of another label now at the original's last pose, within `radius` (the same physical object,
    recoloured in place: `colocated`), or the original itself when nothing replaced it. No current track
    serves two originals."""
    taken = set(claimed)
    out = []
    for original in sorted(find(snapshot, what), key=lambda o: (o.first_seen, o.id)):
        now = colocated(snapshot, original, radius=radius, exclude=taken) or original
        if now.id in taken:
            raise AmbiguousMemory(f"{now.id} is the current track of two original objects")
        taken.add(now.id)
        out.append((original, now))
    if not out:
        raise MemoryQueryError(f"no {_phrase(what)} in memory, now or before")
    return out


# -- ordinals ----------------------------------------------------------------------------------------------

ORDINALS: dict[str, int] = {
    "first": 1,
    "earliest": 1,
    "second": 2,
    "third": 3,
    "fourth": 4,
    "fifth": 5,
    "sixth": 6,
    "seventh": 7,
    "eighth": 8,
    "ninth": 9,
    "tenth": 10,
    "last": -1,
    "latest": -1,
    "final": -1,
}
_ORDINAL_RE = re.compile(r"^(\d+)(?:st|nd|rd|th)$")


def ordinal_value(word: str) -> int | None:
    w = word.lower()
    if w in ORDINALS:
        return ORDINALS[w]
    m = _ORDINAL_RE.match(w)
    return int(m.group(1)) if m else None


def ordinal_word(k: int) -> str:
    if k == -1:
        return "last"
    names = {v: n for n, v in ORDINALS.items() if v > 0 and n != "earliest"}
    return names.get(k, f"{k}th")


# -- the generic surface (HTTP routes, tool calling) -------------------------------------------------------


def _answer(obj: ObjectRecord) -> dict[str, Any]:
    return {"track_id": obj.id, "label": obj.label, "position": list(obj.position), "state": obj.state}


def _on(params: Mapping[str, str]) -> dict[str, Any]:
    """`on` and the places it is judged by (the `places` parameter, JSON {name: [x, y, z]})."""
    if not params.get("on"):
        return {}
    if not params.get("places"):
        raise QueryParamError(
            f"parameter 'on' ({params['on']!r}) needs 'places': a JSON object of the named places to judge "
            'it by, e.g. {"table A": [0, 0, 0], "table B": [0, 2, 0]} (an episode publishes its tables)'
        )
    try:
        data = json.loads(params["places"])
    except json.JSONDecodeError as exc:
        raise QueryParamError(f"parameter 'places' is not JSON: {exc.msg} at char {exc.pos}") from None
    try:
        return {"on": params["on"], "places": parse_places(data)}
    except ValueError as exc:
        raise QueryParamError(f"parameter 'places' {exc}") from None


def parse_places(data: object) -> dict[str, list[float]]:
    """Places read from JSON: an object mapping names to [x, y, z] (finite numbers); ValueError otherwise."""
    ok = isinstance(data, dict) and all(
        isinstance(v, list)
        and len(v) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        for v in data.values()
    )
    if not ok or not isinstance(data, dict):
        raise ValueError("must be a JSON object mapping names to [x, y, z]")
    return {str(k): [float(x) for x in v] for k, v in data.items()}


def _int(params: Mapping[str, str], key: str) -> int:
    try:
        return int(params[key])
    except ValueError:
        raise QueryParamError(f"parameter {key!r} must be an integer, got {params[key]!r}") from None


@dataclass(frozen=True)
class Query:
    """One public query: its parameters (name -> description) and how to answer it."""

    description: str
    params: dict[str, str]
    optional: tuple[str, ...]
    answer: Callable[[MemorySnapshot, Mapping[str, str], QueryConfig], dict[str, Any]]
    kind: Literal["object", "point", "list"] = "object"


_PLACES = {
    "places": "JSON object of named places, e.g. the episode's tables: "
    '{"table A": [0, 0, 0], "table B": [0, 2, 0]} (needed with \'on\')'
}

QUERIES: dict[str, Query] = {
    "object": Query(
        "the one current object a phrase names (visible tracks first)",
        {
            "phrase": "object phrase, e.g. 'red cube'",
            "on": "table name, e.g. 'table B' (optional)",
            **_PLACES,
        },
        ("on", "places"),
        lambda s, p, c: _answer(the_object(s, p["phrase"], **_on(p))),
    ),
    "last_location": Query(
        "the last detected pose of the object a phrase names (vanished tracks first)",
        {
            "phrase": "object phrase, e.g. 'green cube'",
            "on": "table name, e.g. 'table A' (optional)",
            **_PLACES,
        },
        ("on", "places"),
        lambda s, p, c: _answer(vanished_object(s, p["phrase"], **_on(p))),
    ),
    "kth_appeared": Query(
        "the k-th object of a class to appear (by first_seen; k=-1 is the last)",
        {"phrase": "class phrase, e.g. 'marker'", "k": "1-based rank"},
        (),
        lambda s, p, c: _answer(kth_appeared(s, p["phrase"], _int(p, "k"))),
    ),
    "kth_mover": Query(
        "the k-th object (of a class, if given) to start moving, by first motion onset",
        {"k": "1-based rank", "phrase": "class phrase, e.g. 'cube' (optional)"},
        ("phrase",),
        lambda s, p, c: _answer(kth_mover(s, _int(p, "k"), p.get("phrase"))),
    ),
    "pre_motion_pose": Query(
        "the rest pose a track left at its first motion onset",
        {"track_id": "a track id from memory"},
        (),
        lambda s, p, c: {"track_id": p["track_id"], "point": pre_motion_pose(_by_id(s, p["track_id"]))},
        "point",
    ),
    "cover_containing": Query(
        "the cover the object a phrase names vanished beneath",
        {"phrase": "object phrase, e.g. 'red cube'"},
        (),
        lambda s, p, c: _answer(cover_containing(s, p["phrase"])),
    ),
    "recoloured": Query(
        "sorting by original colour: the current track of every object the phrase named originally",
        {"phrase": "original class phrase, e.g. 'red cube'"},
        (),
        lambda s, p, c: {
            "tracks": [
                {**_answer(now), "original_id": o.id}
                for o, now in recoloured(s, p["phrase"], radius=c.colocated_radius_m)
            ]
        },
        "list",
    ),
}


def _by_id(snapshot: MemorySnapshot, track_id: str) -> ObjectRecord:
    obj = snapshot.by_id().get(track_id)
    if obj is None:
        raise MemoryQueryError(f"no track {track_id!r} in memory")
    return obj


def run_query(
    snapshot: MemorySnapshot, name: str, params: Mapping[str, str], config: QueryConfig | None = None
) -> dict[str, Any]:
    """Answer a public query by name with string parameters (as from a URL query string), under `config`'s
    thresholds (default: `QueryConfig()`)."""
    query = QUERIES.get(name)
    if query is None:
        raise QueryParamError(f"unknown query {name!r}; known: {sorted(QUERIES)}")
    missing = [k for k in query.params if k not in params and k not in query.optional]
    if missing:
        raise QueryParamError(f"query {name!r} needs parameters {missing}")
    unknown = sorted(set(params) - set(query.params))
    if unknown:
        raise QueryParamError(f"query {name!r} has no parameters {unknown}; it takes {sorted(query.params)}")
    return {"query": name, **query.answer(snapshot, params, config or QueryConfig())}


def tool_specs() -> list[dict[str, Any]]:
    """The queries as OpenAI-style function tools (JSON Schema parameters), for a tool-calling planner."""
    return [
        {
            "type": "function",
            "function": {
                "name": name,
                "description": q.description,
                "parameters": {
                    "type": "object",
                    "properties": {k: {"type": "string", "description": d} for k, d in q.params.items()},
                    "required": [k for k in q.params if k not in q.optional],
                },
            },
        }
        for name, q in QUERIES.items()
    ]


def http_status(exc: MemoryQueryError) -> int:
    """The HTTP status for a query failure: 400 bad parameters, 409 ambiguous memory, 404 no answer."""
    if isinstance(exc, QueryParamError):
        return 400
    if isinstance(exc, AmbiguousMemory):
        return 409
    return 404
