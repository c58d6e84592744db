"""The memory's boundary: every malformed or hostile frame is rejected with a reason, counted, and leaves
the memory exactly as it was."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occ4m.memory.store import MemoryStore, Rejection, Update
from occ4m.memory.synthetic import scene
from occ4m.schemas import MemoryConfig

FRAMES = [f.model_dump_json() for f in scene(np.random.default_rng(7), 12, push=0.1)]
GOOD = json.loads(FRAMES[-1])

# JSON values a hostile sender might put anywhere
junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=20),
    st.lists(st.integers(), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)
PATHS = [
    ("t",),
    ("frame",),
    ("camera",),
    ("camera", "width"),
    ("camera", "K"),
    ("camera", "world_to_camera"),
    ("camera", "world_to_camera", 0),
    ("detections",),
    ("detections", 0),
    ("detections", 0, "label"),
    ("detections", 0, "position"),
    ("detections", 0, "position", 1),
    ("detections", 0, "score"),
    ("detections", 0, "pixel"),
]


def warmed() -> MemoryStore:
    store = MemoryStore(
        MemoryConfig(labels=["red cube", "green cube", "blue cube", "yellow cube", "grey cover"])
    )
    for f in FRAMES[:-1]:
        assert isinstance(store.ingest(f), Update)
    return store


def put(doc: object, path: tuple[str | int, ...], value: object) -> object:
    doc = json.loads(json.dumps(doc))
    node = doc
    for key in path[:-1]:
        node = node[key]  # type: ignore[index]
    node[path[-1]] = value  # type: ignore[index]
    return doc


SHARED: list[MemoryStore] = []


def shared() -> MemoryStore:
    """One warmed store for many examples: a rejection leaves it as it was, so it can be reused."""
    if not SHARED:
        SHARED.append(warmed())
    return SHARED[0]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(PATHS), value=junk)
def test_a_mangled_field_never_changes_the_memory(path, value):
    store = shared()
    before, rejected = store.snapshot_json(), sum(store.rejected.values())
    result = store.ingest(json.dumps(put(GOOD, path, value)))
    if isinstance(result, Rejection):
        assert result.detail and store.snapshot_json() == before
        assert sum(store.rejected.values()) == rejected + 1
    else:  # the mangling happened to be valid (e.g. another finite score in [0, 1]): start afresh
        SHARED.clear()


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=300))
def test_arbitrary_bytes_are_rejected_unchanged(payload):
    store = shared()
    before = store.snapshot_json()
    assert isinstance(store.ingest(payload), Rejection)
    assert store.snapshot_json() == before


@pytest.mark.parametrize(
    ("payload", "says"),
    [
        (FRAMES[-1].replace('"t":0.11', '"t":NaN'), "t"),
        (FRAMES[-1].replace('"t":0.11', '"t":1e999'), "finite"),
        (json.dumps(put(GOOD, ("detections", 0, "position", 0), 1e300)), "less than or equal to 1000000"),
        (json.dumps(put(GOOD, ("detections", 0, "position", 0), "0.1")), "valid number"),
        (json.dumps(put(GOOD, ("detections", 0, "label"), "purple dragon")), "unknown labels"),
        (json.dumps(put(GOOD, ("t",), 0.0)), "time goes backwards"),
        ("[" * 50_000 + "]" * 50_000, "recursion limit"),
        (" " * (2 << 20), "exceeds"),
        (json.dumps(put(GOOD, ("detections",), [GOOD["detections"][0]] * 1025)), "at most 1024"),
    ],
    ids=[
        "nan",
        "inf",
        "huge",
        "string-number",
        "unknown-label",
        "backwards",
        "deep",
        "too-large",
        "too-many",
    ],
)
def test_each_kind_of_bad_frame_is_named_and_counted(payload, says):
    store = warmed()
    before = store.snapshot_json()
    result = store.ingest(payload)
    assert isinstance(result, Rejection)
    assert says in result.detail
    assert store.snapshot_json() == before
    assert store.stats()["frames_rejected"] == 1


def test_a_subnormal_time_step_does_not_poison_the_memory():
    """Regression: a 5e-324 s step made the velocity infinite, the next prediction NaN, and every later
    frame of a large scene crashed the k-d tree candidate search."""
    store = MemoryStore()
    row = [{"label": "red cube", "position": [0.05 * i, 0.0, 0.02]} for i in range(70)]
    moved = [{"label": "red cube", "position": [0.05 * i + 0.01, 0.0, 0.02]} for i in range(70)]
    cam = GOOD["camera"]
    for k, (t, dets) in enumerate([(0.0, row), (5e-324, moved), (5e-324, row), (0.1, row)]):
        result = store.ingest(json.dumps({"t": t, "frame": k, "camera": cam, "detections": dets}))
        assert isinstance(result, Update), result
    assert len(store.memory) == 70
