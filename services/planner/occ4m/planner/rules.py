"""The `rules` backend: compiles a goal text into memory queries (`occ4m.queries`), offline and
deterministic. It covers the task families' goal phrasings (T1-T6) and close paraphrases, for any colours and
labels present in memory; anything else is `GoalNotUnderstood`, naming the LLM backends.

A goal is a sequence of clauses ("pick X and place it at Y", "put X on Y, and Z on the second"), each an
object reference and an optional place reference:

objects   "the red cube" | "the red cube from table B" | "the second cube that moved" | "the cube that moved
          second" | "the grey cover containing the red cube" | "the cup hiding the red cube" | "it"
places    "where the green cube was" | "the last location of the green cube" | "the green cube's old spot" |
          "the marker that appeared first" | "the first marker to appear" | "the second (one)" |
          "the first mover's pre-motion pose" | "where the cube that moved first started" |
          "the remembered location of the red sign on table A" | a named place ("the red bin") | [x, y, z]

Sorting by original colour (T6) is its own form: "sort the cubes into the bins by their original colour",
"put the originally red cubes in the red bin and the originally green ones in the green bin".

Picks target tracks (`{"track_id"}`: the executor follows the live object); places are points copied from
memory or from the given places (`{"point"}`: a fixed historical place). Nothing is estimated, and no scene
layout is assumed: "table B" and "the left bin" are the caller's `places`, the thresholds `PlannerConfig`'s.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

from occ4m import queries as q
from occ4m.planner.config import PlannerConfig
from occ4m.planner.errors import GoalNotUnderstood, MemoryQueryError, PlanningError
from occ4m.planner.registry import register_backend
from occ4m.schemas import MemorySnapshot, ObjectRecord, Plan, PlanStep, Target

#: Nouns understood even before memory holds such an object.
BASE_NOUNS = frozenset({"cube", "marker", "sign", "cover", "bin", "object", "item", "thing"})
_ANY_NOUNS = frozenset({"object", "item", "thing"})

PICK_VERBS = frozenset({"pick", "grab", "grasp", "take", "lift", "get", "retrieve", "fetch", "collect"})
PLACE_VERBS = frozenset(
    {"place", "put", "set", "move", "bring", "carry", "transfer", "relocate", "return", "lay", "deposit"}
)
DROP_VERBS = frozenset({"drop", "release", "toss", "throw"})
#: Words dropped at the start of a clause ("then put ..."); the sequence words only before a verb ("first
#: put ...", not "first marker ...").
_FILLER = frozenset({"please", "now", "then", "and", "finally", "next", "also", "lastly"})
_SEQUENCE = frozenset({"first", "after"})

MOVER_WORDS = frozenset({"moved", "mover", "moving", "move", "moves", "displaced", "shifted"})
APPEAR_WORDS = frozenset(
    {"appeared", "appear", "appearing", "appears", "showed", "show", "shown", "arrived", "came", "emerged"}
)
PREMOTION_WORDS = frozenset(
    {"premotion", "before", "started", "starting", "start", "original", "originally", "initial",
     "initially", "rest", "resting", "began", "beginning"}
)  # fmt: skip
COVER_RELATIONS = (
    "containing", "contains", "covering", "covers", "hiding", "hides", "holding", "holds", "concealing",
    "conceals", "over", "above", "with",
)  # fmt: skip
PRONOUNS = frozenset({"it", "them", "this", "that", "this one", "that one", "the same one"})
#: Words that carry no identity in an object or place phrase.
STOP = frozenset(
    {"the", "a", "an", "of", "where", "was", "were", "is", "are", "used", "to", "be", "had", "been", "has",
     "last", "lastly", "remembered", "previous", "previously", "former", "formerly", "old", "its", "their",
     "location", "position", "place", "spot", "pose", "point", "site", "'s", "at", "on", "onto", "in",
     "into", "inside", "over", "seen", "stood", "sat", "lay", "once", "it", "vanished", "disappeared",
     "gone", "went", "missing", "current", "currently", "same", "exact", "exactly", "that", "which", "back",
     "top", "one", "then", "sitting", "standing", "lying", "located", "left", "observed", "recorded",
     "known", "stored", "memorised", "memorized", "latest", "most", "recent", "recently",
     "right", "just", "before", "did", "does", "do", "first", "time"}
)  # fmt: skip
PLACE_PREPS = ("where", "at", "on", "onto", "to", "into", "in", "inside", "over", "back")
PICK_PLACE_PREPS = ("where", "to", "into", "onto")

_NUM = r"-?\d+(?:\.\d+)?"
_POINT_RE = re.compile(rf"[\[(]\s*({_NUM})\s*,\s*({_NUM})\s*(?:,\s*({_NUM})\s*)?[\])]")
_TABLE_RE = re.compile(r"\b(?:on|from|at|of|off)?\s*(?:the\s+)?table\s+([a-z0-9])\b")
_CLAUSE_SPLIT = re.compile(
    r"\s*(?:;|\.(?:\s+|$)|,?\s+and\s+then\s+|,?\s+then\s+|,\s*and\s+|\s+and\s+|,\s*)\s*"
)
_SORT_RE = re.compile(
    r"\bsort\w*\b|\b(?:originally|initially|formerly)\b|\b(?:original|initial|former|previous|old|first)\s+colou?rs?\b"
    r"|\b(?:that|which)\s+(?:were|was|used\s+to\s+be)\s+\w+\s+(?:in|into|to|on|onto|go|goes)\b"
    r"|\b(?:turned|recolou?red|repainted)\b"
)
_TURNED_RE = re.compile(
    r"\b(?:turned|turn|became|become|now|recolou?red|painted|changed|change)\s+(?:to\s+|into\s+|in\s+)?(?:all\s+)?(\w+)"
)
#: Goals the rules refuse rather than misread: negations, and places relative to an object (memory holds
#: object poses, not free space around them).
_NEGATION_RE = re.compile(r"\b(?:not|never|except|without|other\s+than|none)\b|n't\b")
_RELATION_RE = re.compile(
    r"\b(?:(?:to\s+the\s+)?(?:left|right)\s+(?:of|side\s+of)|next\s+to|beside|besides|near|nearby|behind|"
    r"in\s+front\s+of|between|close\s+to|away\s+from|far\s+from|opposite)\b"
)
BIN_NOUNS = frozenset({"bin", "box", "tray", "basket", "crate", "bucket", "container"})


# -- references --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjRef:
    kind: str  # "phrase" | "mover" | "appeared" | "cover" | "pronoun"
    phrase: str | None = None
    k: int = 0
    inner: str | None = None  # for "cover": the contained object's phrase
    on: str | None = None  # table qualifier


@dataclass(frozen=True)
class PlaceRef:
    kind: str  # "last" | "appeared" | "premotion" | "named" | "point" | "ellipsis"
    phrase: str | None = None
    k: int = 0
    on: str | None = None
    point: tuple[float, float, float] | None = None


@dataclass
class Clause:
    verb: str  # "pick" | "place" | "drop"
    obj: ObjRef
    place: PlaceRef | None


@dataclass
class Vocabulary:
    nouns: frozenset[str]
    places: dict[str, list[float]]
    points: list[tuple[float, float, float]] = field(default_factory=list)


# -- text normalisation ------------------------------------------------------------------------------------


def _normalise(goal: str, vocab: Vocabulary) -> str:
    text = goal.lower().replace("’", "'")

    def point(m: re.Match[str]) -> str:
        z = float(m.group(3)) if m.group(3) is not None else 0.0
        vocab.points.append((float(m.group(1)), float(m.group(2)), z))
        return f" @pt{len(vocab.points) - 1} "

    text = _POINT_RE.sub(point, text)
    text = re.sub(r"\bpre[\s-]?motion\b", "premotion", text)
    text = re.sub(r"\b(pick|lift|take|grab|get)\s+up\b", r"\1", text)
    text = re.sub(r"\bput\s+down\b", "put", text)
    text = re.sub(r"\b(on|in)\s+top\s+of\b", "over", text)
    text = re.sub(r"(\w)'s\b", r"\1 's", text)
    text = re.sub(r"[\"!?:]", " ", text)
    text = _TABLE_RE.sub(lambda m: f" @table_{m.group(1)} ", text)
    return " ".join(text.split())


def _table_name(token: str) -> str:
    return "table " + token.removeprefix("@table_").upper()


# -- parsing references --------------------------------------------------------------------------------------


def _split_tables(words: list[str]) -> tuple[list[str], str | None]:
    tables = [w for w in words if w.startswith("@table_")]
    rest = [w for w in words if not w.startswith("@table_")]
    if len(set(tables)) > 1:
        raise GoalNotUnderstood(f"one phrase names two tables: {' '.join(words)!r}")
    return rest, _table_name(tables[0]) if tables else None


def _ordinal(words: list[str]) -> int | None:
    found = [v for w in words if (v := q.ordinal_value(w)) is not None]
    return found[0] if len(found) == 1 else None


def _noun_phrase(words: list[str], vocab: Vocabulary, drop: frozenset[str] = frozenset()) -> str | None:
    """The identity words of a phrase ("red cube"), or None when they do not end in a known noun."""
    kept = [w for w in words if w not in STOP and w not in drop and q.ordinal_value(w) is None]
    kept = [w for w in kept if not w.startswith("@")]
    if not kept or q.canonical_word(kept[-1]) not in vocab.nouns:
        return None
    if q.canonical_word(kept[-1]) in _ANY_NOUNS:
        return None
    return " ".join(kept)


def _parse_obj(text: str, vocab: Vocabulary) -> ObjRef | None:
    words, on = _split_tables(text.split())
    body = " ".join(words)
    if body in PRONOUNS or body in {"the same cube", "the same object"}:
        return ObjRef("pronoun", on=on)
    for rel in COVER_RELATIONS:
        m = re.match(rf"^(?P<cover>.+?)\s+(?:that\s+|which\s+)?(?:is\s+)?{rel}\s+(?P<inner>.+)$", body)
        if m:
            cover = _noun_phrase(m["cover"].split(), vocab)
            inner = _noun_phrase(m["inner"].split(), vocab)
            if cover and inner:
                return ObjRef("cover", phrase=cover, inner=inner, on=on)
    m = re.match(
        r"^(?P<cover>.+?)\s+(?:under|beneath|underneath)\s+which\s+(?P<inner>.+?)\s+(?:is|lies|was|sits|hides)\b.*$",
        body,
    ) or re.match(
        r"^(?P<cover>.+?)\s+(?:that\s+|which\s+)?(?P<inner>the\s+.+?)\s+(?:is|was|lies|sits|went|hides)\s+"
        r"(?:hidden\s+|hiding\s+)?(?:under|beneath|underneath|in|inside)$",
        body,
    )
    if m:
        cover, inner = _noun_phrase(m["cover"].split(), vocab), _noun_phrase(m["inner"].split(), vocab)
        if cover and inner:
            return ObjRef("cover", phrase=cover, inner=inner, on=on)
    k = _ordinal(words)
    if k is not None and MOVER_WORDS & set(words):
        return ObjRef("mover", phrase=_noun_phrase(words, vocab, MOVER_WORDS), k=k, on=on)
    if k is not None and APPEAR_WORDS & set(words):
        return ObjRef("appeared", phrase=_noun_phrase(words, vocab, APPEAR_WORDS), k=k, on=on)
    phrase = _noun_phrase(words, vocab, frozenset({"from"}))
    if phrase is None:
        return None
    if k is not None:  # "the second cube": appearance order is the only order an object has by itself
        return ObjRef("appeared", phrase=phrase, k=k, on=on)
    if len(phrase.split()) != len([w for w in words if w not in STOP and w != "from"]):
        return None
    return ObjRef("phrase", phrase=phrase, on=on)


def _parse_place(text: str, vocab: Vocabulary) -> PlaceRef | None:
    words, on = _split_tables(text.split())
    points = [w for w in words if w.startswith("@pt")]
    if points:
        x, y, z = vocab.points[int(points[-1][3:])]
        return PlaceRef("point", point=(x, y, z))
    if not words:
        return None
    while words and words[0] in PLACE_PREPS:
        words = words[1:]
    body = " ".join(w for w in words if w != "the")
    if body and vocab.places:
        try:
            name, _ = q.place_lookup(vocab.places, body)
        except q.MemoryQueryError:
            pass
        else:
            if not {q.canonical_word(w) for w in words} & (vocab.nouns - BIN_NOUNS - {"table"}):
                return PlaceRef("named", phrase=name)
    k = _ordinal(words)
    wordset = set(words)
    if k is not None and (MOVER_WORDS & wordset) and (PREMOTION_WORDS & wordset):
        drop = MOVER_WORDS | PREMOTION_WORDS
        return PlaceRef("premotion", phrase=_noun_phrase(words, vocab, drop), k=k, on=on)
    if k is not None and (APPEAR_WORDS & wordset or not MOVER_WORDS & wordset):
        phrase = _noun_phrase(words, vocab, APPEAR_WORDS)
        rest = [w for w in words if w not in STOP and w not in APPEAR_WORDS and q.ordinal_value(w) is None]
        if phrase is None and not rest:
            if APPEAR_WORDS & wordset:
                return PlaceRef("appeared", phrase=None, k=k, on=on)
            return PlaceRef("ellipsis", k=k, on=on)
        if phrase is not None:
            return PlaceRef("appeared", phrase=phrase, k=k, on=on)
        return None
    if k is not None and MOVER_WORDS & wordset:  # "where the first mover is/was": its last pose
        return PlaceRef("last", phrase=None, k=k, on=on)
    phrase = _noun_phrase(words, vocab)
    if phrase is None:
        return None
    return PlaceRef("last", phrase=phrase, on=on)


def _split_clause(body: list[str], preps: Sequence[str], vocab: Vocabulary) -> tuple[ObjRef, PlaceRef] | None:
    for i in range(1, len(body)):
        w = body[i]
        if w not in preps:
            continue
        if w == "to" and i + 1 < len(body) and body[i + 1] in MOVER_WORDS | APPEAR_WORDS:
            continue  # "the first marker to appear"
        obj = _parse_obj(" ".join(body[:i]), vocab)
        place = _parse_place(" ".join(body[i:]), vocab)
        if obj is not None and place is not None:
            return obj, place
    return None


def parse_goal(goal: str, vocab: Vocabulary) -> list[Clause]:
    """The goal's transfer clauses, in order; GoalNotUnderstood for anything else."""
    text = _normalise(goal, vocab)
    clauses: list[Clause] = []
    last_verb: str | None = None
    for raw in _CLAUSE_SPLIT.split(text):
        words = raw.split()
        while words and words[0] in _FILLER | _SEQUENCE and len(words) > 1 and _verb(words[1]) is not None:
            words = words[1:]
        while words and words[0] in _FILLER:
            words = words[1:]
        if not words:
            continue
        verb = _verb(words[0])
        if verb is not None:
            body = words[1:]
        elif last_verb is not None:  # "... and the red cube on the second": the verb is elided
            verb, body = last_verb, words
        else:
            raise _not_understood(goal, f"no action verb in {raw!r}")
        if verb == "pick":
            split = _split_clause(body, PICK_PLACE_PREPS, vocab)
            if split is not None:
                clauses.append(Clause("place", split[0], split[1]))
            else:
                obj = _parse_obj(" ".join(body), vocab)
                if obj is None:
                    raise _not_understood(goal, f"cannot tell which object {raw!r} means")
                clauses.append(Clause("pick", obj, None))
        else:
            split = _split_clause(body, PLACE_PREPS, vocab)
            if split is None:
                raise _not_understood(goal, f"cannot tell what goes where in {raw!r}")
            clauses.append(Clause(verb, split[0], split[1]))
        last_verb = verb
    if not clauses:
        raise _not_understood(goal, "it is empty")
    return clauses


def _verb(word: str) -> str | None:
    if word in PICK_VERBS:
        return "pick"
    if word in PLACE_VERBS:
        return "place"
    if word in DROP_VERBS:
        return "drop"
    return None


def _not_understood(goal: str, why: str) -> GoalNotUnderstood:
    return GoalNotUnderstood(
        f"the rules planner does not understand the goal {goal!r} ({why}); it knows the task-suite "
        "phrasings (see occ4m.planner.rules). For free-form goals use an LLM backend: "
        "--backend gemini or --backend openai"
    )


# -- resolving against memory ------------------------------------------------------------------------------


class _Resolver:
    def __init__(self, snapshot: MemorySnapshot, places: dict[str, list[float]]) -> None:
        self.snapshot = snapshot
        self.places = places
        self.tables = {k: v for k, v in places.items() if q.normalise_place_name(k).startswith("table")}

    def _on(self, on: str | None) -> dict[str, object]:
        if on is None:
            return {}
        if not self.tables:
            raise MemoryQueryError(
                f"the goal names {on!r}, but no table positions were given: pass places={{'table A': "
                "[x, y, z], ...} (an episode publishes its tables)"
            )
        return {"on": on, "places": self.tables}

    def obj(self, ref: ObjRef, held: ObjectRecord | None) -> ObjectRecord:
        s = self.snapshot
        if ref.kind == "pronoun":
            if held is None:
                raise GoalNotUnderstood("the goal says 'it' before naming any object")
            return held
        if ref.kind == "cover":
            assert ref.inner is not None
            return q.cover_containing(s, ref.inner, ref.phrase)
        if ref.kind == "mover":
            return q.kth_mover(s, ref.k, ref.phrase)
        if ref.kind == "appeared":
            if ref.phrase is None:
                raise GoalNotUnderstood("an order of appearance needs a class, e.g. 'the first marker'")
            return q.kth_appeared(s, ref.phrase, ref.k)
        assert ref.phrase is not None
        return q.the_object(s, ref.phrase, **self._on(ref.on))  # type: ignore[arg-type]

    def place(self, ref: PlaceRef, previous: PlaceRef | None) -> tuple[list[float], PlaceRef]:
        s = self.snapshot
        if ref.kind == "ellipsis" or (ref.kind == "appeared" and ref.phrase is None):
            if previous is None or previous.kind not in {"appeared", "premotion"}:
                raise GoalNotUnderstood(
                    f"'the {q.ordinal_word(ref.k)}' does not say the {q.ordinal_word(ref.k)} what"
                )
            ref = PlaceRef(previous.kind, phrase=previous.phrase, k=ref.k, on=previous.on)
        if ref.kind == "point":
            assert ref.point is not None
            return list(ref.point), ref
        if ref.kind == "named":
            assert ref.phrase is not None
            return q.place_lookup(self.places, ref.phrase)[1], ref
        if ref.kind == "appeared":
            assert ref.phrase is not None
            return list(q.kth_appeared(s, ref.phrase, ref.k).position), ref
        if ref.kind == "premotion":
            return q.pre_motion_pose(q.kth_mover(s, ref.k, ref.phrase)), ref
        if ref.phrase is None:  # "where the first mover was"
            return list(q.kth_mover(s, ref.k).position), ref
        return q.last_location(s, ref.phrase, **self._on(ref.on)), ref  # type: ignore[arg-type]


def _steps_for(clauses: list[Clause], resolver: _Resolver, navigate: bool) -> list[PlanStep]:
    steps: list[PlanStep] = []
    held: ObjectRecord | None = None  # the object picked and not yet placed
    last_picked: ObjectRecord | None = None
    previous: PlaceRef | None = None
    for clause in clauses:
        obj = resolver.obj(clause.obj, last_picked)
        if held is None or obj.id != held.id:
            if held is not None:
                raise GoalNotUnderstood(f"the goal picks {obj.id} while still holding {held.id}")
            if navigate:
                steps.append(PlanStep(skill="navigate", target=Target(track_id=obj.id)))
            steps.append(PlanStep(skill="pick", target=Target(track_id=obj.id)))
        held = last_picked = obj
        if clause.place is None:
            continue
        point, previous = resolver.place(clause.place, previous)
        if navigate:
            steps.append(PlanStep(skill="navigate", target=Target(point=point)))
        steps.append(PlanStep(skill="drop" if clause.verb == "drop" else "place", target=Target(point=point)))
        held = None
    return steps


# -- T6: sorting by original colour --------------------------------------------------------------------------


def _sort_steps(goal: str, snapshot: MemorySnapshot, vocab: Vocabulary, cfg: PlannerConfig) -> list[PlanStep]:
    text = _normalise(goal, vocab)
    places = dict(vocab.places)
    for m in re.finditer(r"(?:the\s+)?(\w+(?:\s+\w+)?)\s+(?:is\s+|are\s+)?(?:at\s+|=\s*)?@pt(\d+)", text):
        places[m.group(1).removeprefix("the ")] = list(vocab.points[int(m.group(2))])
    words = [q.canonical_word(w) for w in re.findall(r"[a-z0-9@_']+", text)]
    labels = [q.Phrase.parse(o.label) for o in snapshot.objects]
    nouns = [w for w in words if w in {p.noun for p in labels} and w not in BIN_NOUNS]
    noun = "cube" if "cube" in nouns or not nouns else nouns[0]
    current = {q.canonical_word(m.group(1)) for m in _TURNED_RE.finditer(text)}
    colours: list[str] = []
    for w in words:
        if w in current or w in colours:
            continue
        if any(p.noun == noun and w in p.modifiers for p in labels):
            colours.append(w)
    radius = cfg.queries.colocated_radius_m
    if not colours:  # "sort the cubes by their original colour": the colours of the recoloured tracks
        for o in sorted(snapshot.objects, key=lambda o: (o.first_seen, o.id)):
            p = q.Phrase.parse(o.label)
            if (
                p.noun == noun
                and o.state != "visible"
                and q.colocated(snapshot, o, radius=radius) is not None
            ):
                colours += [w for w in sorted(p.modifiers) if w not in colours and w not in current]
    if not colours:
        raise _not_understood(goal, f"it names no original colour of any {noun} in memory")
    claimed: set[str] = set()
    sorted_into: list[tuple[str, list[float]]] = []
    picked: list[list[float]] = []
    for colour in colours:
        bin_point = _bin_for(colour, colours, text, places, snapshot)
        for _, now in q.recoloured(snapshot, f"{colour} {noun}", claimed, radius=radius):
            claimed.add(now.id)
            sorted_into.append((now.id, bin_point))
            picked.append(list(now.position))
    # slots nearest the objects' area first: the shortest carries, and the far corners (the edge of an
    # arm's reach) only when a bin takes more objects
    area = (
        [sum(p[0] for p in picked) / len(picked), sum(p[1] for p in picked) / len(picked)]
        if picked
        else [0, 0]
    )
    per_bin: dict[tuple[float, ...], int] = {}
    for _, bin_point in sorted_into:
        per_bin[tuple(bin_point)] = per_bin.get(tuple(bin_point), 0) + 1
    steps: list[PlanStep] = []
    filled: dict[tuple[float, ...], int] = {}
    for track_id, bin_point in sorted_into:
        key = tuple(bin_point)
        k, filled[key] = filled.get(key, 0), filled.get(key, 0) + 1
        steps.append(PlanStep(skill="pick", target=Target(track_id=track_id)))
        slot = bin_slot(bin_point, k, per_bin[key], toward=area, slot_m=cfg.bin_slot_m)
        steps.append(PlanStep(skill="place", target=Target(point=slot)))
    return steps


#: Where objects sorted into one bin go, as (dx, dy) signs from the bin's centre: one alone at the centre,
#: two to four at the corners of a square (`PlannerConfig.bin_slot_m` from the centre along x and y), so
#: that objects sharing a bin are set beside each other instead of stacked.
_CORNERS = ((1, 1), (-1, -1), (1, -1), (-1, 1))


def bin_slot(
    centre: Sequence[float], k: int, n: int, toward: Sequence[float] = (0.0, 0.0), *, slot_m: float
) -> list[float]:
    """The place point of the k-th (0-based) of n objects put into the bin at `centre`, corners `slot_m`
    off the centre taken nearest `toward` (x, y) first; a fifth and later object goes to the centre, on top
    of the others."""
    x, y, z = (float(v) for v in centre)
    if n == 1 or k >= len(_CORNERS):
        return [x, y, z]
    corners = sorted(
        _CORNERS,
        key=lambda c: (x + c[0] * slot_m - toward[0]) ** 2 + (y + c[1] * slot_m - toward[1]) ** 2,
    )
    sx, sy = corners[k]
    return [round(x + sx * slot_m, 6), round(y + sy * slot_m, 6), z]


def _bin_for(
    colour: str, colours: list[str], text: str, places: dict[str, list[float]], snapshot: MemorySnapshot
) -> list[float]:
    """Where the objects of one original colour go: an explicit "red ones into the left bin" clause, else
    the one place whose name has that colour, else a bin track of that colour in memory."""
    m = re.search(
        rf"\b{colour}\s+(?:\w+\s+)?(?:go(?:es)?\s+|belong\s+|should\s+go\s+)?(?:in|into|to|inside|onto|on)\s+"
        rf"(?:the\s+)?(?P<place>[a-z0-9 ]+?)(?=\s+and\s|,|;|\.|\s+then\s|$)",
        text,
    )
    if m and places:
        try:
            return q.place_lookup(places, m["place"])[1]
        except q.MemoryQueryError:
            pass
    named = [k for k in places if colour in {q.canonical_word(w) for w in k.split()}]
    if len(named) == 1:
        return [float(x) for x in places[named[0]]]
    if len(named) > 1:
        raise q.AmbiguousMemory(f"several places are {colour}: {sorted(named)}")
    bins = [
        o
        for o in snapshot.objects
        if (p := q.Phrase.parse(o.label)).noun in BIN_NOUNS - {"container"} and colour in p.modifiers
    ]
    if len(bins) == 1:
        return list(bins[0].position)
    raise PlanningError(
        f"no bin for the originally {colour} objects: pass places={{'{colour} bin': [x, y, z], ...}} "
        f"(or name it in the goal, e.g. '{colour} bin at [x, y, z]'); known places: {sorted(places) or 'none'}"
    )


# -- entry point ------------------------------------------------------------------------------------------


@register_backend("rules")
def plan_rules(
    goal: str,
    snapshot: MemorySnapshot,
    *,
    places: q.Places | None = None,
    config: PlannerConfig | None = None,
) -> Plan:
    """Compile the goal into memory queries and answer them. `places` names fixed task geometry (tables,
    bins: name -> [x, y, z]); `config.navigate` forces base motion before every pick and place (default:
    only when the goal names tables), `config.bin_slot_m` and `config.queries` hold the thresholds."""
    cfg = config or PlannerConfig()
    navigate = cfg.navigate
    if not goal or not goal.strip():
        raise _not_understood(goal, "it is empty")
    text = goal.lower().replace("’", "'")
    if m := _NEGATION_RE.search(text):
        raise _not_understood(
            goal, f"it negates ({m.group(0).strip()!r}); the rules compile only positive goals"
        )
    if m := _RELATION_RE.search(text):
        raise _not_understood(
            goal, f"{m.group(0)!r} asks for a place relative to an object, which memory does not hold"
        )
    nouns = BASE_NOUNS | {q.Phrase.parse(o.label).noun for o in snapshot.objects}
    given = {k: [float(x) for x in v] for k, v in (places or {}).items()}
    vocab = Vocabulary(nouns=frozenset(nouns), places=given)
    if _SORT_RE.search(goal.lower()):
        steps = _sort_steps(goal, snapshot, vocab, cfg)
        if navigate:
            steps = [m for st in steps for m in (PlanStep(skill="navigate", target=st.target), st)]
    else:
        clauses = parse_goal(goal, vocab)
        tables_named = "@table_" in _normalise(goal, Vocabulary(nouns=vocab.nouns, places={}))
        resolver = _Resolver(snapshot, given)
        steps = _steps_for(clauses, resolver, tables_named if navigate is None else navigate)
    if not steps:
        raise MemoryQueryError(f"the goal {goal!r} selects nothing in memory")
    return Plan(steps=steps, goal=goal, backend="rules")
