"""`occ4m eval`'s method selection and the report's tables, without the simulator."""

from __future__ import annotations

import pytest

from occ4m.eval.cli import parse_methods
from occ4m.eval.methods import METHODS
from occ4m.eval.report import results_markdown, summarise_method


def test_method_selection() -> None:
    assert parse_methods(None, None) == ["occ4m"]
    assert parse_methods(None, "memory") == ["oracle-memory"]
    assert parse_methods(None, "plan") == ["oracle-plan"]
    assert parse_methods(None, "actions") == ["oracle-actions"]
    assert parse_methods("occ4m,framesamp", "plan") == ["occ4m", "framesamp", "oracle-plan"]
    assert parse_methods("all", None) == METHODS
    with pytest.raises(SystemExit, match="nope"):
        parse_methods("occ4m,nope", None)


def _rec(ok: bool, err: float | None, e2e: bool | None = None) -> dict[str, object]:
    return {"memory": {"success": ok, "error_m": err, "reason": "ok" if ok else "x"},
            "e2e": None if e2e is None else {"success": e2e}}  # fmt: skip


def test_summary_means_exclude_t1b_and_tables_carry_the_paper() -> None:
    results = {
        "T1": {0: _rec(True, 0.01, True), 1: _rec(False, 0.2, False)},
        "T1b": {0: _rec(False, 0.3), 1: _rec(False, None)},
        "T1c": {0: _rec(True, 0.02, True), 1: _rec(True, 0.04, False)},
    }
    s = summarise_method(results)
    assert s["conditions"]["T1"] == {"episodes": 2, "memory_success": 0.5, "e2e_success": 0.5,
                                     "median_error_m": pytest.approx(0.105)}  # fmt: skip
    assert s["conditions"]["T1b"]["e2e_success"] is None
    assert s["mean"]["over"] == ["T1", "T1c"]
    assert s["mean"]["memory_success"] == pytest.approx(0.75)
    assert s["mean"]["e2e_success"] == pytest.approx(0.5)
    md = results_markdown({"methods": {"occ4m": s}}, ["T1", "T1b", "T1c"])
    assert "| OCC4M | 50 | 100 | 75 |" in md
    assert "| *paper* | *100* | *100* | *96.6* |" in md
    assert "| T1b: current frame, fixed viewpoint | 0 / – | *100 / 94* | *100 / 92* |" in md
