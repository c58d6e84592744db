"""FrameSamp through the harness, against a local model server speaking the OpenAI chat/completions
protocol on loopback (the cloud VLM cannot be reached here): the answer's frames reach the metric's frame
constraints, a malformed answer is a memory failure, and the qualitative figure carries FrameSamp's ring."""

from __future__ import annotations

import json
import socket
import threading
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from occ4m.eval.cli import main as eval_main
from occ4m.eval.harness import result_path
from occ4m.recording import episode_dir, load_episode

pytestmark = pytest.mark.sim

TASK, SEEDS = "T1c", (0, 1)


class ChatServer:
    """uvicorn + FastAPI on 127.0.0.1 answering POST /chat/completions with queued message texts."""

    def __init__(self) -> None:
        self.answers: deque[str] = deque()
        self.requests: list[dict[str, Any]] = []
        app = FastAPI()

        @app.post("/v1/chat/completions")
        async def chat(request: Request) -> JSONResponse:
            self.requests.append(json.loads(await request.body()))
            text = self.answers.popleft() if self.answers else ""
            return JSONResponse(
                {
                    "id": "chatcmpl-local", "object": "chat.completion", "created": 0, "model": "local",
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                                 "finish_reason": "stop", "logprobs": None}],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
                }
            )  # fmt: skip

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(64)  # connections wait in the backlog until uvicorn accepts: no start-up race
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}/v1"

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.sock.close()


@pytest.fixture
def chat_server(monkeypatch: pytest.MonkeyPatch) -> Iterator[ChatServer]:
    server = ChatServer()
    for var in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("OPENAI_BASE_URL", server.url)
    yield server
    server.close()


def test_framesamp_answers_are_scored_with_their_frames(
    recordings: Path, chat_server: ChatServer, tmp_path: Path
) -> None:
    last = load_episode(episode_dir(recordings, TASK, SEEDS[0])).num_frames - 1
    # seed 0: a well-formed answer in the final frame; seed 1: its place in an earlier frame, which T1c
    # forbids (FrameSamp refuses it, the paper's protocol: a memory failure, not re-prompted)
    for place_frame in (last, 0):
        answer = {"pick": [400, 500], "place": [500, 500], "pick_label": "red cube", "pick_frame": last}
        chat_server.answers.append(json.dumps([answer | {"place_frame": place_frame}]))
    argv = ["--tasks", TASK, "--seeds", ",".join(map(str, SEEDS)), "--methods", "occ4m,framesamp"]
    argv += ["--framesamp-backend", "openai", "--recordings", str(recordings), "--out", str(tmp_path)]
    assert eval_main([*argv, "--no-progress"]) == 0
    assert len(chat_server.requests) == len(SEEDS)  # one call per episode, not re-prompted
    first = json.loads(result_path(tmp_path, "framesamp", TASK, SEEDS[0]).read_text())
    tr = first["decision"]["transfers"][0]
    assert (tr["pick_frame"], tr["place_frame"]) == (last, last) and tr["pick_label"] == "red cube"
    err = first["memory"]["error_m"]  # the centre pixel, back-projected: scored by its distance
    assert err is not None and first["memory"]["success"] == (err < 0.05)
    second = json.loads(result_path(tmp_path, "framesamp", TASK, SEEDS[1]).read_text())
    assert not second["memory"]["success"] and "frame" in second["decision"]["error"]
    res = json.loads((tmp_path / "results.json").read_text())
    assert (
        res["methods"]["framesamp"]["conditions"][TASK]["memory_success"]
        == float(first["memory"]["success"]) / 2
    )
    assert "| FrameSamp |" in (tmp_path / "results.md").read_text()
    assert (tmp_path / "figures" / f"qualitative_{TASK}_{SEEDS[0]}.png").exists()
