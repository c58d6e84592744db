"""The π0.5 adapter's observation and action mapping, without lerobot or weights (with lerobot's classes:
test_pi05_lerobot.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from occ4m.executor import pi05
from occ4m.executor.render import YELLOW


def images(h: int = 224, w: int = 224) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    return (
        rng.integers(0, 60, (h, w, 3), dtype=np.uint8),
        rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
    )


def test_observation_has_the_policy_keys_shapes_and_the_cue_ring_on_the_shoulder_image_only():
    shoulder, wrist = images()
    qpos = np.arange(12, dtype=np.float64) / 10  # base 3, arm 7, fingers 2
    batch = pi05.observation_batch(shoulder, wrist, qpos, "pick", (80.0, 120.0))
    assert set(batch) == {pi05.SHOULDER_KEY, pi05.WRIST_KEY, pi05.STATE_KEY, pi05.TASK_KEY}
    for key in (pi05.SHOULDER_KEY, pi05.WRIST_KEY):
        assert batch[key].shape == (1, 3, 224, 224) and batch[key].dtype == np.float32
        assert batch[key].min() >= 0.0 and batch[key].max() <= 1.0
    assert batch[pi05.STATE_KEY].shape == (1, 12)
    assert batch[pi05.STATE_KEY][0] == pytest.approx(qpos)
    assert batch[pi05.TASK_KEY] == ["pick"]
    # the ring: yellow pixels around (80, 120), none far from it; the wrist image is untouched
    img = np.rint(batch[pi05.SHOULDER_KEY][0].transpose(1, 2, 0) * 255).astype(np.uint8)
    ys, xs = np.nonzero(np.abs(img.astype(int) - YELLOW).sum(axis=2) < 40)
    assert len(xs) > 20
    assert abs(xs.mean() - 80) < 1.5 and abs(ys.mean() - 120) < 1.5
    assert np.hypot(xs - 80, ys - 120).max() < 12
    assert np.array_equal(np.rint(batch[pi05.WRIST_KEY][0].transpose(1, 2, 0) * 255).astype(np.uint8), wrist)


def test_cue_out_of_view_leaves_the_image_and_images_keep_their_size():
    shoulder, wrist = images(120, 160)
    batch = pi05.observation_batch(shoulder, wrist, np.zeros(12), "place", None)
    assert batch[pi05.SHOULDER_KEY].shape == (1, 3, 120, 160)  # the policy resizes with padding itself
    assert np.array_equal(np.rint(batch[pi05.SHOULDER_KEY][0].transpose(1, 2, 0) * 255), shoulder)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"skill": "dance"}, "skill must be one of"),
        ({"qpos": np.zeros(8)}, "qpos must have 12"),
        ({"qpos": np.full(12, np.nan)}, "non-finite"),
        ({"shoulder_rgb": np.zeros((224, 224), np.uint8)}, "shoulder image must be RGB uint8"),
        ({"wrist_rgb": np.zeros((224, 224, 3), np.float32)}, "wrist image must be RGB uint8"),
    ],
)
def test_bad_observations_are_rejected_naming_the_problem(kwargs, message):
    shoulder, wrist = images()
    args = {
        "shoulder_rgb": shoulder,
        "wrist_rgb": wrist,
        "qpos": np.zeros(12),
        "skill": "pick",
        "cue_pixel": None,
    }
    args.update(kwargs)
    with pytest.raises(pi05.MappingError, match=message):
        pi05.observation_batch(**args)


def test_action_chunk_maps_to_sim_actions_as_the_datasets_rows_with_the_gripper_clipped():
    rng = np.random.default_rng(1)
    chunk = rng.normal(size=(1, 50, 11))  # the dataset's action: base 3, arm 7, gripper
    chunk[0, :, 10] = np.linspace(-3, 3, 50)
    steps = pi05.chunk_steps(0.05)
    assert steps == 16  # 0.8 s at 20 Hz
    actions = pi05.sim_actions(chunk, steps=steps)
    assert actions.shape == (16, 11) and actions.dtype == np.float32
    assert actions[:, :10] == pytest.approx(chunk[0, :16, :10].astype(np.float32))
    assert actions[:, 10].min() >= -1 and actions[:, 10].max() <= 1 and actions[0, 10] == -1
    with pytest.raises(pi05.MappingError, match=r"\[T, 11\]"):
        pi05.sim_actions(np.zeros((50, 32)))
    with pytest.raises(pi05.MappingError, match="one sample"):
        pi05.sim_actions(np.zeros((2, 50, 11)))
    with pytest.raises(pi05.MappingError, match="non-finite"):
        pi05.sim_actions(np.full((50, 11), np.inf))


def test_the_adapter_imports_without_lerobot_and_loading_names_what_is_missing():
    # in a process of its own: other tests import lerobot, and this checks a host where nothing has
    probe = (
        "import sys, occ4m.executor.pi05 as p\n"
        "print('lerobot' in sys.modules)\n"
        "try:\n"
        "    p.import_pi05()\n"
        "except ImportError as exc:\n"
        "    print('ImportError', 'lerobot' in str(exc))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["False", "ImportError", "True"], done.stdout + done.stderr[-2000:]
