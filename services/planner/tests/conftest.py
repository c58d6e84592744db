"""Realistic memories for the planner tests: scripted DetectionFrame streams of each task family, folded
by the real memory core (`occ4m.memory.Memory`), with the ground-truth plan each one calls for."""

from __future__ import annotations

import functools
import json
import math
import socket
import threading
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from occ4m.memory.tracker import Memory
from occ4m.schemas import CameraInfo, Detection, DetectionFrame, MemoryConfig, MemorySnapshot

Z = 0.02  # cube centre height

#: One overhead camera 2.5 m above (0, 0.8): it sees table A (around the origin) and table B (y = 1.6).
CAMERA = CameraInfo(
    name="shoulder",
    width=224,
    height=224,
    K=[[80.0, 0.0, 112.0], [0.0, 80.0, 112.0], [0.0, 0.0, 1.0]],
    world_to_camera=[[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.8], [0.0, 0.0, -1.0, 2.5]],
)

Scene = Mapping[str, Sequence[float]]  # detections of one frame: "label#n" -> position


@dataclass
class Episode:
    """A scripted observation phase; `frames` are per-frame {"label#instance": [x, y, z]}."""

    frames: list[dict[str, list[float]]] = field(default_factory=list)
    dt: float = 0.1

    def add(self, scene: Scene, n: int = 1) -> None:
        for _ in range(n):
            self.frames.append({k: list(v) for k, v in scene.items()})

    def memory(self, config: MemoryConfig | None = None) -> MemorySnapshot:
        memory = Memory(config or MemoryConfig())
        snap = memory.snapshot()
        for i, scene in enumerate(self.frames):
            dets = [Detection(label=k.split("#")[0], position=list(p)) for k, p in scene.items()]
            snap = memory.update(
                DetectionFrame(t=round(i * self.dt, 6), frame=i, camera=CAMERA, detections=dets)
            )
        return snap


def _move(scene: dict[str, list[float]], key: str, to: Sequence[float], steps: int, ep: Episode) -> None:
    start = list(scene[key])
    for s in range(1, steps + 1):
        a = s / steps
        scene[key] = [start[j] + a * (to[j] - start[j]) for j in range(3)]
        ep.add(scene)
    ep.add(scene, 4)  # come to rest


def track(snapshot: MemorySnapshot, label: str, near: Sequence[float] | None = None) -> str:
    found = [o for o in snapshot.objects if o.label == label]
    if near is not None:
        found.sort(key=lambda o: math.dist(o.position[:2], near[:2]))
    return found[0].id


@functools.cache
def t1(colours: tuple[str, str] = ("red", "green")) -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    pick, gone = colours
    ep = Episode()
    scene = {f"{pick} cube": [0.10, -0.12, Z], f"{gone} cube": [0.05, 0.18, Z], "blue cube": [-0.1, 0.0, Z]}
    ep.add(scene, 6)
    del scene[f"{gone} cube"]
    ep.add(scene, 6)
    snap = ep.memory()
    return snap, [
        {"skill": "pick", "target": {"track_id": track(snap, f"{pick} cube")}},
        {"skill": "place", "target": {"point": [0.05, 0.18, Z]}},
    ]


@functools.cache
def t2() -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    ep = Episode()
    scene = {"blue cube": [0.1, -0.15, Z], "red cube": [0.1, 0.15, Z]}
    ep.add(scene, 3)
    first, second = [-0.05, 0.2, 0.0], [-0.1, -0.2, 0.0]
    scene["green marker#1"] = first
    ep.add(scene, 3)
    del scene["green marker#1"]
    ep.add(scene, 2)
    scene["green marker#2"] = second
    ep.add(scene, 3)
    del scene["green marker#2"]
    ep.add(scene, 2)
    snap = ep.memory()
    return snap, [
        {"skill": "pick", "target": {"track_id": track(snap, "blue cube")}},
        {"skill": "place", "target": {"point": first}},
        {"skill": "pick", "target": {"track_id": track(snap, "red cube")}},
        {"skill": "place", "target": {"point": second}},
    ]


@functools.cache
def t3() -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    ep = Episode()
    scene = {"red cube": [0.1, -0.2, Z], "green cube": [0.1, 0.0, Z], "blue cube": [0.1, 0.2, Z]}
    ep.add(scene, 4)
    _move(scene, "green cube", [-0.12, 0.0, Z], 8, ep)  # first mover
    _move(scene, "blue cube", [-0.12, 0.25, Z], 8, ep)  # second mover
    _move(scene, "red cube", [-0.12, -0.25, Z], 8, ep)  # third
    snap = ep.memory()
    return snap, [
        {"skill": "pick", "target": {"track_id": track(snap, "blue cube")}},
        {"skill": "place", "target": {"point": [0.1, 0.0, Z]}},
    ]


@functools.cache
def t4(turns: int = 1) -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    """Three cubes under three identical covers, then the covers rotate `turns` thirds of a circle."""
    ep = Episode()
    r, c = 0.15, (0.0, 0.0)
    angles = {"red cube": 0.0, "green cube": 2 * math.pi / 3, "blue cube": 4 * math.pi / 3}
    pos = {k: [c[0] + r * math.cos(a), c[1] + r * math.sin(a), Z] for k, a in angles.items()}
    scene: dict[str, list[float]] = dict(pos)
    ep.add(scene, 3)
    for i, k in enumerate(angles):
        scene[f"grey cover#{i}"] = [pos[k][0], pos[k][1], 0.04]
    ep.add(scene, 2)
    for k in angles:
        del scene[k]
    ep.add(scene, 3)
    steps = 12 * turns
    for s in range(1, steps + 1):
        for i, a in enumerate(angles.values()):
            b = a + s * (2 * math.pi / 3) / 12
            scene[f"grey cover#{i}"] = [c[0] + r * math.cos(b), c[1] + r * math.sin(b), 0.04]
        ep.add(scene)
    ep.add(scene, 3)
    snap = ep.memory()
    final_red = angles["red cube"] + turns * 2 * math.pi / 3
    return snap, [
        {
            "skill": "pick",
            "target": {
                "track_id": track(snap, "grey cover", [r * math.cos(final_red), r * math.sin(final_red)])
            },
        }
    ]


#: The tables of the T5 scenes, as an episode publishes them (`EpisodeMeta.places()`).
T5_PLACES = {"table A": [0.0, 0.0, 0.0], "table B": [0.0, 1.6, 0.0]}


@functools.cache
def t5(query: str = "red", distractor: bool = False) -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    other = "blue" if query != "blue" else "green"
    ep = Episode()
    signs = {f"{query} sign": [0.1, 0.12, 0.0], f"{other} sign": [0.1, -0.12, 0.0]}
    scene: dict[str, list[float]] = dict(signs)
    ep.add(scene, 4)
    scene.clear()  # the signs are taken away (and the robot drives to table B)
    ep.add(scene, 2)
    scene.update({f"{query} cube": [0.05, 1.72, Z], f"{other} cube": [0.05, 1.48, Z]})
    if distractor:  # a sign of the query colour on table B as well
        scene[f"{query} sign#b"] = [-0.15, 1.6, 0.0]
    ep.add(scene, 4)
    snap = ep.memory()
    cube = track(snap, f"{query} cube")
    place = signs[f"{query} sign"]
    return snap, [
        {"skill": "navigate", "target": {"track_id": cube}},
        {"skill": "pick", "target": {"track_id": cube}},
        {"skill": "navigate", "target": {"point": place}},
        {"skill": "place", "target": {"point": place}},
    ]


T6_PLACES = {"red bin": [0.3, -0.35, 0.0], "green bin": [0.3, 0.35, 0.0]}


@functools.cache
def t6() -> tuple[MemorySnapshot, list[dict[str, Any]]]:
    ep = Episode()
    cubes = {
        "red cube#1": [0.1, -0.2, Z],
        "green cube#1": [0.1, 0.0, Z],
        "red cube#2": [-0.1, 0.1, Z],
        "green cube#2": [-0.1, -0.1, Z],
    }
    ep.add(cubes, 4)
    ep.add({f"blue cube#{k}": v for k, v in cubes.items()}, 4)  # recoloured in place
    snap = ep.memory()
    steps: list[dict[str, Any]] = []
    for colour in ("red", "green"):
        for k in (f"{colour} cube#1", f"{colour} cube#2"):
            steps.append({"skill": "pick", "target": {"track_id": track(snap, "blue cube", cubes[k])}})
            # a slot of the bin, not its centre: cubes sharing a bin are set beside each other
            steps.append({"skill": "place", "target": {"point": T6_PLACES[f"{colour} bin"]}, "within": 0.06})
    return snap, steps


def t6_shifted(dx: float) -> MemorySnapshot:
    """The T6 memory with each recoloured (blue) track `dx` along x off its original's last pose."""
    snap, _ = t6()
    objects = [
        o.model_copy(update={"position": [o.position[0] + dx, *o.position[1:]]})
        if o.label == "blue cube"
        else o
        for o in snap.objects
    ]
    return snap.model_copy(update={"objects": objects})


@pytest.fixture
def scenes() -> SimpleNamespace:
    return SimpleNamespace(
        t1=t1,
        t2=t2,
        t3=t3,
        t4=t4,
        t5=t5,
        t6=t6,
        t6_shifted=t6_shifted,
        T5_PLACES=T5_PLACES,
        T6_PLACES=T6_PLACES,
        Episode=Episode,
    )


@pytest.fixture
def steps_of() -> Callable[[Any], list[dict[str, Any]]]:
    def dump(plan: Any) -> list[dict[str, Any]]:
        return [s.model_dump(exclude_none=True) for s in plan.steps]

    return dump


# -- a local model server speaking the real REST protocols (Gemini generateContent, OpenAI chat/completions)


def gemini_body(text: str | None, finish: str = "STOP") -> dict[str, Any]:
    """A Gemini API generateContent response carrying `text` (None: no candidates, the prompt was blocked)."""
    if text is None:
        return {"promptFeedback": {"blockReason": "SAFETY"}, "modelVersion": "gemini-2.5-flash"}
    return {
        "candidates": [
            {"content": {"role": "model", "parts": [{"text": text}]}, "finishReason": finish, "index": 0}
        ],
        "usageMetadata": {"promptTokenCount": 10, "candidatesTokenCount": 5, "totalTokenCount": 15},
        "modelVersion": "gemini-2.5-flash",
    }


def openai_body(text: str | None, finish: str = "stop", refusal: str | None = None) -> dict[str, Any]:
    """An OpenAI chat.completion response carrying `text`."""
    message: dict[str, Any] = {"role": "assistant", "content": text}
    if refusal is not None:
        message["refusal"] = refusal
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": 0,
        "model": "test-model",
        "choices": [{"index": 0, "message": message, "finish_reason": finish, "logprobs": None}],
        "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
    }


def error_body(status: int, message: str) -> dict[str, Any]:
    """The error envelope both APIs use: {"error": {"code", "message", "status"/"type"}}."""
    return {
        "error": {"code": status, "message": message, "status": "INVALID_ARGUMENT", "type": "invalid_request"}
    }


@dataclass
class Recorded:
    method: str
    path: str
    headers: dict[str, str]
    body: Any


class ModelServer:
    """uvicorn + FastAPI on 127.0.0.1: answers every POST with the next queued (status, JSON body) and records
    the request. Queue answers with `answer(...)`; read `requests` afterwards."""

    def __init__(self) -> None:
        self.requests: list[Recorded] = []
        self._answers: deque[tuple[int, Any]] = deque()
        app = FastAPI()

        @app.post("/{path:path}")
        async def any_post(path: str, request: Request) -> JSONResponse:
            raw = await request.body()
            body = json.loads(raw) if raw else None
            self.requests.append(Recorded("POST", "/" + path, dict(request.headers), body))
            if not self._answers:
                return JSONResponse(error_body(500, "the test queued no answer"), status_code=500)
            status, payload = self._answers.popleft()
            return JSONResponse(payload, status_code=status)

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(64)  # connections wait in the backlog until uvicorn accepts: no start-up race
        self.port = self._sock.getsockname()[1]
        self._server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._sock]}, daemon=True
        )
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def answer(self, body: Any, status: int = 200) -> None:
        self._answers.append((status, body))

    def reset(self) -> None:
        self.requests.clear()
        self._answers.clear()

    def close(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=10)
        self._sock.close()


@pytest.fixture(scope="session")
def _model_server() -> Iterator[ModelServer]:
    server = ModelServer()
    yield server
    server.close()


@pytest.fixture
def model_server(_model_server: ModelServer, monkeypatch: pytest.MonkeyPatch) -> ModelServer:
    """The local model server, emptied, with every model-related environment variable cleared."""
    for var in (
        "GEMINI_API_KEY", "GOOGLE_API_KEY", "GOOGLE_GENAI_USE_VERTEXAI", "GOOGLE_CLOUD_PROJECT",
        "GOOGLE_GENAI_API_VERSION", "OPENAI_API_KEY", "OPENAI_BASE_URL", "OCC4M_GEMINI_MODEL",
        "OCC4M_GEMINI_BASE_URL", "OCC4M_OPENAI_MODEL",
    ):  # fmt: skip
        monkeypatch.delenv(var, raising=False)
    _model_server.reset()
    return _model_server


@pytest.fixture
def bodies() -> SimpleNamespace:
    return SimpleNamespace(gemini=gemini_body, openai=openai_body, error=error_body)
