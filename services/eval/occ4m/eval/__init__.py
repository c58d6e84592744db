"""OCC4M evaluation: record-replay harness, the memory metric of Appendix C, the paper's tables and figures.

    occ4m eval --tasks T1,T1c --seeds 0-49 --out DIR [--planner rules] [--oracle memory|plan|actions] [--e2e]

`occ4m.eval.metrics` (memory success per task, Table 4) is plain Python over an episode's ground truth;
`occ4m.eval.methods` turns a recording into each method's memory decision; `occ4m.eval.harness` replays
recordings to methods with per-episode result files; `occ4m.eval.report` writes results and figures.
"""
