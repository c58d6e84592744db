"""One test per memory rule (paper Section 2.2, Appendix A), each on a short hand-built stream."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from occ4m.geometry import Calibration, reproject
from occ4m.memory.tracker import FrameRejected, Memory
from occ4m.schemas import DetectionFrame, MemoryConfig


def by_label(memory: Memory, label: str) -> list:
    return [o for o in memory.snapshot().objects if o.label == label]


def tracks(memory: Memory) -> list:
    """Every track, confirmed (`objects`) or not yet (`tentative`)."""
    snapshot = memory.snapshot()
    return snapshot.objects + snapshot.tentative


@pytest.mark.parametrize("tracking", ["paper", "uncertainty-aware"])
def test_two_same_label_objects_crossing_paths_keep_their_ids(stream, tracking):
    memory = Memory(MemoryConfig(tracking=tracking))
    ids_left, ids_right = set(), set()
    # 3 cm per frame towards each other, 1 cm apart sideways: matching to the last pose instead of the
    # constant-velocity prediction would swap the two ids where the paths cross.
    for k in range(14):
        a = (round(-0.20 + 0.03 * k, 6), 0.00, 0.02)
        b = (round(0.20 - 0.03 * k, 6), 0.01, 0.02)
        memory.update(stream.frame(("red cube", a), ("red cube", b)))
        snap = {tuple(o.position[:2]): o.id for o in tracks(memory)}
        ids_left.add(snap[a[:2]])
        ids_right.add(snap[b[:2]])
    assert len(ids_left) == 1 and len(ids_right) == 1 and ids_left != ids_right


@pytest.mark.parametrize("tracking", ["paper", "uncertainty-aware"])
def test_detection_beyond_the_gate_opens_a_new_track_and_ids_are_never_reused(stream, tracking):
    memory = Memory(MemoryConfig(tracking=tracking))
    memory.update(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    memory.update(stream.frame(("red cube", (0.13, 0.0, 0.02))))  # 13 cm > 12 cm gate
    ids = [o.id for o in tracks(memory)]
    assert sorted(ids) == ["obj-0", "obj-1"]
    memory.update(stream.frame(("red cube", (0.13, 0.11, 0.02))))  # 11 cm from obj-1: matched
    assert sorted(o.id for o in tracks(memory)) == ids


def test_vanished_cube_keeps_last_pose_through_misses_and_base_motion(stream):
    memory = Memory()
    last = (-0.10, 0.05, 0.02)
    for _ in range(5):
        memory.update(stream.frame(("green cube", last), ("red cube", (0.1, 0.0, 0.02))))
    for _ in range(100):
        memory.update(stream.frame(("red cube", (0.1, 0.0, 0.02))))
    (green,) = by_label(memory, "green cube")
    assert green.position == list(last) and green.misses == 100 and green.state == "missing"

    stream.move_camera(dx=0.30)  # the base translates 0.30 m
    memory.update(stream.frame(("red cube", (0.1, 0.0, 0.02))))
    (green,) = by_label(memory, "green cube")
    seen = reproject(last, Calibration.from_camera(stream.camera)).visible
    assert green.position == list(last)
    assert green.state == ("missing" if seen else "out_of_view")

    stream.move_camera(dx=0.90)  # now the view has left it entirely
    memory.update(stream.frame())
    (green,) = by_label(memory, "green cube")
    assert green.state == "out_of_view" and green.position == list(last) and green.misses == 102


def test_markers_appearing_one_after_another_have_increasing_first_seen(stream):
    memory = Memory()
    markers = [
        ("yellow marker", (-0.15, 0.0, 0.0)),
        ("yellow marker", (0.0, 0.1, 0.0)),
        ("yellow marker", (0.15, 0.0, 0.0)),
    ]
    for n in range(1, 4):
        for _ in range(3):
            memory.update(stream.frame(*markers[:n]))
    records = sorted(by_label(memory, "yellow marker"), key=lambda o: o.first_seen)
    assert [o.first_seen for o in records] == sorted({o.first_seen for o in records})
    assert [tuple(o.position[:2]) for o in records] == [m[1][:2] for m in markers]


def test_motion_event_keeps_pre_motion_pose_within_1mm_of_rest_pose(stream):
    rng = np.random.default_rng(0)
    rest = np.array([0.05, 0.02, 0.02])
    memory = Memory()
    for _ in range(10):
        memory.update(stream.frame(("blue cube", rest + rng.normal(0, 0.002, 3) * [1, 1, 0])))
    for k in range(1, 11):  # moves 30 cm at 3 cm per frame, then rests
        memory.update(stream.frame(("blue cube", rest + [0.03 * k, 0.0, 0.0])))
    for _ in range(5):
        memory.update(stream.frame(("blue cube", rest + [0.30, 0.0, 0.0])))
    (cube,) = by_label(memory, "blue cube")
    (event,) = cube.motion_events
    assert np.linalg.norm(np.subtract(event.pre_motion_position, rest)) < 0.001
    assert event.position == pytest.approx(list(rest + [0.30, 0, 0]))
    assert event.start == pytest.approx(stream.frames[10 + 1].t)  # first frame beyond 5 cm: k = 2
    assert event.end is not None


def test_object_that_rests_and_moves_again_gets_a_new_motion_event(stream):
    memory = Memory()
    path = (
        [0.0] * 3
        + [0.03 * k for k in range(1, 4)]
        + [0.09] * 4
        + [0.09 + 0.03 * k for k in range(1, 4)]
        + [0.18] * 4
    )
    for x in path:
        memory.update(stream.frame(("red cube", (x, 0.0, 0.02))))
    (cube,) = by_label(memory, "red cube")
    assert len(cube.motion_events) == 2
    assert cube.motion_events[0].pre_motion_position[0] == pytest.approx(0.0)
    assert cube.motion_events[1].pre_motion_position[0] == pytest.approx(0.09)
    assert cube.motion_events[0].start < cube.motion_events[1].start


def shuffle_path(start, end, k, n, bulge):
    """Point k of n on an arc from start to end, bulging sideways so that crossing covers never meet."""
    s = k / n
    p = (1 - s) * np.asarray(start) + s * np.asarray(end)
    return p + np.array([0.0, bulge * np.sin(np.pi * s), 0.0])


def test_cube_covered_and_shuffled_among_three_covers_is_inside_the_right_cover(stream):
    memory = Memory()
    spots = [(-0.15, 0.0, 0.03), (0.0, 0.0, 0.03), (0.15, 0.0, 0.03)]
    cubes = [("red cube", spots[0]), ("green cube", spots[1]), ("blue cube", spots[2])]
    for _ in range(3):
        memory.update(stream.frame(*cubes))
    for _ in range(3):  # covers arrive on top; the cubes vanish beneath them
        memory.update(stream.frame(*[("grey cover", p) for p in spots]))
    red = by_label(memory, "red cube")[0]
    covers = {tuple(o.position): o.id for o in by_label(memory, "grey cover")}
    assert red.contained_in == covers[spots[0]] and red.state == "missing"

    permutation = [2, 0, 1]  # cover on spot i moves to spot permutation[i]
    n = 8
    for k in range(1, n + 1):
        moved = [shuffle_path(spots[i], spots[permutation[i]], k, n, 0.08 * (i - 1)) for i in range(3)]
        memory.update(stream.frame(*[("grey cover", p) for p in moved]))
    red = by_label(memory, "red cube")[0]
    final = {o.id: o.position for o in by_label(memory, "grey cover")}
    assert red.contained_in == covers[spots[0]]
    assert final[red.contained_in] == pytest.approx(list(spots[permutation[0]]))
    assert red.inferred_position == final[red.contained_in]
    assert red.position == list(spots[0])  # inference never overwrites the detected pose

    # the cover is lifted: the cube reappears where the cover carried it, same track, edge cleared
    memory.update(stream.frame(("grey cover", (0.15, 0.12, 0.03)), ("red cube", spots[permutation[0]])))
    red = by_label(memory, "red cube")[0]
    assert red.contained_in is None and red.inferred_position is None and red.state == "visible"
    assert red.position == pytest.approx(list(spots[permutation[0]]))
    assert len(by_label(memory, "red cube")) == 1


def test_object_vanishing_far_from_any_cover_is_not_contained(stream):
    memory = Memory()
    for _ in range(3):
        memory.update(stream.frame(("green cube", (0.0, 0.0, 0.02)), ("grey cover", (0.12, 0.0, 0.03))))
    memory.update(stream.frame(("grey cover", (0.12, 0.0, 0.03))))
    (green,) = by_label(memory, "green cube")
    assert green.state == "missing" and green.contained_in is None


def test_backwards_time_and_unknown_labels_are_rejected_without_touching_the_state(stream):
    memory = Memory(MemoryConfig(labels=["red cube"]))
    for _ in range(3):
        memory.update(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    before = memory.snapshot_json()
    late = stream.frames[0].model_copy(update={"t": 0.05})
    with pytest.raises(FrameRejected, match="time goes backwards"):
        memory.step(late)
    with pytest.raises(FrameRejected, match="unknown labels"):
        memory.step(stream.frame(("red cube", (0.5, 0.0, 0.0)), ("purple cube", (0.0, 0.0, 0.0))))
    assert memory.snapshot_json() == before


def test_same_stream_gives_byte_identical_snapshots(stream):
    rng = np.random.default_rng(1)
    for k in range(40):
        objs = [("red cube", (0.01 * k, 0.0, 0.02)), ("grey cover", (0.1, 0.1, 0.03))]
        objs += [("red cube", tuple(rng.uniform(-0.2, 0.2, 2)) + (0.02,))] if k % 5 == 0 else []
        stream.frame(*objs)
    first, second = Memory(), Memory()
    outs = [[m.update(f) and m.snapshot_json() for f in stream.frames] for m in (first, second)]
    assert outs[0] == outs[1]


def test_image_plane_mode_tracks_normalised_pixels_for_a_fixed_camera(stream):
    memory = Memory(MemoryConfig(coordinates="image", gate_m=0.05))
    for k in range(5):
        f = DetectionFrame(
            t=0.1 * k,
            frame=k,
            camera=stream.camera,
            detections=[{"label": "red cube", "position": [9.0, 9.0, 9.0], "pixel": [112.0 + 2 * k, 56.0]}],
        )
        memory.update(f)
    (cube,) = memory.snapshot().objects
    assert cube.position == pytest.approx([120 / 224, 0.25, 0.0])
    no_pixel = DetectionFrame(
        t=1.0, frame=9, camera=stream.camera, detections=[{"label": "red cube", "position": [0, 0, 0]}]
    )
    with pytest.raises(FrameRejected, match="no pixel"):
        memory.step(no_pixel)


def test_a_track_carries_the_heading_of_its_last_detection_that_measured_one(stream):
    memory = Memory()

    def step(*yaws: float | None) -> None:
        frame = stream.frame(*[("red cube", (0.1 * j, 0.0, 0.02)) for j in range(len(yaws))]).model_dump()
        for det, yaw in zip(frame["detections"], yaws, strict=True):
            det["yaw"] = yaw
        memory.step(DetectionFrame.model_validate_json(json.dumps(frame)))  # as it arrives on the wire

    def yaws() -> dict[str, float | None]:
        return {o.id: o.yaw for o in memory.snapshot().objects}

    step(0.5, None)
    step(None, None)  # no heading measured: the last one stays
    assert yaws() == {"obj-0": 0.5, "obj-1": None}
    step(math.pi, -0.25)
    assert yaws() == {"obj-0": pytest.approx(math.pi), "obj-1": -0.25}
    assert memory.snapshot_json() == memory.snapshot().model_dump_json().encode()
    plain = Memory()
    plain.step(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    assert b'"yaw"' not in plain.snapshot_json()  # omitted where no detection measured one
    with pytest.raises(ValueError, match="yaw"):
        DetectionFrame.model_validate({**stream.frames[0].model_dump(), "detections": [
            {"label": "red cube", "position": [0.0, 0.0, 0.02], "yaw": 4.0}]})  # fmt: skip
