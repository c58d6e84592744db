"""OCC4M evaluation: record-replay harness, the memory metric of Appendix C, the paper's tables and figures.

    occ4m eval --tasks T1,T1c --seeds 0-49 --out DIR [--planner rules] [--oracle memory|plan|actions] [--e2e]

or, in Python:

    from occ4m.eval import EvalConfig, evaluate
    results = evaluate(EvalConfig(tasks=["T1"], seeds=[0], methods=["occ4m"], out=out, recordings=rec))

`occ4m.eval.metrics` (memory success per task, Table 4) is plain Python over an episode's ground truth;
`occ4m.eval.methods` is the registry of methods (`register_method`), each turning a recording into its
memory decision; `occ4m.eval.harness` replays recordings to methods with per-episode result files;
`occ4m.eval.e2e` executes the plans; `occ4m.eval.report` writes results and figures.
"""

from occ4m.eval.e2e import run_e2e
from occ4m.eval.harness import EvalConfig, Results, default_recordings, evaluate, load_result, result_path
from occ4m.eval.methods import (
    METHODS,
    Method,
    MethodOutput,
    RunConfig,
    UnknownMethodError,
    decision_from_plan,
    get_method,
    register_method,
)
from occ4m.eval.metrics import Decision, MemoryScore, MetricConfig, PredictedTransfer, memory_success
from occ4m.eval.report import bar_chart, build_results, qualitative_figure, write_reports

__all__ = [
    "METHODS",
    "Decision",
    "EvalConfig",
    "MemoryScore",
    "Method",
    "MethodOutput",
    "MetricConfig",
    "PredictedTransfer",
    "Results",
    "RunConfig",
    "UnknownMethodError",
    "bar_chart",
    "build_results",
    "decision_from_plan",
    "default_recordings",
    "evaluate",
    "get_method",
    "load_result",
    "memory_success",
    "qualitative_figure",
    "register_method",
    "result_path",
    "run_e2e",
    "write_reports",
]
