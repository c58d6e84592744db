"""The planner service over real Zenoh sessions on loopback (a router, multicast scouting off): plans for a
snapshot in the request or read from memory/history, error replies for bad requests and planning failures."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from occ4m import transport
from occ4m.planner.service import PlannerService
from occ4m.schemas import Plan

T1 = "Put the red cube where the green cube was."


@pytest.fixture
def fabric() -> Iterator[tuple[zenoh.Session, zenoh.Session, transport.Keys]]:
    port = transport.free_port()
    router = transport.TransportConfig.loopback(port, mode="router").open()
    server = transport.TransportConfig.loopback(port).open()
    client = transport.TransportConfig.loopback(port).open()
    try:
        yield server, client, transport.Keys("robot3")
    finally:
        for session in (client, server, router):
            session.close()


def ask(client: zenoh.Session, keys: transport.Keys, request: Any) -> tuple[bool, Any]:
    payload = request if isinstance(request, bytes) else json.dumps(request).encode()
    (reply,) = list(client.get(keys.plan, payload=payload, timeout=30))
    if reply.ok is not None:
        return True, json.loads(reply.ok.payload.to_bytes())
    return False, json.loads(reply.err.payload.to_bytes())


def test_planner_service_over_zenoh(fabric: Any, scenes: Any, steps_of: Any) -> None:
    server, client, keys = fabric
    snapshot, want = scenes.t1()
    t6, want6 = scenes.t6()
    places = {"left bin": scenes.T6_PLACES["red bin"], "right bin": scenes.T6_PLACES["green bin"]}
    service = PlannerService(server, keys, places=places, history_timeout_s=2)
    history = server.declare_queryable(keys.history, lambda q: q.reply(keys.history, t6.model_dump_json()))
    try:
        with transport.AliveWatcher(client, keys) as watcher:
            service.declare_alive()
            assert watcher.wait(["planner"], timeout=10)

        ok, body = ask(client, keys, {"goal": T1, "snapshot": snapshot.model_dump(mode="json")})
        assert ok and steps_of(Plan.model_validate(body)) == want and body["backend"] == "rules"

        goal = "Put the cubes that were red in the left bin and the cubes that were green in the right bin."
        ok, body = ask(client, keys, {"goal": goal})  # the snapshot comes from memory/history
        assert ok, body
        assert len(body["steps"]) == len(want6)
        for got, w in zip(body["steps"], want6, strict=True):
            if "track_id" in w["target"]:
                assert got["target"] == w["target"]
            else:  # a slot of the bin
                assert math.dist(got["target"]["point"], w["target"]["point"]) <= w.get("within", 1e-3)

        ok, body = ask(client, keys, {"goal": "Juggle", "snapshot": snapshot.model_dump(mode="json")})
        assert not ok and body["kind"] == "GoalNotUnderstood" and "gemini" in body["error"]
        for bad, what in [(b"{nope", "invalid plan request"), ({"goal": T1, "colour": 1}, "colour"),
                          ({"goal": T1, "snapshot": {"objects": 3}}, "snapshot")]:  # fmt: skip
            ok, body = ask(client, keys, bad)
            assert not ok and body["kind"] == "InvalidRequest" and what in body["error"], body
        assert service.counts["plans"] == 2 and service.counts["failed:InvalidRequest"] == 3
    finally:
        history.undeclare()
        service.close()


def test_no_memory_is_a_clear_failure(fabric: Any) -> None:
    server, client, keys = fabric
    service = PlannerService(server, keys, history_timeout_s=0.5)
    try:
        with transport.AliveWatcher(client, keys) as watcher:
            service.declare_alive()
            assert watcher.wait(["planner"], timeout=10)
        ok, body = ask(client, keys, {"goal": T1})
        assert not ok and "memory/history" in body["error"]
    finally:
        service.close()


def test_occ4m_serve_planner(scenes: Any, steps_of: Any, tmp_path: Any) -> None:
    port = transport.free_port()
    router = transport.TransportConfig.loopback(port, mode="router").open()
    client = transport.TransportConfig.loopback(port).open()
    keys = transport.Keys("robot9")
    (tmp_path / "places.json").write_text(json.dumps({"left bin": [0.3, 0.3, 0.0]}))
    args = ["serve", "planner", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast",
            "--robot", "robot9", "--places", str(tmp_path / "places.json")]  # fmt: skip
    with transport.AliveWatcher(client, keys) as watcher:
        proc = subprocess.Popen([sys.executable, "-m", "occ4m", *args], stderr=subprocess.PIPE, text=True)
        try:
            assert watcher.wait(["planner"], timeout=60), "the planner never declared itself alive"
            snapshot, want = scenes.t1()
            ok, body = ask(client, keys, {"goal": T1, "snapshot": snapshot.model_dump(mode="json")})
            assert ok and steps_of(Plan.model_validate(body)) == want
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
            assert watcher.wait(["planner"], timeout=10, gone=True)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate(timeout=10)
            client.close()
            router.close()
