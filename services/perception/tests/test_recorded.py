"""The offline detector on real recorded frames of every task condition (session fixture `recordings`).

Ground truth comes from each episode's `object_poses`; which objects the 2 cm planar bound applies to,
and what counts as an explained detection, is `occ4m.perception.scoring` (resting, whole in view, nothing
hovering over it). The same scoring runs over unseen seeds outside the test suite (docs/perception.md).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from occ4m.perception import OfflineDetector
from occ4m.perception.episodes import perceive_episode, perception_for
from occ4m.perception.scoring import EpisodeScore, object_views, score_episode
from occ4m.recording import Episode, list_episodes, load_episode
from occ4m.schemas import CameraInfo

TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]
BOUND_M = 0.02
#: Phrases for things the robot is made of: its links are grey and white, its hand dark.
ROBOT_COLOURED = ["grey cover", "grey cube", "gray box", "white cube", "black cube"]

DETECTOR = OfflineDetector()


@cache
def _episode(path: Path) -> Episode:
    return load_episode(path)


@cache
def _score(path: Path) -> EpisodeScore:
    ep = _episode(path)
    return score_episode(ep, perceive_episode(ep, perception_for(ep, detector=DETECTOR)))


def episodes_of(recordings: Path, task: str) -> list[Path]:
    found = list_episodes(recordings, task)
    assert found, f"no recorded {task} episodes in {recordings}"
    return found


@pytest.mark.parametrize("task", TASKS)
def test_each_resting_object_in_view_is_detected_once_with_its_label_within_2cm(recordings, task):
    for path in episodes_of(recordings, task):
        score = _score(path)
        evaluable = sum(
            v.evaluable for f in range(_episode(path).num_frames) for v in object_views(_episode(path), f)
        )
        assert evaluable >= _episode(path).num_frames, f"{path.name}: too few evaluable objects to test"
        problems = [p for p in score.problems() if "unexplained" not in p]
        assert not problems, "\n".join(problems)
        errors = score.errors
        assert len(errors) == evaluable
        assert max(errors) <= BOUND_M, f"{path.name}: planar error {max(errors):.4f} m"


@pytest.mark.parametrize("task", TASKS)
def test_every_detection_lies_on_a_present_object_of_its_label(recordings, task):
    for path in episodes_of(recordings, task):
        unexplained = [p for p in _score(path).problems() if "unexplained" in p]
        assert not unexplained, "\n".join(unexplained)


def test_planar_error_is_small_on_average_not_only_within_the_bound(recordings):
    errors = [e for task in TASKS for p in episodes_of(recordings, task) for e in _score(p).errors]
    assert np.median(errors) < 0.006


def test_nothing_is_detected_on_the_robot(recordings):
    """The wrist camera sees the hand, the fingers and the links (grey, white, dark) against the floor."""
    for path in list_episodes(recordings):
        ep = _episode(path)
        for f, rgb in enumerate(ep.frames["wrist_rgb"]):
            found = DETECTOR.detect_all(rgb, ROBOT_COLOURED)
            hits = {k: [i.pixel for i in v] for k, v in found.items() if v}
            assert not hits, f"{path.name} wrist frame {f}: {hits}"


def test_grey_phrases_find_nothing_in_scenes_without_covers(recordings):
    for path in list_episodes(recordings):
        ep = _episode(path)
        if any(o.kind == "cover" for o in ep.meta.objects):
            continue
        for f, rgb in enumerate(ep.frames["shoulder_rgb"]):
            found = DETECTOR.detect_all(rgb, ROBOT_COLOURED)
            assert not any(found.values()), f"{path.name} frame {f}: {found}"


def test_a_view_of_an_empty_table_gives_no_detections(recordings):
    """T5 drives between tables: some frames show a table with no object on it."""
    empty = 0
    for path in episodes_of(recordings, "T5"):
        ep = _episode(path)
        seen = ep.frames["object_visible"] & ep.frames["object_present"]
        perception = perception_for(ep, detector=DETECTOR)
        for f in np.nonzero(~seen.any(axis=1))[0]:
            cam = CameraInfo.model_validate(ep.camera(int(f)))
            df = perception.perceive_frame(
                ep.frames["shoulder_rgb"][f], cam, float(ep.frames["t"][f]), int(f)
            )
            assert df.detections == [], f"{path.name} frame {f}: {df.detections}"
            empty += 1
    assert empty > 0, "no empty-table frame in the T5 recordings"


def test_a_scene_emptied_of_its_objects_gives_no_detections(recordings):
    """Every object pixel of a recorded frame painted over with the table's colour."""
    ep = _episode(episodes_of(recordings, "T1c")[0])
    rgb = ep.frames["shoulder_rgb"][0].copy()
    perception = perception_for(ep, detector=DETECTOR)
    cam = CameraInfo.model_validate(ep.camera(0))
    before = perception.perceive_frame(rgb, cam, 0.0, 0)
    assert len(before.detections) >= 3
    table = np.median(rgb[rgb.shape[0] // 2 :, :, :].reshape(-1, 3), axis=0).astype(np.uint8)
    for inst in perception.instances(rgb):
        assert inst.mask is not None
        grown = np.zeros_like(inst.mask)
        x0, y0, x1, y1 = (int(c) for c in inst.box)
        grown[max(0, y0 - 2) : y1 + 2, max(0, x0 - 2) : x1 + 2] = True
        rgb[grown] = table
    assert perception.perceive_frame(rgb, cam, 0.0, 0).detections == []
