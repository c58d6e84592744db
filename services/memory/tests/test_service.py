"""The memory service: the store's input accounting, the HTTP façade on a real uvicorn server (httpx), and
the Zenoh shell on loopback through a router, with multicast scouting off."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator

import httpx
import pytest

from occ4m import transport
from occ4m.memory.api import create_app
from occ4m.memory.service import HttpServer, MemoryService
from occ4m.memory.store import MemoryStore, Rejection, Update
from occ4m.memory.stream import replay
from occ4m.schemas import MemorySnapshot


@pytest.fixture
def store() -> MemoryStore:
    return MemoryStore()


@pytest.fixture
def http(store: MemoryStore) -> Iterator[httpx.Client]:
    with (
        HttpServer(create_app(store), "127.0.0.1", 0) as server,
        httpx.Client(base_url=server.url, timeout=10) as client,
    ):
        yield client


def test_store_counts_bad_inputs_and_leaves_the_memory_unchanged(
    shuffle: list[bytes], store: MemoryStore
) -> None:
    lines = shuffle
    assert isinstance(store.ingest(lines[1]), Update)
    before = store.snapshot_json()
    bad = [b"not json", b'{"t": 1.0}', json.dumps({**json.loads(lines[0]), "frame": -1}).encode(), lines[0]]
    results = [store.ingest(b) for b in bad]
    assert all(isinstance(r, Rejection) for r in results)
    assert [r.reason for r in results if isinstance(r, Rejection)] == ["invalid"] * 3 + ["rejected"]
    assert "time goes backwards" in results[-1].detail  # type: ignore[union-attr]
    assert store.snapshot_json() == before
    stats = store.stats()
    assert stats["frames_accepted"] == 1 and stats["frames_rejected"] == 4
    assert stats["rejected_by_reason"] == {"invalid": 3, "rejected": 1}


def test_store_calls_update_hooks_in_order_and_survives_a_failing_hook(
    shuffle: list[bytes], store: MemoryStore
) -> None:
    seen: list[int] = []
    store.on_update.append(lambda u: seen.append(u.frame.frame))

    def failing(update: Update) -> None:
        raise RuntimeError(f"hook failed at frame {update.frame.frame}")

    store.on_update.append(failing)
    for line in shuffle[:5]:
        store.ingest(line)
    assert seen == [0, 1, 2, 3, 4]
    assert store.hook_errors == 5


def test_http_serves_history_objects_events_and_health(
    shuffle: list[bytes], store: MemoryStore, http: httpx.Client
) -> None:
    assert http.get("/history").json() == {"t": None, "frame": None, "objects": []}
    lines = shuffle
    for line in lines:
        store.ingest(line)
    response = http.get("/history")
    assert response.headers["content-type"] == "application/json"
    assert response.content == replay(lines).snapshot_json()
    snapshot = MemorySnapshot.model_validate_json(response.content)
    hidden = [o for o in snapshot.objects if o.contained_in is not None]
    assert hidden and all(o.covariance and o.containment for o in hidden)  # the uncertainty per track
    first = snapshot.objects[0]
    assert http.get(f"/objects/{first.id}").json() == first.model_dump(mode="json")
    missing = http.get("/objects/obj-999")
    assert missing.status_code == 404 and "obj-999" in missing.json()["detail"]
    events = http.get("/events").json()
    assert events and [e["seq"] for e in events] == list(range(len(events)))
    assert [e["seq"] for e in http.get("/events", params={"since": 2}).json()] == list(range(2, len(events)))
    assert http.get("/events", params={"since": -1}).status_code == 422
    health = http.get("/healthz").json()
    assert health["status"] == "ok" and health["frames_accepted"] == len(lines)
    assert health["frames_rejected"] == 0 and health["tracks"] == len(snapshot.objects)
    paths = http.get("/openapi.json").json()["paths"]
    assert {"/history", "/objects/{track_id}", "/events", "/healthz"} <= set(paths)


@pytest.fixture
def shuffled(shuffle: list[bytes], store: MemoryStore) -> MemorySnapshot:
    """The store with the example stream folded in: its snapshot."""
    for line in shuffle:
        store.ingest(line)
    return MemorySnapshot.model_validate_json(store.snapshot_json())


def test_http_answers_the_planners_memory_queries_on_the_live_history(
    shuffled: MemorySnapshot, http: httpx.Client
) -> None:
    red = next(o for o in shuffled.objects if o.label == "red cube")
    answer = http.get("/query/cover_containing", params={"phrase": "red cube"})
    assert answer.status_code == 200, answer.text
    assert answer.json()["track_id"] == red.contained_in
    assert http.get("/query/cover_containing", params={"phrase": "purple cube"}).status_code == 404
    assert http.get("/query/cover_containing", params={"colour": "red"}).status_code == 400
    assert http.get("/query/no_such_query").status_code == 404
    names = {spec["function"]["name"] for spec in http.get("/queries").json()}
    assert {"cover_containing", "kth_appeared", "kth_mover", "last_location"} <= names


def test_http_query_on_a_place_is_judged_by_the_callers_places(
    shuffled: MemorySnapshot, http: httpx.Client
) -> None:
    covers = sorted((o for o in shuffled.objects if o.label == "grey cover"), key=lambda o: o.position[0])
    assert http.get("/query/object", params={"phrase": "grey cover"}).status_code == 409  # three of them
    places = {"table L": [-0.15, 0.0, 0.0], "table M": [0.0, 0.0, 0.0], "table R": [0.15, 0.0, 0.0]}
    for name, cover in zip(places, covers, strict=True):
        answer = http.get(
            "/query/object", params={"phrase": "grey cover", "on": name, "places": json.dumps(places)}
        )
        assert answer.status_code == 200, answer.text
        assert answer.json()["track_id"] == cover.id
    # the memory knows no layout of its own: `on` without places is a bad request naming what is missing
    missing = http.get("/query/object", params={"phrase": "grey cover", "on": "table R"})
    assert missing.status_code == 400 and "needs 'places'" in missing.json()["detail"]
    bad = http.get("/query/object", params={"phrase": "grey cover", "on": "table R", "places": "[1, 2]"})
    assert bad.status_code == 400
    spec = next(s for s in http.get("/queries").json() if s["function"]["name"] == "object")
    assert {"on", "places"} <= set(spec["function"]["parameters"]["properties"])


def test_memory_service_over_zenoh_matches_the_in_process_replay(shuffle: list[bytes]) -> None:
    with transport.loopback_fabric(2, robot="robot7") as (keys, (memory_session, client)):
        store = MemoryStore()
        service = MemoryService(memory_session, keys, store)
        lines = shuffle
        snapshots: list[bytes] = []
        events: list[dict[str, object]] = []
        done = threading.Event()

        def on_snapshot(sample: object) -> None:
            snapshots.append(sample.payload.to_bytes())  # type: ignore[attr-defined]
            if len(snapshots) >= len(lines):
                done.set()

        try:
            client.declare_subscriber(keys.snapshot, on_snapshot)
            client.declare_subscriber(keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
            with transport.AliveWatcher(client, keys) as watcher:
                service.declare_alive()
                assert watcher.wait(["memory"], timeout=10)
            publisher = transport.reliable_publisher(client, keys.detections)
            publisher.put(b'{"t": "soon"}')  # rejected and counted, the service carries on
            for line in lines:
                publisher.put(line)
            assert done.wait(20), f"got {len(snapshots)} of {len(lines)} snapshots"
            expected = replay(lines).snapshot_json()
            assert b'"covariance"' in expected and b'"containment"' in expected  # the uncertainty per track
            assert snapshots[-1] == expected
            [reply] = list(client.get(keys.history))
            assert reply.ok is not None and reply.ok.payload.to_bytes() == expected
            assert [e["seq"] for e in events] == list(range(len(store.events_since(0))))
            assert store.stats()["rejected_by_reason"] == {"invalid": 1}
            done.clear()
            store.reset()  # a new episode: subscribers see the empty history at once
            assert done.wait(10)
            assert json.loads(snapshots[-1]) == {"t": None, "frame": None, "objects": []}
        finally:
            service.close()
