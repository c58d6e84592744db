"""The recordings cache key (occ4m.sim.record.source_hash) covers every module that recording runs."""

from __future__ import annotations

import ast
from pathlib import Path

import occ4m.sim.record
from occ4m.sim.record import NOT_RECORDED

ROOT = Path(occ4m.sim.record.__file__).resolve().parent


def _module_path(name: str) -> Path | None:
    """The file of an ``occ4m.sim`` module (``occ4m.sim.envs`` -> envs/__init__.py), None outside it."""
    if not name.startswith("occ4m.sim."):
        return None
    base = ROOT.joinpath(*name.split(".")[2:])
    return base / "__init__.py" if base.is_dir() else base.with_suffix(".py")


def _imports(path: Path) -> set[Path]:
    """The occ4m.sim modules a file imports, at the top or inside functions."""
    found: set[Path] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            p = _module_path(name)
            if p is not None and p.exists():
                found.add(p)
    return found


def test_every_module_recording_runs_is_hashed() -> None:
    """Everything record.py reaches (transitively) counts in the hash: none of it is in NOT_RECORDED."""
    seen: set[Path] = set()
    todo = [ROOT / "record.py"]
    while todo:
        path = todo.pop()
        if path not in seen:
            seen.add(path)
            todo.extend(_imports(path))
    reached = {p.relative_to(ROOT).as_posix() for p in seen}
    assert {"envs/base.py", "envs/t6.py", "envs/success.py", "robot.py", "tasks.py"} <= reached
    assert not reached & NOT_RECORDED, reached & NOT_RECORDED
    assert all((ROOT / name).exists() for name in NOT_RECORDED), "NOT_RECORDED names a module that is gone"
