"""The gemini and openai backends: the real google-genai and openai clients against a local server on loopback
that speaks each REST protocol (Gemini generateContent, OpenAI chat/completions), good and malformed answers."""

from __future__ import annotations

import json
import socket
from typing import Any

import pytest

from occ4m.planner import BackendError, GeminiConfig, OpenAIConfig, PlannerConfig, PlanningError, plan
from occ4m.planner.prompt import SYSTEM_PROMPT

GOAL = "Put the red cube where the green cube was."


def gemini_config(server: Any, **kw: Any) -> PlannerConfig:
    return PlannerConfig(gemini=GeminiConfig(api_key="test-key", base_url=server.url, timeout_s=10), **kw)


def openai_config(server: Any, **kw: Any) -> PlannerConfig:
    cfg = OpenAIConfig(api_key="sk-test", base_url=server.url + "/v1", model="qwen2.5:7b", timeout_s=10)
    return PlannerConfig(openai=cfg, **kw)


def answer_text(steps: list[dict[str, Any]]) -> str:
    return json.dumps({"steps": steps})


# -- gemini -----------------------------------------------------------------------------------------------


def test_gemini_plan_and_request(scenes: Any, model_server: Any, bodies: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t1()
    model_server.answer(bodies.gemini(answer_text(want)))
    result = plan(GOAL, snapshot, "gemini", config=gemini_config(model_server))
    assert steps_of(result) == want
    assert result.backend == "gemini:gemini-2.5-flash" and result.goal == GOAL

    (req,) = model_server.requests
    assert req.path.endswith("/models/gemini-2.5-flash:generateContent")
    assert req.headers["x-goog-api-key"] == "test-key"
    body = req.body
    assert body["systemInstruction"]["parts"][0]["text"] == SYSTEM_PROMPT
    config = body["generationConfig"]
    assert config["responseMimeType"] == "application/json"
    assert config["temperature"] == 0
    schema = config.get("responseJsonSchema") or config.get("responseSchema")
    assert schema["required"] == ["steps"]
    text = body["contents"][0]["parts"][0]["text"]
    assert GOAL in text
    memory = json.loads(text.split("Memory: ", 1)[1])
    assert {o["id"] for o in memory["objects"]} == {o.id for o in snapshot.objects}


def test_gemini_model_and_key_from_environment(
    scenes: Any, model_server: Any, bodies: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    snapshot, want = scenes.t1()
    monkeypatch.setenv("GEMINI_API_KEY", "env-key")
    monkeypatch.setenv("GOOGLE_GENAI_USE_VERTEXAI", "true")  # ignored: the backend is the Gemini API
    monkeypatch.setenv("OCC4M_GEMINI_MODEL", "gemini-2.5-pro")
    monkeypatch.setenv("OCC4M_GEMINI_BASE_URL", model_server.url)
    model_server.answer(bodies.gemini(answer_text(want)))
    assert plan(GOAL, snapshot, "gemini").backend == "gemini:gemini-2.5-pro"
    (req,) = model_server.requests
    assert req.path.endswith("/models/gemini-2.5-pro:generateContent")
    assert req.headers["x-goog-api-key"] == "env-key"


def test_gemini_without_key_names_the_variable(scenes: Any, model_server: Any) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(BackendError, match="GEMINI_API_KEY"):
        plan(GOAL, snapshot, "gemini", config=PlannerConfig(gemini=GeminiConfig(base_url=model_server.url)))
    assert not model_server.requests


@pytest.mark.parametrize(
    ("status", "body", "match"),
    [
        (200, "not json at all", "malformed JSON"),
        (200, '{"steps": []}', "empty plan"),
        (200, '{"steps": [{"skill": "fly", "target": {"track_id": "obj-0"}}]}', "does not validate"),
        (
            200,
            '{"steps": [{"skill": "pick", "target": {"track_id": "obj-0", "point": [0, 0, 0]}}]}',
            "exactly one",
        ),
        (200, '{"steps": [{"skill": "pick", "target": {"track_id": "obj-99"}}]}', "not in memory"),
        (200, '{"steps": [{"skill": "place", "target": {"point": [0.3, 0.3, 0.0]}}]}', "copy coordinates"),
        (200, '"just a string"', "not a plan"),
        (200, None, "empty answer"),
        (400, "error", "400"),
        (503, "error", "503"),
    ],
)
def test_gemini_bad_answers_are_planning_failures(
    scenes: Any, model_server: Any, bodies: Any, status: int, body: str | None, match: str
) -> None:
    snapshot, _ = scenes.t1()
    payload = bodies.error(status, "model overloaded") if status != 200 else bodies.gemini(body)
    model_server.answer(payload, status=status)
    with pytest.raises(PlanningError, match=match):
        plan(GOAL, snapshot, "gemini", config=gemini_config(model_server))
    assert len(model_server.requests) == 1, "a malformed answer is not re-prompted by default"


def test_gemini_retry_option(scenes: Any, model_server: Any, bodies: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t1()
    model_server.answer(bodies.gemini("{oops"))
    model_server.answer(bodies.gemini("```json\n" + answer_text(want) + "\n```"))
    result = plan(GOAL, snapshot, "gemini", config=gemini_config(model_server, retries=1))
    assert steps_of(result) == want and len(model_server.requests) == 2
    model_server.reset()
    model_server.answer(bodies.gemini("{oops"))
    model_server.answer(bodies.gemini("{oops"))
    with pytest.raises(BackendError, match="after 2 attempts"):
        plan(GOAL, snapshot, "gemini", config=gemini_config(model_server, retries=1))


def test_unreachable_server_is_a_backend_error(scenes: Any, model_server: Any) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    snapshot, _ = scenes.t1()
    cfg = PlannerConfig(gemini=GeminiConfig(api_key="k", base_url=f"http://127.0.0.1:{port}", timeout_s=5))
    with pytest.raises(BackendError, match="request failed"):
        plan(GOAL, snapshot, "gemini", config=cfg)


# -- openai-compatible ------------------------------------------------------------------------------------------


def test_openai_plan_and_request(scenes: Any, model_server: Any, bodies: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t3()
    goal = (
        "Pick up the cube that moved second and place it where the cube that moved first was before it moved."
    )
    model_server.answer(bodies.openai(answer_text(want)))
    result = plan(goal, snapshot, "openai", config=openai_config(model_server))
    assert steps_of(result) == want and result.backend == "openai:qwen2.5:7b"

    (req,) = model_server.requests
    assert req.path == "/v1/chat/completions"
    assert req.headers["authorization"] == "Bearer sk-test"
    body = req.body
    assert body["model"] == "qwen2.5:7b" and body["temperature"] == 0
    system, user = body["messages"]
    assert system == {"role": "system", "content": SYSTEM_PROMPT}
    assert user["role"] == "user" and goal in user["content"][0]["text"]
    fmt = body["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["schema"]["required"] == ["steps"]


@pytest.mark.parametrize(("mode", "expected"), [("json_object", {"type": "json_object"}), ("none", None)])
def test_openai_response_format_modes(
    scenes: Any, model_server: Any, bodies: Any, mode: str, expected: Any
) -> None:
    snapshot, want = scenes.t1()
    model_server.answer(bodies.openai(answer_text(want)))
    cfg = openai_config(model_server)
    cfg.openai.response_format = mode  # type: ignore[assignment]
    plan(GOAL, snapshot, "openai", config=cfg)
    assert model_server.requests[0].body.get("response_format") == expected


def test_openai_local_server_needs_no_key(
    scenes: Any, model_server: Any, bodies: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    snapshot, want = scenes.t1()
    monkeypatch.setenv("OPENAI_BASE_URL", model_server.url + "/v1")
    monkeypatch.setenv("OCC4M_OPENAI_MODEL", "llama3.1")
    model_server.answer(bodies.openai(answer_text(want)))
    assert plan(GOAL, snapshot, "openai").backend == "openai:llama3.1"
    assert model_server.requests[0].body["model"] == "llama3.1"


def test_openai_without_key_or_url(scenes: Any, model_server: Any) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(BackendError, match="OPENAI_API_KEY"):
        plan(GOAL, snapshot, "openai")


@pytest.mark.parametrize(
    ("status", "body", "match"),
    [
        (200, {"text": "I think the red cube goes left."}, "malformed JSON"),
        (200, {"text": ""}, "empty answer"),
        (200, {"text": None, "refusal": "I cannot help with that"}, "refused"),
        (200, {"text": '{"steps": [{"skill": "pick"}]}'}, "needs a target"),
        (
            200,
            {"raw": {"id": "x", "object": "chat.completion", "created": 0, "model": "m", "choices": []}},
            "no choices",
        ),
        (400, {}, "400"),
        (500, {}, "500"),
    ],
)
def test_openai_bad_answers_are_planning_failures(
    scenes: Any, model_server: Any, bodies: Any, status: int, body: dict[str, Any], match: str
) -> None:
    snapshot, _ = scenes.t1()
    if status != 200:
        payload = bodies.error(status, "bad request")
    elif "raw" in body:
        payload = body["raw"]
    else:
        payload = bodies.openai(body["text"], refusal=body.get("refusal"))
    model_server.answer(payload, status=status)
    with pytest.raises(PlanningError, match=match):
        plan(GOAL, snapshot, "openai", config=openai_config(model_server))
    assert len(model_server.requests) == 1


def test_unknown_backend(scenes: Any) -> None:
    snapshot, _ = scenes.t1()
    with pytest.raises(
        PlanningError, match="unknown planner backend 'claude'; registered: gemini, openai, rules"
    ):
        plan(GOAL, snapshot, "claude")


def test_a_push_and_its_destination_come_through_the_prompt_and_are_checked_like_targets(
    scenes: Any, model_server: Any, bodies: Any, steps_of: Any
) -> None:
    snapshot, want = scenes.t1()
    cube, place = want[0]["target"], want[1]["target"]
    assert "push" in SYSTEM_PROMPT and '"to"' in SYSTEM_PROMPT
    # a model that names both target keys, one null, and a null "to" on a touch
    steps = [
        {"skill": "push", "target": {**cube, "point": None}, "to": {"track_id": None, **place}},
        {"skill": "touch", "target": cube, "to": None},
    ]
    model_server.answer(bodies.openai(answer_text(steps)))
    result = plan(GOAL, snapshot, "openai", config=openai_config(model_server))
    assert [s.skill for s in result.steps] == ["push", "touch"]
    assert result.steps[0].to is not None and result.steps[0].to.point == place["point"]
    assert result.steps[1].to is None
    schema = model_server.requests[0].body["response_format"]["json_schema"]["schema"]
    assert schema["properties"]["steps"]["items"]["properties"]["to"]["properties"].keys() == {
        "track_id",
        "point",
    }
    # a destination the memory did not give is refused like any target
    model_server.answer(
        bodies.openai(answer_text([{"skill": "push", "target": cube, "to": {"point": [0.3, 0.3, 0.0]}}]))
    )
    with pytest.raises(PlanningError, match=r"step 0 \(push\) point .* not a coordinate from memory"):
        plan(GOAL, snapshot, "openai", config=openai_config(model_server))
    model_server.answer(
        bodies.openai(answer_text([{"skill": "push", "target": cube, "to": {"track_id": "obj-99"}}]))
    )
    with pytest.raises(PlanningError, match="names track 'obj-99', not in memory"):
        plan(GOAL, snapshot, "openai", config=openai_config(model_server))
