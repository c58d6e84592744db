"""Fixtures shared by every test folder.

``recordings``: a folder of recorded observation phases (``occ4m record``), two seeds of every task
condition, made on first use and cached under ``.cache/test-recordings/<hash of the sim's source>`` so
that later runs (and other test folders in the same run) reuse it. A file lock keeps concurrent pytest
runs from recording the same episodes twice.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
TEST_TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]
TEST_SEEDS = [0, 1]
#: sim modules that take no part in recording: editing them must not invalidate the cache
_NOT_RECORDED = {"oracle.py", "motion.py", "service.py"}


def _sim_source_hash() -> str:
    h = hashlib.sha256()
    recorder = sorted((ROOT / "services/sim/occ4m/sim").rglob("*.py")) + [ROOT / "occ4m/recording.py"]
    for path in recorder:
        if path.name in _NOT_RECORDED:
            continue
        h.update(path.relative_to(ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope="session")
def recordings() -> Path:
    """Folder with ``<task>_<seed>/`` episodes for TEST_TASKS x TEST_SEEDS (needs ManiSkill: mark tests sim)."""
    from filelock import FileLock

    from occ4m.sim.record import record_many

    out = ROOT / ".cache" / "test-recordings" / _sim_source_hash()
    out.mkdir(parents=True, exist_ok=True)
    with FileLock(str(out) + ".lock"):
        record_many(TEST_TASKS, TEST_SEEDS, out, jobs=2, progress=False)
    return out
