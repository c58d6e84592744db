"""`python -m occ4m.demo` over Zenoh on one recorded episode: one stack of `occ4m serve` processes (as
`occ4m run` starts them), the recorded frames go out over the router, the plan comes back from the planner
queryable, and the end-to-end episode runs live through the services (the robot, the executor service); the
decision equals the in-process pipeline's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT
from occ4m.eval.harness import EvalConfig, evaluate, result_path
from occ4m.eval.methods import RunConfig

pytestmark = pytest.mark.sim

TASK, SEED = "T1c", 0


def test_demo_runs_the_loop_over_zenoh_and_executes(recordings: Path, tmp_path: Path) -> None:
    out = tmp_path / "demo"
    argv = ["--tasks", TASK, "--seeds", str(SEED), "--recordings", str(recordings), "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "occ4m.demo", *argv], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| Method | T1c | Mean |" in proc.stdout
    assert "figure:" in proc.stdout and (out / "figures" / f"qualitative_{TASK}_{SEED}.png").exists()
    res = json.loads((out / "results.json").read_text())
    assert res["conditions"][TASK]["episodes"] == 1
    rec = json.loads(result_path(out, "occ4m", TASK, SEED).read_text())
    assert rec["transport"] == "zenoh"
    assert rec["e2e"] is not None and isinstance(rec["e2e"]["success"], bool)
    assert rec["e2e"]["via"] == "services" and rec["e2e"]["commands"] > 0
    assert res["conditions"][TASK]["e2e_success"] == float(rec["e2e"]["success"])
    # the services' decision is the one the in-process pipeline takes on the same recording
    local = EvalConfig(tasks=[TASK], seeds=[SEED], methods=["occ4m"], out=tmp_path / "local",
                       recordings=recordings, run=RunConfig(), progress=False)  # fmt: skip
    mine = evaluate(local)["occ4m"][TASK][SEED]
    assert mine["memory"]["success"] == rec["memory"]["success"]
    assert [s["skill"] for s in mine["plan"]["steps"]] == [s["skill"] for s in rec["plan"]["steps"]]
    for a, b in zip(mine["decision"]["transfers"], rec["decision"]["transfers"], strict=True):
        assert a["place"] == pytest.approx(b["place"], abs=0.03)
