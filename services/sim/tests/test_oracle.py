"""Oracle detections and ground-truth points read from recordings (occ4m.sim.oracle)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from occ4m.memory.tracker import Memory
from occ4m.recording import Episode, list_episodes, load_episode
from occ4m.schemas import MemoryConfig
from occ4m.sim.oracle import ground_truth_points, oracle_frames, visible_mask

pytestmark = pytest.mark.sim


def _episodes(recordings: Path, task: str | None = None) -> list[Episode]:
    eps = [load_episode(p) for p in list_episodes(recordings, task)]
    assert eps, f"no recordings of {task or 'any task'} in {recordings}"
    return eps


def _final_memory(ep: Episode) -> Memory:
    memory = Memory(MemoryConfig())
    for frame in oracle_frames(ep):
        memory.update(frame)
    return memory


def test_oracle_frames_follow_the_recording(recordings: Path) -> None:
    for ep in _episodes(recordings):
        frames = oracle_frames(ep)
        mask = visible_mask(ep)
        labels = [o.label for o in ep.meta.objects]
        assert [f.frame for f in frames] == list(range(ep.num_frames))
        assert np.allclose([f.t for f in frames], ep.frames["t"])
        for i, f in enumerate(frames):
            assert np.allclose(f.camera.K, ep.frames["shoulder_K"][i])
            assert np.allclose(f.camera.world_to_camera, ep.frames["shoulder_world_to_camera"][i])
            want = [labels[j] for j in np.flatnonzero(mask[i])]
            assert [d.label for d in f.detections] == want
            for d, j in zip(f.detections, np.flatnonzero(mask[i]), strict=True):
                assert np.allclose(d.position, ep.frames["object_poses"][i, j, :3])
                assert d.score == 1.0
                assert d.pixel is not None
                # a visible object's centre projects into (or just beside) the image
                assert -20 <= d.pixel[0] <= 244 and -20 <= d.pixel[1] <= 244


def test_oracle_memory_has_one_track_per_object(recordings: Path) -> None:
    for ep in _episodes(recordings):
        if ep.meta.task == "T4":  # covered cubes are tested below
            continue
        snap = _final_memory(ep).snapshot()
        ever_seen = visible_mask(ep).any(axis=0)
        names = [o.name for o, seen in zip(ep.meta.objects, ever_seen, strict=True) if seen]
        assert len(snap.objects) == len(names), (ep.path.name, [o.label for o in snap.objects], names)
        for name in names:
            j = ep.meta.object_index(name)
            last = np.flatnonzero(visible_mask(ep)[:, j])[-1]
            xy = ep.frames["object_poses"][last, j, :2]
            same = [o for o in snap.objects if o.label == ep.meta.objects[j].label]
            rec = min(same, key=lambda r: float(np.linalg.norm(np.asarray(r.position[:2]) - xy)))
            # its track ends exactly at the object's last seen centre
            assert np.linalg.norm(np.asarray(rec.position[:2]) - xy) < 1e-6, (ep.path.name, name)
        labels = sorted(ep.meta.objects[ep.meta.object_index(n)].label for n in names)
        assert sorted(o.label for o in snap.objects) == labels


def test_t4_hidden_red_cube_is_in_the_right_cover(recordings: Path) -> None:
    for ep in _episodes(recordings, "T4"):
        snap = _final_memory(ep).snapshot()
        by_id = {o.id: o for o in snap.objects}
        assert sum(o.label == "grey cover" for o in snap.objects) == 3
        red = [o for o in snap.objects if o.label == "red cube"]
        assert len(red) == 1 and red[0].contained_in is not None, ep.path.name
        cover = by_id[red[0].contained_in]
        (target,) = ground_truth_points(ep)
        assert target.place is None and target.scored == ("pick",)
        assert np.linalg.norm(np.asarray(cover.position[:2]) - np.asarray(target.pick.xy)) < 0.01
        # and that cover is the one whose true final pose hides the red cube
        final = ep.frames["object_poses"][-1]
        red_xy = final[ep.meta.object_index("red_cube"), :2]
        hider = ep.meta.ground_truth["identities"]["pick"]
        assert np.linalg.norm(final[ep.meta.object_index(hider), :2] - red_xy) < 1e-3


def test_ground_truth_points_match_the_episode(recordings: Path) -> None:
    for ep in _episodes(recordings):
        gt = ep.meta.ground_truth
        targets = ground_truth_points(ep)
        assert len(targets) == len(gt["transfers"]) >= 1
        last = ep.frames["object_poses"][-1]
        for tr, tt in zip(gt["transfers"], targets, strict=True):
            assert tt.pick.object == tr["pick"]["object"]
            assert tt.pick.label == ep.meta.objects[ep.meta.object_index(tt.pick.object)].label
            # the pick point is where the object to pick stands at the end of the observation phase
            j = ep.meta.object_index(tt.pick.object)
            assert np.linalg.norm(last[j, :3] - np.asarray(tt.pick.position)) < 1e-3, ep.path.name
            assert tt.as_dict()["pick"]["object"] == tt.pick.object
        task = ep.meta.task
        final = ep.num_frames - 1
        if task in ("T1", "T1b", "T1c"):
            (tt,) = targets
            green = ep.meta.object_index("green_cube")
            seen = np.flatnonzero(ep.frames["object_present"][:, green])
            assert tt.place is not None and tt.place.object == "green_cube"
            assert np.allclose(tt.place.position, ep.frames["object_poses"][seen[-1], green, :3], atol=1e-3)
            assert tt.place.frame == (None if task == "T1" else final)
        if task == "T4":
            assert targets[0].pick.frame == final
        if task == "T5":
            (tt,) = targets
            assert tt.place is not None
            sign = ep.meta.object_index(tt.place.object)
            assert tt.place.frame is not None and ep.frames["object_present"][tt.place.frame, sign]
            assert not ep.frames["object_present"][tt.place.frame + 1, sign]
        if task == "T6":
            assert all(t.scored == ("pick",) for t in targets)
            assert {t.info["original_color"] for t in targets} <= {"red", "green"}
        if task in ("T2", "T3", "T1", "T1b", "T1c", "T5"):
            assert all(t.scored == ("pick", "place") for t in targets)
