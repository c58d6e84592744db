"""`occ4m eval` end to end on the shared test recordings (2 seeds of every condition): every method replays
the same recordings; results.json has DESIGN.md's shape; results.md the paper's tables; figures exist; a
rerun resumes from the per-episode files; two workers give the same records as one."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from conftest import TEST_SEEDS, TEST_TASKS
from occ4m.cli import main as occ4m_main
from occ4m.eval.harness import EvalConfig, evaluate, result_path
from occ4m.eval.methods import RunConfig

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


def test_ground_truth_plan_passes_its_own_metric_and_decisions_are_replayed(evaluated: Path) -> None:
    res = json.loads((evaluated / "results.json").read_text())
    assert all(c["memory_success"] == 1.0 for c in res["methods"]["oracle-plan"]["conditions"].values())
    for task in TEST_TASKS:
        for seed in TEST_SEEDS:
            a = json.loads(result_path(evaluated, "occ4m", task, seed).read_text())
            b = json.loads(result_path(evaluated, "oracle-actions", task, seed).read_text())
            assert a["decision"] == b["decision"]  # the same memory decision, only execution differs
            assert a["memory"]["success"] == (a["memory"]["reason"] == "ok")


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


def test_e2e_executes_the_ground_truth_plan_from_the_end_state(recordings: Path, tmp_path: Path) -> None:
    cfg = EvalConfig(tasks=["T1"], seeds=[TEST_SEEDS[0]], methods=["oracle-plan"], out=tmp_path,
                     recordings=recordings, e2e=True, progress=False)  # fmt: skip
    rec = evaluate(cfg)["oracle-plan"]["T1"][TEST_SEEDS[0]]
    e2e = rec["e2e"]
    assert e2e is not None and isinstance(e2e["success"], bool)
    assert [s["skill"] for s in e2e["steps"]][:1] == ["pick"]
    # the native criterion's planar error is reported and agrees with the verdict (8 cm for T1)
    if "max_error_m" in e2e["evaluation"]:
        assert (e2e["evaluation"]["max_error_m"] < 0.08) or not e2e["success"]
