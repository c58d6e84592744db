"""The robot in the shoulder view: the executor grasps a T4 cover closed-loop, the arm reaches in front of
the camera beside the grey covers, and perception must put no detection on the robot (a cross-service
test: perception, the executor and the eval's episode helpers in the simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from occ4m.eval.episode import ground_truth_plan, make_env, resume, warm_memory
from occ4m.executor.core import Executor
from occ4m.geometry import Calibration, project_points
from occ4m.recording import episode_dir, load_episode

pytestmark = pytest.mark.sim


def test_no_detection_lands_on_the_arm_while_it_grasps_a_cover(recordings):
    episode = load_episode(episode_dir(recordings, "T4", 0))
    env = make_env("T4")
    try:
        env.reset(seed=episode.meta.seed)
        resume(env, episode)
        perception, memory = warm_memory(episode)
        names = [o.name for o in episode.meta.objects]
        seen = []

        class Recording:
            def perceive_frame(self, rgb, camera, t, frame, depth=None):
                found = perception.perceive_frame(rgb, camera, t, frame, depth)
                poses = np.asarray(env.unwrapped.object_poses(names))[:, :3]
                seen.append((rgb, camera, found, poses))
                return found

        Executor(env, ground_truth_plan(episode, memory.snapshot()), memory, Recording()).execute()
    finally:
        env.close()

    labels = [o.label for o in episode.meta.objects]
    arm_frames = 0
    for rgb, camera, found, poses in seen:
        # the arm is in view: many light neutral grey pixels (the table is warmer, the covers darker)
        rgb16 = rgb.astype(np.int16)
        neutral = rgb16.max(axis=2) - rgb16.min(axis=2) < 6
        arm_frames += int((neutral & (rgb16.min(axis=2) > 165) & (rgb16.max(axis=2) < 205)).sum() > 400)
        pix, _ = project_points(poses, Calibration.from_camera(camera))
        for d in found.detections:
            on_object = any(
                label == d.label
                and (
                    np.hypot(d.position[0] - poses[j, 0], d.position[1] - poses[j, 1]) < 0.05
                    or np.hypot(d.pixel[0] - pix[j, 0], d.pixel[1] - pix[j, 1]) < 12
                )
                for j, label in enumerate(labels)
            )
            assert on_object, f"frame {found.frame}: {d.label} at pixel {d.pixel} lies on no {d.label}"
    assert arm_frames >= 10, "the arm never came into the shoulder view"
