"""The multi-host security sample (deploy/zenoh/) run on loopback: a router process with mutual TLS and
access control by certificate common name, a memory service process joined through it, and test clients
holding the other services' certificates. The certificates (a CA, one per service, a rogue CA's) are made by
deploy/zenoh/make-certs.sh here."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from occ4m import transport
from occ4m.client import LiveClient, Message
from occ4m.memory.synthetic import scene
from occ4m.memory.tracker import Memory
from occ4m.schemas import MemorySnapshot

DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
ROBOT = "secure0"
IDENTITIES = ("perception", "memory", "planner", "executor", "robot", "observer", "operator")
K = transport.Keys(ROBOT)
#: every key the loop puts on, and who may put on it: docs/DESIGN.md's key table
WRITERS = {
    K.camera_frame("shoulder"): "robot",
    K.detections: "perception",
    K.snapshot: "memory",
    K.events: "memory",
    K.cue: "executor",
    K.executor_status: "executor",
    K.robot_command: "executor",
    K.robot_state: "robot",
    K.episode: "robot",
}

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates"),
]


def certificates(folder: Path) -> None:
    """deploy/zenoh/make-certs.sh: a throw-away CA, the router's certificate for localhost / 127.0.0.1 and
    one per identity; and `rogue`: an `executor` certificate signed by another CA."""
    script = DEPLOY / "make-certs.sh"
    subprocess.run(
        ["sh", str(script), str(folder), "localhost", "127.0.0.1"], check=True, capture_output=True
    )
    subprocess.run(["sh", str(script), str(folder / "other-ca")], check=True, capture_output=True)
    for ext in ("key", "pem"):
        shutil.copy(folder / "other-ca" / f"executor.{ext}", folder / f"rogue.{ext}")


@pytest.fixture
def secure(tmp_path: Path):
    certificates(tmp_path)
    port = transport.free_port()
    router_conf = (DEPLOY / "router.json5").read_text().replace("/etc/occ4m/zenoh/", f"{tmp_path}/")
    router_conf = router_conf.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    (tmp_path / "router.json5").write_text(router_conf)
    service = (DEPLOY / "service.json5").read_text().replace("/etc/occ4m/zenoh/", f"{tmp_path}/")
    for name in (*IDENTITIES, "rogue"):
        text = service.replace("service.key", f"{name}.key").replace("service.pem", f"{name}.pem")
        (tmp_path / f"{name}.json5").write_text(text)
    # no client certificate at all: the CA only
    (tmp_path / "nocert.json5").write_text(
        "\n".join(line for line in (tmp_path / "executor.json5").read_text().splitlines()
                  if "connect_" not in line and "enable_mtls" not in line)
    )  # fmt: skip
    procs = []
    logs = (tmp_path / "router.log").open("wb"), (tmp_path / "memory.log").open("wb")
    base = ["--no-multicast", "--robot", ROBOT]
    procs.append(subprocess.Popen(
        [sys.executable, "-m", "occ4m", "router", "--zenoh-config", str(tmp_path / "router.json5"), *base],
        stdout=logs[0], stderr=subprocess.STDOUT))  # fmt: skip
    endpoint = f"tls/127.0.0.1:{port}"
    procs.append(subprocess.Popen(
        [sys.executable, "-m", "occ4m", "serve", "memory", "--port", str(transport.free_port()),
         "--zenoh-config", str(tmp_path / "memory.json5"), "--mode", "client", "--connect", endpoint, *base],
        stdout=logs[1], stderr=subprocess.STDOUT))  # fmt: skip

    def client(name: str, timeout_ms: int = 30_000) -> zenoh.Session:
        cfg = transport.TransportConfig(
            mode="client", connect=(endpoint,), multicast=False, robot=ROBOT,
            config_file=str(tmp_path / f"{name}.json5"), extra={"connect/timeout_ms": timeout_ms},
        )  # fmt: skip
        return cfg.open()

    def logs_text() -> str:
        return "\n".join(
            f"--- {n}\n" + (tmp_path / n).read_text()[-3000:] for n in ("router.log", "memory.log")
        )

    try:
        yield client, endpoint, logs_text
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=15)


def test_services_join_over_mutual_tls_and_write_only_their_own_keys(secure):
    client, _, logs = secure
    keys = K
    observer, perception = client("observer"), client("perception")
    try:
        with transport.AliveWatcher(observer, keys) as watcher:
            assert watcher.wait(["router", "memory"], timeout=40), f"memory did not join over TLS\n{logs()}"
        snapshots: list[MemorySnapshot] = []
        got = threading.Condition()

        def on_snapshot(message: Message) -> None:
            with got:
                snapshots.append(message.value)
                got.notify_all()

        live = LiveClient(observer, robot=ROBOT)
        received = live.subscribe("snapshot", on_snapshot)
        frames = list(scene(np.random.default_rng(71), 20))
        # perception may publish detections but not forge the memory's snapshot
        forged = perception.declare_publisher(keys.snapshot)
        forged.put(json.dumps({"t": 99.0, "frame": 999, "objects": []}))
        publisher = transport.reliable_publisher(perception, keys.detections)
        for f in frames:
            publisher.put(f.model_dump_json())
        with got:
            assert got.wait_for(lambda: any(s.frame == 19 for s in snapshots), 30), snapshots[-1:]
        assert [s.frame for s in snapshots] == list(range(20)), "a forged or a duplicate snapshot arrived"
        assert received.rejected == 0
        memory = Memory()
        for f in frames:
            memory.step(f)
        assert live.history() == MemorySnapshot.model_validate_json(memory.snapshot_json())
    finally:
        observer.close()
        perception.close()


def test_each_key_reaches_a_reader_only_from_its_writer(secure):
    """Every writer puts on every key of the table, the keys it may not write first, then a last message
    on one of its own; an operator subscribed to everything receives exactly the table's rows. A session's
    puts reach the router, and from it a subscriber, in order: once the last has arrived, a refused one
    that got through would have too."""
    client, _, logs = secure
    writers = sorted(set(WRITERS.values()))
    operator = client("operator")
    sessions = {w: client(w) for w in writers}
    arrived: list[tuple[str, str]] = []
    done = threading.Condition()

    def on_sample(sample: zenoh.Sample) -> None:
        with done:
            arrived.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())["from"]))
            done.notify_all()

    sub = operator.declare_subscriber(f"occ4m/{ROBOT}/**", on_sample)
    try:
        with transport.AliveWatcher(operator, K) as watcher:  # every writer's declarations are through
            assert watcher.wait(["router", "memory"], timeout=40), logs()
        own = {w: [k for k, v in WRITERS.items() if v == w] for w in writers}
        for writer, session in sessions.items():
            pubs = {k: transport.reliable_publisher(session, k) for k in WRITERS}
            for key in [k for k in WRITERS if WRITERS[k] != writer] + own[writer]:
                pubs[key].put(json.dumps({"from": writer}))
            pubs[own[writer][0]].put(json.dumps({"from": writer, "last": True}))
        expected = sorted([(k, w) for k, w in WRITERS.items()] + [(own[w][0], w) for w in writers])
        with done:
            done.wait_for(lambda: len(arrived) >= len(expected), 30)
        assert sorted(arrived) == expected, (
            f"refused writes delivered: {sorted(set(arrived) - set(expected))}; "
            f"allowed writes missing: {sorted(set(expected) - set(arrived))}"
        )
        assert (K.robot_command, "perception") not in arrived and (K.robot_command, "executor") in arrived
    finally:
        sub.undeclare()
        for s in [operator, *sessions.values()]:
            s.close()


def test_only_the_executor_asks_the_planner(secure):
    client, _, _ = secure
    planner, executor, perception = client("planner"), client("executor"), client("perception")
    try:
        queryable = planner.declare_queryable(K.plan, lambda q: q.reply(K.plan, b'{"steps": []}'))
        # the declaration reaches the router asynchronously (a loaded machine: seconds): ask until answered
        deadline, answers = time.monotonic() + 30, []
        while not answers and time.monotonic() < deadline:
            answers = [r.ok.payload.to_bytes() for r in executor.get(K.plan, timeout=2) if r.ok is not None]
        assert answers == [b'{"steps": []}']
        # perception's query is refused at the router: no reply, however long it waits
        assert [r for r in perception.get(K.plan, timeout=2) if r.ok is not None] == []
        queryable.undeclare()
    finally:
        for s in (planner, executor, perception):
            s.close()


@pytest.mark.parametrize("name", ["nocert", "rogue", "plain-tcp"])
def test_a_client_without_a_certificate_of_the_ca_is_refused(secure, name):
    client, endpoint, _ = secure
    if name == "plain-tcp":
        plain = transport.TransportConfig(
            mode="client", connect=(endpoint.replace("tls/", "tcp/"),), multicast=False,
            extra={"connect/timeout_ms": 3000},
        )  # fmt: skip
        with pytest.raises(zenoh.ZError):
            plain.open().close()
        return
    with pytest.raises(zenoh.ZError):
        client(name, timeout_ms=3000).close()
