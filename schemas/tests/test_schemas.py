"""The wire contract rejects bad messages with a message naming what is wrong."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from occ4m.schemas import (
    DetectionFrame,
    EpisodeStatus,
    ExecutorStatus,
    MemoryConfig,
    MemorySnapshot,
    Plan,
    RobotCommand,
    RobotState,
)
from occ4m.schemas.export import json_schemas

FRAME = {
    "t": 3.2,
    "frame": 32,
    "camera": {
        "name": "shoulder",
        "width": 224,
        "height": 224,
        "K": [[112.0, 0, 112.0], [0, 112.0, 112.0], [0, 0, 1]],
        "world_to_camera": [[1, 0, 0, 0.1], [0, 0, -1, 0.2], [0, 1, 0, 0.6]],
    },
    "detections": [{"label": "red cube", "position": [0.1, 0.2, 0.02], "score": 0.93, "pixel": [100, 120]}],
}


def mutated(path: str, value: object) -> dict:
    frame = copy.deepcopy(FRAME)
    *parents, last = path.split(".")
    node: object = frame
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]  # type: ignore[index]
    node[int(last) if isinstance(node, list) else last] = value  # type: ignore[index]
    return frame


def test_design_md_example_frame_round_trips():
    frame = DetectionFrame.model_validate_json(json.dumps(FRAME))
    assert DetectionFrame.model_validate_json(frame.model_dump_json()) == frame


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("detections.0.position.0", float("nan"), "finite"),
        ("detections.0.position.1", float("inf"), "finite"),
        ("detections.0.position", [0.1, 0.2], "at least 3"),
        ("detections.0.label", "   ", "label must not be empty"),
        ("detections.0.score", 1.5, "less than or equal to 1"),
        ("detections.0.position.0", "0.1", "valid number"),
        ("camera.K", [[1, 0, 0], [0, 1, 0]], "at least 3"),
        ("camera.K.0", [112.0, 0, 112.0, 0], "at most 3"),
        ("camera.K.2", [0, 0, 2], "K[2] == [0, 0, 1]"),
        ("camera.world_to_camera", [[1, 0, 0, 0], [0, 1, 0, 0]], "at least 3"),
        ("camera.world_to_camera.0", [2, 0, 0, 0], "not orthonormal"),
        ("camera.world_to_camera.2", [0, -1, 0, 0.6], "det(R)"),
        ("camera.width", -224, "greater than 0"),
        ("frame", 1.5, "valid integer"),
        ("t", -1.0, "greater than or equal to 0"),
    ],
)
def test_bad_frames_are_rejected_naming_the_problem(path, value, message):
    with pytest.raises(ValidationError) as info:
        DetectionFrame.model_validate_json(json.dumps(mutated(path, value)))
    assert message in str(info.value)
    assert path.split(".")[-1] in str(info.value) or path.split(".")[0] in str(info.value)


def test_rounded_calibration_is_accepted():
    c, s = 0.70710678, 0.70710678  # 45 degrees, rounded to 8 digits
    frame = mutated("camera.world_to_camera", [[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0.5]])
    DetectionFrame.model_validate(frame)


def test_plans_reject_unknown_skills_and_ambiguous_targets():
    ok = {
        "steps": [
            {"skill": "pick", "target": {"track_id": "obj-3"}},
            {"skill": "place", "target": {"point": [0, 0, 0]}},
            {"skill": "reset"},
        ]
    }
    assert len(Plan.model_validate(ok).steps) == 3
    with pytest.raises(ValidationError, match="'drop', 'reset', 'touch', 'press' or 'push'"):
        Plan.model_validate({"steps": [{"skill": "throw", "target": {"track_id": "obj-3"}}]})
    with pytest.raises(ValidationError, match="exactly one"):
        Plan.model_validate(
            {"steps": [{"skill": "pick", "target": {"track_id": "obj-3", "point": [0, 0, 0]}}]}
        )
    with pytest.raises(ValidationError, match="needs a target"):
        Plan.model_validate({"steps": [{"skill": "pick"}]})
    with pytest.raises(ValidationError, match="at least 1"):
        Plan.model_validate({"steps": []})


def test_memory_config_has_paper_defaults_and_forbids_unknown_keys():
    cfg = MemoryConfig()
    assert (cfg.gate_m, cfg.motion_onset_m, cfg.containment_m, cfg.cover_labels) == (
        0.12,
        0.05,
        0.11,
        ["grey cover"],
    )
    with pytest.raises(ValidationError, match="Extra inputs"):
        MemoryConfig.model_validate({"gate": 0.1})
    with pytest.raises(ValidationError, match="greater than 0"):
        MemoryConfig.model_validate({"gate_m": -0.1})


def test_snapshot_rejects_inconsistent_containment():
    obj = {
        "id": "obj-1",
        "label": "red cube",
        "position": [0, 0, 0],
        "state": "missing",
        "first_seen": 0,
        "last_seen": 1,
        "misses": 3,
        "contained_in": "obj-2",
        "inferred_position": None,
    }
    with pytest.raises(ValidationError, match="set together"):
        MemorySnapshot.model_validate({"t": 1, "frame": 10, "objects": [obj]})


def test_committed_json_schemas_are_up_to_date():
    folder = Path(__file__).resolve().parents[1] / "json"
    expected = json_schemas()
    assert sorted(p.name for p in folder.glob("*.json")) == sorted(expected)
    for name, text in expected.items():
        assert (folder / name).read_text() == text, f"{name} is stale: run `occ4m schemas`"


def test_robot_messages_round_trip_and_bad_commands_are_rejected():
    command = {
        "seq": 3,
        "state_seq": 7,
        "state_t": 1.5,
        "arm": [0.0] * 7,
        "gripper": 1.0,
        "base": [0, 0, 0.1],
    }
    assert RobotCommand.model_validate_json(json.dumps(command)).base == [0, 0, 0.1]
    for field, value in [("gripper", 2.0), ("arm", []), ("seq", -1), ("base", [0, 0]), ("state_t", None)]:
        with pytest.raises(ValidationError, match=field):
            RobotCommand.model_validate_json(json.dumps({**command, field: value}))
    state = RobotState(
        seq=0, t=0.0, arm=[0.0] * 7, fingers=[0.04, 0.04], gripper=1.0, base=[0, 0, 0],
        mount_pose=[0, 0, 0, 1, 0, 0, 0], control_dt=0.02, rejected={"stale": 2},
    )  # fmt: skip
    assert RobotState.model_validate_json(state.model_dump_json()) == state
    status = EpisodeStatus(task="T1", seed=0, goal="pick up the cube", phase="acting", t=2.0)
    assert EpisodeStatus.model_validate_json(status.model_dump_json()).success is None
    with pytest.raises(ValidationError, match="phase"):
        EpisodeStatus.model_validate({**status.model_dump(), "phase": "sleeping"})
    with pytest.raises(ValidationError, match="state"):
        ExecutorStatus.model_validate({"state": "dancing", "t": 0.0})
