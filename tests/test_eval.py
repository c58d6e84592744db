"""`occ4m eval` end to end on the shared test recordings (2 seeds of every condition): every method replays
the same recordings; results.json has DESIGN.md's shape; results.md the paper's tables; figures exist; a
rerun resumes from the per-episode files; two workers give the same records as one. The oracle's plan is
read from the recording's ground truth and passes the metric as a plan, not only as the decision it is
stored as; executed plans meet the task's native criterion; oracle actions execute on simulator state."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import occ4m.eval.e2e
import occ4m.eval.episode
from conftest import TEST_SEEDS, TEST_TASKS
from occ4m.cli import main as occ4m_main
from occ4m.eval import (
    EvalConfig,
    RunConfig,
    decision_from_plan,
    evaluate,
    get_method,
    memory_success,
    result_path,
)
from occ4m.recording import Episode, episode_dir, load_episode

pytestmark = pytest.mark.sim

METHODS = ["occ4m", "oracle-actions", "oracle-memory", "oracle-plan"]


@pytest.fixture(scope="module")
def evaluated(recordings: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval")
    seeds = ",".join(map(str, TEST_SEEDS))
    argv = ["eval", "--tasks", ",".join(TEST_TASKS), "--seeds", seeds, "--methods", ",".join(METHODS)]
    argv += ["--recordings", str(recordings), "--out", str(out), "--no-progress"]
    assert occ4m_main(argv) == 0
    return out


def test_results_json_has_the_design_shape(evaluated: Path) -> None:
    res = json.loads((evaluated / "results.json").read_text())
    assert set(res) >= {"conditions", "mean", "config"}
    assert set(res["conditions"]) == set(TEST_TASKS)
    for c in res["conditions"].values():
        assert c["episodes"] == len(TEST_SEEDS)
        assert 0.0 <= c["memory_success"] <= 1.0
        assert c["e2e_success"] is None  # not run
        assert c["median_error_m"] is None or c["median_error_m"] >= 0
    assert res["config"]["primary_method"] == "occ4m"
    assert set(res["methods"]) == set(METHODS)
    # the mean averages the paper's seven Table 2 conditions (T1b is reported in the viewpoint table)
    conds = res["conditions"]
    table2 = [t for t in TEST_TASKS if t != "T1b"]
    assert res["mean"]["memory_success"] == pytest.approx(
        sum(conds[t]["memory_success"] for t in table2) / len(table2)
    )


def test_markdown_tables_and_figures(evaluated: Path) -> None:
    md = (evaluated / "results.md").read_text()
    assert "| Method | T1 | T1c | T2 | T3 | T4 | T5 | T6 | Mean |" in md
    assert "| OCC4M + oracle memory+plan |" in md and "*96.6*" in md
    assert "T1b: current frame, fixed viewpoint" in md
    figs = evaluated / "figures"
    assert (figs / "success_by_condition.png").stat().st_size > 5000
    for task in TEST_TASKS:
        assert (figs / f"qualitative_{task}_{TEST_SEEDS[0]}.png").stat().st_size > 5000


def timeless(record: dict[str, Any]) -> dict[str, Any]:
    """A result record without its wall-clock time (the one field that differs between runs)."""
    return {k: v for k, v in record.items() if k != "decision_wall_s"}


def test_rerun_resumes_and_jobs_agree(evaluated: Path, recordings: Path, tmp_path: Path) -> None:
    files = sorted((evaluated / "episodes").rglob("*.json"))
    before = {p: p.stat().st_mtime_ns for p in files}
    cfg = EvalConfig(
        tasks=list(TEST_TASKS), seeds=list(TEST_SEEDS), methods=list(METHODS), out=evaluated,
        recordings=recordings, run=RunConfig(), progress=False,
    )  # fmt: skip
    again = evaluate(cfg)
    assert {p: p.stat().st_mtime_ns for p in files} == before  # nothing recomputed
    assert sum(len(s) for t in again.values() for s in t.values()) == len(files)
    # an interrupted run: one file lost is recomputed, and equal to what it was
    lost = result_path(evaluated, "occ4m", "T3", TEST_SEEDS[0])
    old = json.loads(lost.read_text())
    lost.unlink()
    evaluate(cfg)
    assert timeless(json.loads(lost.read_text())) == timeless(old)
    # two workers give the same records
    tasks = ["T1c", "T4"]
    par = EvalConfig(tasks=tasks, seeds=list(TEST_SEEDS), methods=["occ4m"], out=tmp_path, recordings=recordings,
                     jobs=2, progress=False)  # fmt: skip
    got = evaluate(par)
    for t in tasks:
        for s in TEST_SEEDS:
            want = json.loads(result_path(evaluated, "occ4m", t, s).read_text())
            assert timeless(got["occ4m"][t][s]) == timeless(want)


def test_the_oracle_plan_passes_the_metric_as_the_plan_it_executes(recordings: Path) -> None:
    """oracle-plan stores the ground truth as its decision (a success by construction); the plan it executes
    binds each pick to a track of the oracle memory, which must be the true object (within 5 cm)."""
    for task in TEST_TASKS:
        episode = load_episode(episode_dir(recordings, task, TEST_SEEDS[0]))
        out = get_method("oracle-plan").run(episode, RunConfig())
        assert out.plan is not None and out.snapshot is not None
        assert any(s.target is not None and s.target.track_id for s in out.plan.steps), (
            task
        )  # bound to tracks
        score = memory_success(episode.meta, decision_from_plan(out.plan, out.snapshot))
        assert score.success, (task, score)


def test_the_oracle_plan_is_read_from_the_recordings_ground_truth(recordings: Path) -> None:
    """T2 with its two place targets exchanged in the recording: the oracle carries the blue cube to the
    second marker, and the metric (against the true ground truth) fails its plan and its decision."""
    episode = load_episode(episode_dir(recordings, "T2", TEST_SEEDS[0]))
    gt = json.loads(json.dumps(episode.meta.ground_truth))
    first, second = gt["transfers"]
    first["place"], second["place"] = second["place"], first["place"]
    swapped = dataclasses.replace(episode, meta=episode.meta.model_copy(update={"ground_truth": gt}))
    out = get_method("oracle-plan").run(swapped, RunConfig())
    assert out.plan is not None and out.snapshot is not None
    for decision in (decision_from_plan(out.plan, out.snapshot), out.decision):
        score = memory_success(episode.meta, decision)
        assert not score.success and score.error_m is not None and score.error_m > 0.1, score


def _steps(e2e: dict[str, Any] | None) -> list[tuple[str, bool]]:
    assert e2e is not None, "the executor did not run"
    return [(s["skill"], s["ok"]) for s in e2e["steps"]]


def test_executed_plans_meet_the_tasks_native_criterion(recordings: Path, tmp_path: Path) -> None:
    cfg = EvalConfig(tasks=["T1"], seeds=[TEST_SEEDS[0]], methods=["occ4m", "oracle-plan"], out=tmp_path,
                     recordings=recordings, e2e=True, progress=False)  # fmt: skip
    got = evaluate(cfg)
    for method in cfg.methods:
        e2e = got[method]["T1"][TEST_SEEDS[0]]["e2e"]
        assert _steps(e2e) == [("pick", True), ("place", True)] and e2e["success"], (method, e2e)


def move_out_of_sight(env: Any, episode: Episode, name: str, distance: float = 0.08) -> Any:
    """Slide `name` by `distance` (inside the memory's 12 cm gate) to the free spot on the table farthest
    from the other objects, and make it invisible to the cameras (it still collides and can be grasped).
    Returns its render body, to make it visible again."""
    import sapien

    u = env.unwrapped
    actor = u.actors[name]
    here = actor.pose.p[0].cpu().numpy().astype(np.float64)
    others = [u.actors[o.name].pose.p[0].cpu().numpy() for o in episode.meta.objects if o.name != name]
    others = [o for o in others if o[2] > -0.05]  # parked on the floor: not in the scene
    spots = [
        here + distance * np.array([np.cos(a), np.sin(a), 0.0]) for a in np.linspace(0, 2 * np.pi, 8, False)
    ]
    spots = [p for p in spots if -0.2 <= p[0] <= 0.12 and -0.22 <= p[1] <= 0.22]
    spot = max(spots, key=lambda p: min([np.hypot(*(p - o)[:2]) for o in others] + [1.0]))
    actor.set_pose(sapien.Pose(p=spot, q=actor.pose.q[0].cpu().numpy()))
    entity = next(e for e in u.scene.sub_scenes[0].get_entities() if e.name.endswith(f"_{name}"))
    body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
    body.visibility = 0.0
    return body


@pytest.fixture
def red_cube_moved_unseen(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Any]]:
    """Every execution starts from the recorded end state with the red cube then moved out of sight."""
    resume, moved = occ4m.eval.episode.resume, []

    def resume_then_move(env: Any, episode: Episode) -> None:
        resume(env, episode)
        moved.append(move_out_of_sight(env, episode, "red_cube"))

    monkeypatch.setattr(occ4m.eval.episode, "resume", resume_then_move)
    if hasattr(occ4m.eval.e2e, "resume"):
        monkeypatch.setattr(occ4m.eval.e2e, "resume", resume_then_move)
    yield moved
    for body in moved:
        body.visibility = 1.0  # the execution env is kept for the next episode


def test_oracle_actions_execute_on_simulator_state_where_occ4m_acts_on_what_it_sees(
    recordings: Path, tmp_path: Path, red_cube_moved_unseen: list[Any]
) -> None:
    """The same decision, taken before the move; the memory fed from simulator state re-grounds the pick
    on the moved cube, the memory fed from the camera keeps its last sight of it and grasps nothing."""
    cfg = EvalConfig(tasks=["T1"], seeds=[TEST_SEEDS[0]], methods=["occ4m", "oracle-actions"], out=tmp_path,
                     recordings=recordings, e2e=True, progress=False)  # fmt: skip
    got = evaluate(cfg)
    assert len(red_cube_moved_unseen) == 2  # both executions ran on the perturbed scene
    state = got["oracle-actions"]["T1"][TEST_SEEDS[0]]["e2e"]
    assert _steps(state) == [("pick", True), ("place", True)] and state["success"], state
    seen = got["occ4m"]["T1"][TEST_SEEDS[0]]["e2e"]
    assert _steps(seen) == [("pick", False)] and not seen["success"], seen
