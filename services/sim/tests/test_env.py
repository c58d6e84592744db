"""Live ManiSkill environments of the task suite: rendering, calibration, end-state restore, the native
end-to-end criterion, and deterministic recording."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occ4m.recording import Episode, load_episode
from occ4m.sim.record import make_env, record_episode, restore_end_state

pytestmark = pytest.mark.sim

TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]


@pytest.fixture(scope="module")
def t1_env() -> Any:
    env = make_env("T1")
    yield env
    env.close()


def _project(K: np.ndarray, T: np.ndarray, p: np.ndarray) -> tuple[int, int] | None:
    c = T[:, :3] @ p + T[:, 3]
    if c[2] <= 0:
        return None
    u, v = (K @ c)[:2] / c[2]
    return round(float(u)), round(float(v))


def test_render_smoke(t1_env: Any) -> None:
    """A rendered frame is not blank: varied pixels, the table and the cubes' colours in it."""
    t1_env.reset(seed=0)
    u = t1_env.unwrapped
    shot = u.render_frame(segmentation=True)
    for cam in ("shoulder", "wrist"):
        rgb = shot[cam]["rgb"]
        assert rgb.shape == (224, 224, 3) and rgb.dtype == np.uint8
        assert rgb.std() > 10, f"{cam} image is blank"
        assert len(np.unique(rgb.reshape(-1, 3) // 32, axis=0)) > 5
    ids = u.seg_ids(u.script.objects)
    seg = shot["shoulder"]["segmentation"]
    assert all((seg == i).sum() > 20 for i in ids), "a cube is missing from the shoulder view"
    red = shot["shoulder"]["rgb"][seg == ids[0]].astype(float).mean(axis=0)
    assert red[0] > 2 * red[1] and red[0] > 2 * red[2], red  # the red cube renders red


def test_calibration_matches_segmentation(t1_env: Any) -> None:
    """Each object's true centre, projected with the reported K and world_to_camera, lands on a pixel of that
    object in the actor segmentation, in every frame of the observation phase."""
    for seed in (0, 1):
        t1_env.reset(seed=seed)
        u = t1_env.unwrapped
        names = u.script.objects
        ids = u.seg_ids(names)
        for i in range(u.num_frames):
            u.set_frame(i)
            cam = u.render_frame(segmentation=["shoulder"])["shoulder"]
            poses = u.object_poses(names)
            for name, sid, pose in zip(names, ids, poses, strict=True):
                if not np.isfinite(u.script.positions[i, names.index(name)]).all():
                    continue
                px = _project(cam["K"], cam["world_to_camera"], pose[:3])
                assert px is not None and 0 <= px[0] < 224 and 0 <= px[1] < 224, (seed, i, name, px)
                assert cam["segmentation"][px[1], px[0]] == sid, (seed, i, name, px)


# torch and mani_skill are imported where used: collecting this module (e.g. for `-m "not sim"`) stays light
def _hold(u: Any, gripper: float = 1.0) -> Any:
    import torch

    q = u.agent.robot.get_qpos()[0]
    return torch.cat([q[:10], torch.tensor([gripper], dtype=q.dtype)])[None]


def _place(u: Any, name: str, xy: list[float], z: float) -> None:
    import torch
    from mani_skill.utils.structs import Pose

    actor = u.actors[name]
    actor.set_pose(
        Pose.create_from_pq(p=torch.tensor([[xy[0], xy[1], z]]), q=torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    )
    actor.set_linear_velocity(torch.zeros((1, 3)))
    actor.set_angular_velocity(torch.zeros((1, 3)))


def _success(env: Any) -> bool:
    return bool(env.unwrapped.evaluate()["success"][0])


def _restored_matches(env: Any, ep: Episode) -> None:
    u = env.unwrapped
    names = [o.name for o in ep.meta.objects]
    want = ep.frames["object_poses"][-1]
    got = u.object_poses(names)
    assert np.allclose(got[:, :3], want[:, :3], atol=1e-5), ep.path.name
    assert np.allclose(np.abs((got[:, 3:] * want[:, 3:]).sum(1)), 1.0, atol=1e-5)
    assert np.allclose(u.base_pose(), ep.frames["base_pose"][-1], atol=1e-5)
    shot = u.render_frame(segmentation=False)["shoulder"]
    assert np.allclose(shot["world_to_camera"], ep.frames["shoulder_world_to_camera"][-1], atol=1e-5)
    # the same picture as the last recorded frame
    diff = np.abs(shot["rgb"].astype(int) - ep.frames["shoulder_rgb"][-1].astype(int))
    assert (diff > 8).mean() < 0.01


@pytest.mark.parametrize("task", TASKS)
def test_restore_and_native_criterion(task: str, recordings: Path, tmp_path: Path) -> None:
    """restore_end_state puts the env where the recording ended and physics runs on from there with nothing
    moving; the native criterion is false there, true with the objects placed by hand at their goals and
    false when they are off target or held in the air. Recording the same seed again, with an env that has
    been used meanwhile, gives an identical recording."""
    env = make_env(task)
    try:
        u = env.unwrapped
        for seed in (0, 1):
            ep = load_episode(recordings / f"{task}_{seed}")
            restore_end_state(env, seed, ep.end_state())
            _restored_matches(env, ep)
            assert u.frame_index == ep.num_frames - 1
            for _ in range(10):
                env.step(_hold(u))
            got = u.object_poses([o.name for o in ep.meta.objects])
            assert np.allclose(got[:, :3], ep.frames["object_poses"][-1, :, :3], atol=2e-3), "things moved"
            assert not _success(env), "solved before anything was done"
            e2e = ep.meta.e2e  # the task's criterion as recorded
            assert e2e == u.script.success.as_json()
            assert e2e["kind"] == type(u.script.success).kind
            if e2e["kind"] == "place":
                # a little off the exact target, several objects of one target (T6 bins) side by side
                offsets = [(0.02, -0.01), (-0.03, 0.03), (0.03, 0.035), (-0.03, -0.035)]
                for k, item in enumerate(e2e["items"]):
                    dx, dy = offsets[k % len(offsets)]
                    _place(u, item["object"], [item["target"][0] + dx, item["target"][1] + dy], 0.0251)
                for _ in range(5):
                    env.step(_hold(u))
                assert _success(env), f"{ep.path.name}: objects placed at the goal do not count"
                first = e2e["items"][0]
                off = [first["target"][0] + first["radius"] + 0.03, first["target"][1]]
                _place(u, first["object"], off, 0.0251)
                assert not _success(env), "an object off target counts"
                _place(u, first["object"], first["target"], 0.15)
                assert not _success(env), "an object held in the air counts"
            else:
                assert e2e["kind"] == "grasp" and not _success(env)
        # identical recording of seed 1 after all that
        ep = load_episode(recordings / f"{task}_1")
        again = load_episode(record_episode(env, task, 1, tmp_path))
        assert again.meta.model_dump() == ep.meta.model_dump()
        for key, arr in ep.frames.items():
            assert np.array_equal(again.frames[key], arr), f"{task}_1 {key} differs between two recordings"
        a, b = again.end_state(), ep.end_state()
        _same_state(a, b)
    finally:
        env.close()


def _same_state(a: Any, b: Any) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same_state(a[k], b[k])
    else:
        assert np.array_equal(np.asarray(a), np.asarray(b))
