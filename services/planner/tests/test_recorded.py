"""The rules planner on memories built from recorded episodes: the simulator's oracle detections
(`occ4m.sim.oracle.oracle_frames`) folded by the real memory core, the episode's own goal text, and the plan's
targets resolved through the snapshot to world points checked against the ground truth (paper Appendix C:
within 5 cm, with the right identities)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from occ4m.memory.tracker import Memory
from occ4m.planner import plan
from occ4m.recording import list_episodes, load_episode
from occ4m.schemas import MemorySnapshot, Plan
from occ4m.sim.oracle import ground_truth_points, oracle_frames

pytestmark = pytest.mark.sim

TOL_M = 0.05  # paper Appendix C, memory-success metric
TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]


def _memory(episode: Any) -> MemorySnapshot:
    memory = Memory()
    snapshot = memory.snapshot()
    for frame in oracle_frames(episode):
        snapshot = memory.update(frame)
    return snapshot


def _transfers(result: Plan) -> list[tuple[str, list[float] | None]]:
    """(picked track id, place point or None) per transfer, in plan order."""
    out: list[tuple[str, list[float] | None]] = []
    for step in result.steps:
        assert step.target is not None
        if step.skill == "pick":
            assert step.target.track_id is not None, "picks target live tracks"
            out.append((step.target.track_id, None))
        elif step.skill in {"place", "drop"}:
            assert out and out[-1][1] is None, "a place follows its pick"
            assert step.target.point is not None, "places are fixed historical points"
            out[-1] = (out[-1][0], list(step.target.point))
    return out


@pytest.mark.parametrize("task", TASKS)
def test_rules_plan_matches_ground_truth(recordings: Path, task: str) -> None:
    paths = list_episodes(recordings, task)
    assert paths, f"no recorded {task} episodes in {recordings}"
    for path in paths:
        episode = load_episode(path)
        snapshot = _memory(episode)
        result = plan(episode.meta.goal, snapshot, places=episode.meta.places())
        tracks = snapshot.by_id()
        got = _transfers(result)
        want = ground_truth_points(episode)
        assert len(got) == len(want), f"{path.name}: {len(got)} transfers planned, {len(want)} required"
        if episode.meta.ground_truth.get("scored") == "pick":  # T6: one-to-one within each original colour
            pairs = []
            for target in want:
                near = min(got, key=lambda g: math.dist(tracks[g[0]].position[:2], target.pick.xy))
                got.remove(near)
                pairs.append((near, target))
        else:
            pairs = list(zip(got, want, strict=True))
        for (track_id, place), target in pairs:
            track = tracks[track_id]
            assert track.label == target.pick.label, (
                f"{path.name}: picked {track.label}, not {target.pick.label}"
            )
            err = math.dist(track.position[:2], target.pick.xy)
            assert err < TOL_M, f"{path.name}: pick {track_id} is {err:.3f} m from {target.pick.object}"
            if target.place is None:
                assert place is None, f"{path.name}: pick-only task got a place"
                continue
            assert place is not None, f"{path.name}: no place for {target.pick.object}"
            err = math.dist(place[:2], target.place.xy)
            assert err < TOL_M, f"{path.name}: place is {err:.3f} m from {target.place.what}"
