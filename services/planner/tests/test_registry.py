"""Backends by registry: the built-in ones register themselves, a new one is one decorated function or class,
and every entry point (plan, PlannerConfig, the CLI, a plan request) accepts exactly the registered names."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from occ4m.cli import main as occ4m_main
from occ4m.planner import (
    BACKENDS,
    MODELS,
    BackendError,
    PlannerConfig,
    make_model,
    plan,
    register_backend,
    register_model,
)
from occ4m.planner.llm import GeminiModel, OpenAIModel, Part
from occ4m.planner.rules import plan_rules
from occ4m.planner.service import PlanRequest
from occ4m.queries import Places
from occ4m.schemas import MemorySnapshot, Plan, PlanStep, Target

GOAL = "Put the red cube where the green cube was."


@pytest.fixture
def registry() -> Iterator[None]:
    """Whatever a test registers is gone after it."""
    backends, models = dict(BACKENDS), dict(MODELS)
    yield
    BACKENDS.clear()
    BACKENDS.update(backends)
    MODELS.clear()
    MODELS.update(models)


def test_the_builtin_backends_register_themselves() -> None:
    assert set(BACKENDS) == {"rules", "gemini", "openai"}
    assert BACKENDS["rules"] is plan_rules
    assert set(MODELS) == {"gemini", "openai"}
    assert isinstance(make_model("gemini"), GeminiModel) and isinstance(make_model("openai"), OpenAIModel)
    cfg = PlannerConfig.model_validate({"openai": {"model": "qwen2.5:7b"}})
    assert make_model("openai", cfg).name == "openai:qwen2.5:7b"
    with pytest.raises(BackendError, match="the model backends are gemini, openai"):
        make_model("rules")


def test_a_registered_backend_is_accepted_everywhere(
    registry: None, scenes: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calls: list[tuple[str, Places | None, PlannerConfig]] = []

    @register_backend("first-object")
    def first_object(
        goal: str, snapshot: MemorySnapshot, *, places: Places | None, config: PlannerConfig
    ) -> Plan:
        calls.append((goal, places, config))
        target = Target(track_id=snapshot.objects[0].id)
        return Plan(steps=[PlanStep(skill="pick", target=target)], goal=goal, backend="first-object")

    snapshot, _ = scenes.t1()
    places = {"left bin": [0.1, 0.2, 0.0]}
    got = plan(GOAL, snapshot, "first-object", places=places)
    assert got.backend == "first-object" and got.steps[0].target.track_id == snapshot.objects[0].id
    assert calls[-1][:2] == (GOAL, places)
    cfg = PlannerConfig(backend="first-object")
    assert plan(GOAL, snapshot, config=cfg).backend == "first-object" and calls[-1][2] is cfg
    assert PlanRequest(goal=GOAL, backend="first-object").backend == "first-object"

    snap = tmp_path / "snap.json"
    snap.write_text(snapshot.model_dump_json())
    assert occ4m_main(["plan", GOAL, str(snap), "--backend", "first-object"]) == 0
    assert '"backend": "first-object"' in capsys.readouterr().out

    with pytest.raises(ValueError, match="registered twice"):
        register_backend("first-object")(first_object)


def test_a_registered_model_is_a_backend_and_a_model(registry: None, scenes: Any, steps_of: Any) -> None:
    snapshot, want = scenes.t1()

    @register_model("canned")
    class Canned:
        """Answers the ground-truth plan of the T1 scene."""

        name = "canned:v1"

        @classmethod
        def from_config(cls, config: PlannerConfig) -> Canned:
            return cls()

        def generate(self, system: str, parts: Sequence[Part], schema: dict[str, Any] | None = None) -> str:
            return Plan.model_validate({"steps": want}).model_dump_json(exclude_none=True)

    result = plan(GOAL, snapshot, "canned")
    assert result.backend == "canned:v1" and steps_of(result) == want
    assert isinstance(make_model("canned"), Canned)


def test_unknown_names_are_refused_naming_the_registered_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValidationError, match="choose one of gemini, openai, rules"):
        PlannerConfig(backend="claude")
    with pytest.raises(ValidationError, match="choose one of gemini, openai, rules"):
        PlanRequest(goal=GOAL, backend="claude")
    (tmp_path / "c.json").write_text('{"backend": "claude"}')
    (tmp_path / "s.json").write_text('{"t": 0, "frame": 0, "objects": []}')
    assert occ4m_main(["plan", GOAL, str(tmp_path / "s.json"), "--config", str(tmp_path / "c.json")]) == 2
    assert "choose one of gemini, openai, rules" in capsys.readouterr().err
