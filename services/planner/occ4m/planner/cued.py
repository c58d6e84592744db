"""Instructions of the observe-wait-act kind (MIKASA-Robo's, docs/mikasa.md), read as rules over the memory.

    "Observe the cube's color, wait, then touch the cube of the same color."
    "Observe the cubes shown, wait, then touch the cube whose color was not present before."
    "Observe which colored cubes appear during the cue, wait, then touch all of them in the same order as
     the cubes were shown and press the center button."
    "Push the cube onto the red target, and when the target changes color, return the cube to its original
     position."

An instruction is a sequence of clauses; "observe ..." and "wait" clauses act on nothing but say that what is
seen before the wait is the cue. What a clause's words mean over the memory:

- *the cue*: the tracks of the kind the observe clauses name (`cue_nouns`) first seen before `cue_end`
  (the moment none of them was seen any more: the wait), in appearance order (`first_seen`); "shown",
  "appear", "observe" refer to them;
- *the same colour*: a present object whose colour is the cue's (one colour);
- *not present before*: a present object whose colour no cue object had;
- *all of them*: a present object of each cue colour, in the cue's order ("in the same order") or any;
- *the <colour> <noun>*: a present object of that label (a colour word also names its darker shade, a
  "red target" may be a maroon disc);
- *original position*: the object's pre-motion pose (its first motion event's), its position when it has
  not moved.

*Present* means seen after the cue (`last_seen` at or after `cue_end`), or every track when there is no cue.
The answer is a list of `Action`s: the skill words touch, press, push (push has a destination) with a
`Target` each: a track to follow, or a fixed point. Anything not covered is `GoalNotUnderstood`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from occ4m.planner.errors import AmbiguousMemory, GoalNotUnderstood, MemoryQueryError
from occ4m.schemas import MemorySnapshot, ObjectRecord, Plan, PlanStep, Target

TOUCH_VERBS = frozenset({"touch", "tap", "reach", "poke"})
PRESS_VERBS = frozenset({"press", "push-button", "hit"})
PUSH_VERBS = frozenset({"push", "slide", "shove", "return", "bring", "move"})
OBSERVE_VERBS = frozenset({"observe", "watch", "look", "see", "remember", "wait", "memorize", "note"})
#: a colour word also names its darker shade when no object has the word itself
SHADES = {"red": ("maroon",), "cyan": ("teal",), "blue": ("navy",), "yellow": ("olive",)}
#: nouns an instruction uses for a kind of object, and the words a scene's label may carry for it
NOUN_SYNONYMS = {
    "target": ("target", "disc", "marker", "region"),
    "button": ("button",),
    "cube": ("cube", "block", "box"),
}


@dataclass(frozen=True)
class Action:
    """One skill of the answer: touch or press `target`, or push `target` to `to`."""

    skill: str
    target: Target
    to: Target | None = None
    label: str | None = None


def _colour(label: str) -> str:
    return label.split()[0]


def _noun(label: str) -> str:
    return label.split()[-1]


def _clauses(instruction: str) -> list[str]:
    text = instruction.lower().replace(";", ",").rstrip(".!")
    parts = re.split(
        r",\s*(?:and\s+)?(?:then\s+)?|\s+and\s+(?:then\s+)?(?=press|touch|push|return|tap|reach)", text
    )
    return [p.strip() for p in parts if p and p.strip()]


class _Memory:
    def __init__(self, snapshot: MemorySnapshot, cue_end: float | None, nouns: frozenset[str] | None) -> None:
        tracks = [*snapshot.objects, *snapshot.tentative]
        shown = [o for o in tracks if not nouns or _noun(o.label) in nouns]  # what the cue is about
        self.cue = sorted((o for o in shown if cue_end is not None and o.first_seen < cue_end), key=_order)
        self.present = [o for o in tracks if cue_end is None or o.last_seen >= cue_end]
        self.cue_end = cue_end

    def cue_colours(self) -> list[str]:
        if self.cue_end is None or not self.cue:
            raise MemoryQueryError("the instruction refers to a cue, but nothing was seen before the wait")
        return list(dict.fromkeys(_colour(o.label) for o in self.cue))

    def present_of(self, colour: str, noun: str | None = None) -> ObjectRecord:
        found = [
            o for o in self.present if _colour(o.label) == colour and (noun is None or _noun_ok(o, noun))
        ]
        if not found:
            raise MemoryQueryError(f"no {colour} {noun or 'object'} is present now")
        if len(found) > 1:
            raise AmbiguousMemory(f"{len(found)} {colour} objects are present: {[o.id for o in found]}")
        return found[0]

    def named(self, words: list[str]) -> ObjectRecord:
        """'the <colour> <noun>' or 'the <noun>' among the present objects (a shade when no exact colour)."""
        noun = next(
            (w for w in reversed(words) if w in NOUN_SYNONYMS or w.rstrip("s") in NOUN_SYNONYMS), None
        )
        noun = noun.rstrip("s") if noun else None
        colours = {_colour(o.label) for o in self.present}
        colour = next(
            (w for w in words if w in colours or any(s in colours for s in SHADES.get(w, ()))), None
        )
        candidates = [o for o in self.present if noun is None or _noun_ok(o, noun)]
        if colour is not None:
            exact = [o for o in candidates if _colour(o.label) == colour]
            candidates = exact or [o for o in candidates if _colour(o.label) in SHADES.get(colour, ())]
        if not candidates:
            raise MemoryQueryError(f"nothing present matches {' '.join(words)!r}")
        candidates = _one_per_place(candidates)
        if len(candidates) > 1:
            raise AmbiguousMemory(f"{' '.join(words)!r} matches {[o.id for o in candidates]}")
        return candidates[0]


#: tracks closer than this (planar, metres) are parts of one thing (a button's cap on its base)
PARTS_M = 0.03


def _one_per_place(tracks: list[ObjectRecord]) -> list[ObjectRecord]:
    """The earliest seen track of each group of tracks lying on one spot."""
    out: list[ObjectRecord] = []
    for o in sorted(tracks, key=_order):
        if all(math.dist(o.position[:2], k.position[:2]) > PARTS_M for k in out):
            out.append(o)
    return out


def _order(o: ObjectRecord) -> tuple[float, str]:
    return (o.first_seen, o.id)


def _noun_ok(o: ObjectRecord, noun: str) -> bool:
    return _noun(o.label) in NOUN_SYNONYMS.get(noun, (noun,))


def _original(o: ObjectRecord) -> Target:
    if o.motion_events:
        return Target(point=o.motion_events[0].pre_motion_position)
    return Target(point=o.position)


def cue_nouns(instruction: str) -> frozenset[str] | None:
    """What the cue shows when the instruction has a cue and a wait ("observe the cubes shown, wait, then
    ..."): the label nouns of the kind of object its observe clauses name (all kinds when they name none);
    None when there is no wait. The wait begins when no such object is seen."""
    clauses = [re.findall(r"[a-z]+", c) for c in _clauses(instruction)]
    if not any(words[:1] == ["wait"] for words in clauses):
        return None
    nouns: set[str] = set()
    for words in clauses:
        if words and words[0] in OBSERVE_VERBS and words[0] != "wait":
            for w in words:
                for key, labels in NOUN_SYNONYMS.items():
                    if w.rstrip("s") == key or w in labels:
                        nouns.update(labels)
    return frozenset(nouns)


def plan_cued(instruction: str, snapshot: MemorySnapshot, *, cue_end: float | None = None) -> list[Action]:
    """The actions an observe-wait-act instruction asks for, over the memory (see the module docstring)."""
    mem = _Memory(snapshot, cue_end, cue_nouns(instruction))
    actions: list[Action] = []
    last: ObjectRecord | None = None
    for clause in _clauses(instruction):
        words = re.findall(r"[a-z]+", clause)
        if words and words[0] == "when":  # "when the target changes color, ..." a condition, not an act
            continue
        verb = next((w for w in words if w in TOUCH_VERBS | PRESS_VERBS | PUSH_VERBS | OBSERVE_VERBS), None)
        if verb is None or verb in OBSERVE_VERBS:
            continue
        rest = words[words.index(verb) + 1 :]
        if verb in PRESS_VERBS:
            obj = mem.named(rest)
            actions.append(Action("press", Target(track_id=obj.id), label=obj.label))
        elif verb in TOUCH_VERBS:
            for obj in _touch_targets(rest, mem):
                actions.append(Action("touch", Target(track_id=obj.id), label=obj.label))
        else:
            actions.append(_push(rest, mem, last))
            last = next(o for o in mem.present if o.id == actions[-1].target.track_id)
    if not actions:
        raise GoalNotUnderstood(f"no touch, press or push in {instruction!r}")
    return actions


def _touch_targets(words: list[str], mem: _Memory) -> list[ObjectRecord]:
    text = " ".join(words)
    if "same" in words and ("color" in words or "colour" in words):
        colours = mem.cue_colours()
        if len(colours) != 1:
            raise AmbiguousMemory(f"the cue showed {len(colours)} colours, 'the same colour' needs one")
        return [mem.present_of(colours[0], "cube" if "cube" in words else None)]
    if re.search(r"\bnot (present|shown|seen)\b|\bnew\b|\bwas absent\b", text):
        seen = set(mem.cue_colours())
        new = [o for o in mem.present if _colour(o.label) not in seen]
        if len(new) != 1:
            raise AmbiguousMemory(f"{len(new)} present objects have a colour the cue did not show")
        return new
    if text.startswith("all") or "each" in words or "every" in words:
        # "all of them": the cue's colours, in the order they appeared (which also satisfies "any order")
        return [mem.present_of(c, "cube") for c in mem.cue_colours()]
    return [mem.named(words)]


def _push(words: list[str], mem: _Memory, last: ObjectRecord | None) -> Action:
    """'push the cube onto the red target' / 'return the cube to its original position'."""
    for prep in ("onto", "to", "into", "on", "back"):
        if prep in words:
            i = words.index(prep)
            obj_words, place_words = words[:i], words[i + 1 :]
            break
    else:
        raise GoalNotUnderstood(f"a push needs a destination: {' '.join(words)!r}")
    obj = last if (not obj_words or obj_words in (["it"], ["the", "cube"])) and last is not None else None
    obj = obj or mem.named(obj_words)
    if {"original", "initial", "starting", "start"} & set(place_words):
        return Action("push", Target(track_id=obj.id), to=_original(obj), label=obj.label)
    place = mem.named(place_words)
    return Action("push", Target(track_id=obj.id), to=Target(point=place.position), label=obj.label)


def as_plan(actions: list[Action], goal: str | None = None) -> Plan:
    """The actions as the executor's plan: one step each, the skill word, its target, a push's `to`."""
    steps = [PlanStep(skill=a.skill, target=a.target, to=a.to) for a in actions]
    return Plan(steps=steps, goal=goal, backend="cued")
