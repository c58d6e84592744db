"""The uncertainty-aware association against the paper's rule (`MemoryConfig.tracking`), on the two T4 cases
that the paper's rule gets wrong (docs/memory.md): identical covers whose images merge while one swaps past
another, and covers back-projected far off their place while they are lowered through the air; and the
uncertainty per track that the rule reports (a position covariance, containment as a probability per
cover)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from occ4m.memory.tracker import Memory
from occ4m.schemas import DetectionFrame, MemoryConfig, MemorySnapshot, ObjectRecord

PAPER = MemoryConfig(tracking="paper")
COVER = "grey cover"
Scene = list[tuple[str, tuple[float, float]]]


def frames_of(stream, scenes: list[Scene]) -> list[DetectionFrame]:
    """One frame of `stream` (the conftest's, 10 Hz) per scene, every detection on the table plane."""
    return [stream.frame(*[(label, (x, y, 0.02)) for label, (x, y) in scene]) for scene in scenes]


def fold(frames: list[DetectionFrame], config: MemoryConfig | None = None) -> MemorySnapshot:
    memory = Memory(config)
    for frame in frames:
        memory.step(frame)
    return memory.snapshot()


def cover_of(snapshot: MemorySnapshot, label: str) -> list[float] | None:
    """Where the cover the memory holds `label` under is (None: not contained)."""
    (obj,) = [o for o in snapshot.objects if o.label == label]
    return None if obj.contained_in is None else snapshot.by_id()[obj.contained_in].position[:2]


# -- a swap past a resting identical cover ----------------------------------------------------------------

RED, PARTNER, BYSTANDER = np.array([0.0, 0.0]), np.array([-0.14, -0.14]), np.array([0.02, -0.16])
MERGE_M = 0.05  # two covers closer than this are one blob in the image: one detection at their midpoint


def half_turn(a: np.ndarray, b: np.ndarray, n: int, sense: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The places of two objects swapping by a half-turn about their midpoint in `n` frames (eased as
    the sim's T4 swaps are)."""
    mid, half = (a + b) / 2, (a - b) / 2
    out = []
    for k in range(1, n + 1):
        ang = sense * np.pi * (1 - np.cos(np.pi * k / n)) / 2
        c, s = np.cos(ang), np.sin(ang)
        r = np.array([c * half[0] - s * half[1], s * half[0] + c * half[1]])
        out.append((mid + r, mid - r))
    return out


def seen(covers: list[np.ndarray]) -> Scene:
    """The covers' detections: one per cover, or one for two that are nearer than MERGE_M."""
    scene: Scene = []
    taken: set[int] = set()
    for i, p in enumerate(covers):
        if i in taken:
            continue
        j = next((j for j in range(i + 1, len(covers)) if np.hypot(*(covers[j] - p)) < MERGE_M), None)
        if j is not None:
            taken.add(j)
            p = (p + covers[j]) / 2
        scene.append((COVER, (p[0], p[1])))
    return scene


def swap_stream(stream) -> tuple[list[DetectionFrame], int]:
    """Three cubes, three identical covers lowered onto them, then the red cube's cover swaps with its
    partner by a half-turn whose arc passes the third cover at rest. Returns the stream and how many of
    its frames saw fewer covers than there are (merged: a cover missed)."""
    rest = [RED, PARTNER, BYSTANDER]
    scenes: list[Scene] = [
        [(c, (p[0], p[1])) for c, p in zip(("red cube", "green cube", "blue cube"), rest, strict=True)]
    ] * 3
    scenes += [seen(rest)] * 3
    for a, b in half_turn(RED, PARTNER, 8, -1.0):
        scenes.append(seen([a, b, BYSTANDER]))
    scenes += [seen([PARTNER, RED, BYSTANDER])] * 3
    merged = sum(1 for s in scenes if s and s[0][0] == COVER and len(s) < 3)
    return frames_of(stream, scenes), merged


def test_a_cover_swapping_past_an_identical_resting_one_keeps_its_cube_where_the_paper_rule_loses_it(stream):
    frames, merged = swap_stream(stream)
    assert merged >= 1  # the arc passes close enough to the third cover that a frame sees two covers only
    assert cover_of(fold(frames), "red cube") == pytest.approx(PARTNER.tolist(), abs=1e-6)
    # The paper's rule: the resting cover takes the merged blob and, with it, a velocity; the swapping
    # cover, missed, is extrapolated on past the bend; the two trade identities.
    paper = cover_of(fold(frames, PAPER), "red cube")
    assert paper is not None and paper != pytest.approx(PARTNER.tolist(), abs=0.03)


def test_a_merged_detection_moves_the_resting_track_without_giving_it_a_velocity(stream):
    two = [(COVER, (0.0, 0.0)), (COVER, (0.1, 0.0))]
    closer = [(COVER, (0.0, 0.0)), (COVER, (0.06, 0.0))]  # the second cover moves in at 0.4 m/s
    blob = [(COVER, (0.005, 0.0))]  # one detection for both, nearer the resting cover: it takes it
    frames = frames_of(stream, [two, two, two, closer, blob])
    for config, velocity in ((None, 0.0), (PAPER, 0.05)):
        memory = Memory(config)
        for frame in frames:
            memory.step(frame)
        (resting,) = [o for o in memory.snapshot().objects if o.state == "visible"]
        assert resting.id == "obj-0" and memory._table.position[0, :2].tolist() == [0.005, 0.0]
        assert memory._table.velocity[0, 0] == pytest.approx(velocity)


# -- covers lowered through the air ------------------------------------------------------------------------

CUBE_A, CUBE_B = (0.0, 0.0), (0.0, -0.17)
#: While lowered, a cover is back-projected onto the table plane this far beyond where it lands (away from
#: the camera, +y): the one landing on A is first seen 30 cm off, beyond the gate of its next detection;
#: the one landing on B is first seen right over A, where A vanishes behind it.
OFF_A = [0.30, 0.13, 0.06, 0.0]
OFF_B = [0.18, 0.10, 0.05, 0.0]


def lowered_covers(stream) -> list[DetectionFrame]:
    scenes: list[Scene] = [[("red cube", CUBE_A), ("green cube", CUBE_B)]] * 3
    for k, (da, db) in enumerate(zip(OFF_A, OFF_B, strict=True)):
        scene: Scene = [(COVER, (CUBE_A[0], CUBE_A[1] + da)), (COVER, (CUBE_B[0], CUBE_B[1] + db))]
        scenes.append(scene + ([("green cube", CUBE_B)] if k == 0 else []))
    scenes += [[(COVER, CUBE_A), (COVER, CUBE_B)]] * 3
    return frames_of(stream, scenes)


def test_a_cover_seen_once_in_the_air_stays_tentative_and_cubes_go_under_the_covers_that_land_on_them(stream):
    snapshot = fold(lowered_covers(stream))
    covers = [o for o in snapshot.objects if o.label == COVER]
    assert sorted(tuple(o.position[:2]) for o in covers) == [CUBE_B, CUBE_A]
    assert [(o.label, o.position[:2]) for o in snapshot.tentative] == [(COVER, [0.0, 0.30])]
    assert cover_of(snapshot, "red cube") == list(CUBE_A)
    assert cover_of(snapshot, "green cube") == list(CUBE_B)
    assert snapshot.tentative[0].id not in {o.contained_in for o in snapshot.objects}


def test_the_paper_rule_reports_the_airborne_cover_and_binds_a_cube_to_the_wrong_one(stream):
    snapshot = fold(lowered_covers(stream), PAPER)
    assert len([o for o in snapshot.objects if o.label == COVER]) == 3 and not snapshot.tentative
    assert cover_of(snapshot, "red cube") == list(CUBE_B)  # the cover that was in the air above it


def test_containment_is_announced_once_the_cover_has_settled(stream):
    memory = Memory()
    announced = [
        (e.frame, e.kind) for f in lowered_covers(stream) for e in memory.step(f) if e.kind == "containment"
    ]
    assert announced == [(7, "containment"), (7, "containment")]  # landed at frame 6, still at frame 7


#: Detector noise below the stated 1 cm sigma but above `rest_m`: consecutive detections of a resting cover
#: alternate 1.2 cm either side of its place (2.4 cm apart, within 4 sigma; beyond the 1 cm `rest_m`).
NOISE = (0.012, -0.012)


def jittered_swap(stream) -> list[DetectionFrame]:
    """The red cube at A and the green one at B, covered (the cubes vanish as the covers land), the covers
    at rest, then exchanged by a half-turn and at rest again; every cover detection `NOISE` off its place."""
    a, b = np.array([0.0, 0.0]), np.array([0.2, 0.0])
    places = [(a, b)] * 6 + half_turn(a, b, 8, 1.0) + [(b, a)] * 4
    scenes: list[Scene] = [[("red cube", (a[0], a[1])), ("green cube", (b[0], b[1]))]] * 3
    for k, (p, q) in enumerate(places):
        dx = NOISE[k % 2]
        scenes.append([(COVER, (p[0] + dx, p[1])), (COVER, (q[0] - dx, q[1]))])
    return frames_of(stream, scenes)


def test_a_cover_at_rest_under_noise_above_rest_m_settles_and_its_cube_follows_it_through_a_swap(stream):
    # A cover has settled when its consecutive detections are within the detector's noise (confirm_sigmas x
    # position_sigma_m), not rest_m: held pending, the red cube's edge would be re-judged at each frame it is
    # missed and taken by whichever cover is nearest its last place, the wrong one once they are swapped.
    memory = Memory()
    announced = [e.cover_id for f in jittered_swap(stream) for e in memory.step(f) if e.kind == "containment"]
    assert len(announced) >= 2  # both edges final
    snapshot = memory.snapshot()
    assert cover_of(snapshot, "red cube") == pytest.approx([0.2, 0.0], abs=0.013)  # B, within the noise
    assert cover_of(snapshot, "green cube") == pytest.approx([0.0, 0.0], abs=0.013)
    # With a detector stated to be as exact as rest_m / confirm_sigmas, the same noise never settles it.
    strict = Memory(MemoryConfig(position_sigma_m=0.0025, confirm_hits=1))
    events = [e.kind for f in jittered_swap(stream) for e in strict.step(f)]
    assert "containment" not in events


def test_a_cube_vanishing_when_its_cover_is_missed_too_is_bound_at_its_next_miss(stream):
    # The cube vanishes in a frame where the cover coming down on it is missed as well: no cover is near
    # at its first miss. At the next, the cover is seen on it, and takes it.
    scenes: list[Scene] = [[("red cube", (0.0, 0.0))]] * 3 + [[]] + [[(COVER, (0.0, 0.0))]] * 3
    snapshot = fold(frames_of(stream, scenes))
    assert cover_of(snapshot, "red cube") == [0.0, 0.0]
    (red,) = [o for o in fold(frames_of(stream, scenes), PAPER).objects if o.label == "red cube"]
    assert red.contained_in is None  # the paper's rule judges containment at the first miss only


def test_containment_is_measured_from_the_rest_pose_of_an_object_at_rest(stream):
    # The cube's last detection, partly hidden by the cover landing on it, is 4.5 cm off its rest pose,
    # halfway to a second cover: from there the two covers are equally near; from its rest pose, the cover
    # on it is the one.
    cube = [("red cube", (0.0, 0.0))]
    covers = [(COVER, (0.0, 0.0)), (COVER, (0.09, 0.0))]
    scenes: list[Scene] = [cube] * 4 + [[("red cube", (0.045, 0.0)), *covers]] + [covers] * 3
    memory = Memory()
    for frame in frames_of(stream, scenes):
        memory.step(frame)
    red, p, places = red_cover(memory.snapshot())
    assert places[red.contained_in] == [0.0, 0.0] and p[red.contained_in] > 0.99


# -- tentative tracks ----------------------------------------------------------------------------------------


def test_a_tentative_track_is_listed_apart_and_announced_at_its_confirmation(stream):
    memory = Memory()
    first = frames_of(stream, [[("red cube", (0.1, 0.0))]] * 3)
    assert [e.kind for e in memory.step(first[0])] == []
    snapshot = memory.snapshot()
    assert snapshot.objects == [] and [o.id for o in snapshot.tentative] == ["obj-0"]
    assert b'"tentative"' in memory.snapshot_json()
    created = memory.step(first[1])
    assert [(e.kind, e.track_id) for e in created] == [("track_created", "obj-0")]
    snapshot = memory.snapshot()
    assert [o.id for o in snapshot.objects] == ["obj-0"] and snapshot.objects[0].first_seen == 0.0
    assert b'"tentative"' not in memory.snapshot_json()  # the key is left out when there are none
    assert memory.snapshot_json() == snapshot.model_dump_json().encode()


def test_a_track_whose_detections_hop_beyond_the_gate_stays_tentative(stream):
    # Detections hopping 6 cm to and fro, beyond the 4 cm gate of its rest pose and of its last detection
    # moved on along its velocity: never consistent. Seen again where it was last, it is confirmed.
    xs = [0.0, 0.06, 0.0, 0.06, 0.0, 0.06]
    memory = Memory()
    frames = frames_of(stream, [[("red cube", (x, 0.0))] for x in [*xs, 0.06]])
    for frame in frames[:-1]:
        memory.step(frame)
    assert memory.snapshot().objects == [] and len(memory.snapshot().tentative) == 1
    memory.step(frames[-1])
    assert [o.id for o in memory.snapshot().objects] == ["obj-0"]


def test_a_tentative_track_restarts_at_rest_where_an_inconsistent_detection_put_it(stream):
    # A marker first seen 5.5 cm off (a noisy first detection), then where it is, missed once, seen there
    # again. The second detection restarts the count and the track with it (at rest there, no motion): the
    # third, where the second was, confirms it. Kept moving from the first pair, the track would be
    # predicted 11 cm further on and never confirmed.
    scenes: list[Scene] = [[("cyan marker", (-0.107, 0.026))], [("cyan marker", (-0.1, -0.029))], []]
    scenes.append([("cyan marker", (-0.108, -0.025))])
    memory = Memory()
    for frame in frames_of(stream, scenes):
        memory.step(frame)
    (marker,) = memory.snapshot().objects
    assert marker.motion_events == [] and marker.position[:2] == [-0.108, -0.025]


def test_a_tentative_track_moving_faster_than_the_gate_is_confirmed_along_its_velocity(stream):
    # A cover first seen moving at 5 cm a frame: its second detection is beyond the gate of its first (the
    # count restarts there), its third is where the second moved on along its velocity.
    frames = frames_of(stream, [[(COVER, (0.05 * k, 0.0))] for k in range(3)])
    assert [o.position[0] for o in fold(frames).objects] == [0.1]
    assert fold(frames[:2]).objects == []


@pytest.mark.parametrize("confirm_hits", [1, 3])
def test_confirm_hits_is_how_many_detections_confirm_a_track(stream, confirm_hits):
    memory = Memory(MemoryConfig(confirm_hits=confirm_hits))
    frames = frames_of(stream, [[("red cube", (0.0, 0.0))]] * 3)
    reported = []
    for frame in frames:
        memory.step(frame)
        reported.append(len(memory.snapshot().objects))
    assert reported == [0] * (confirm_hits - 1) + [1] * (4 - confirm_hits)


def test_the_confirmation_gate_is_a_multiple_of_the_detector_noise(stream):
    # A resting cube detected 3 cm from its first detection: within 4 sigma of a 1 cm detector, not of 5 mm.
    frames = frames_of(stream, [[("red cube", (0.0, 0.0))], [("red cube", (0.03, 0.0))]])
    assert [o.id for o in fold(frames).objects] == ["obj-0"]
    assert fold(frames, MemoryConfig(position_sigma_m=0.005)).objects == []
    assert fold(frames, MemoryConfig(position_sigma_m=0.005, confirm_sigmas=8.0)).objects != []


@pytest.mark.parametrize("missed", [1, 2, 3])
def test_a_missed_tentative_track_keeps_its_count_for_confirm_max_misses_frames(stream, missed):
    frames = frames_of(stream, [[("red cube", (0.0, 0.0))], *[[]] * missed, [("red cube", (0.0, 0.0))]])
    assert len(fold(frames).objects) == (1 if missed <= 2 else 0)
    assert fold(frames, MemoryConfig(confirm_max_misses=0)).objects == []
    assert len(fold(frames, MemoryConfig(confirm_max_misses=missed)).objects) == 1


@pytest.mark.parametrize(("x", "objects"), [(0.02, 1), (0.10, 2)])
def test_a_second_detection_beside_a_confirmed_twin_confirms_no_track(stream, x, objects):
    # A duplicated detection 2 cm off a confirmed cube, every frame: the same object, not a new one. A
    # second cube 10 cm away is confirmed.
    cube = ("red cube", (0.0, 0.0))
    frames = frames_of(stream, [[cube]] * 2 + [[cube, ("red cube", (x, 0.0))]] * 4)
    snapshot = fold(frames)
    assert len(snapshot.objects) == objects
    assert len(snapshot.objects) + len(snapshot.tentative) == 2


def test_the_paper_rule_reports_every_track_from_its_first_detection_whatever_confirm_hits_says(stream):
    memory = Memory(MemoryConfig(tracking="paper", confirm_hits=5))
    memory.step(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    assert [o.id for o in memory.snapshot().objects] == ["obj-0"]


def test_a_velocity_survives_a_missed_frame(stream):
    # Two red cubes in a convoy 5 cm apart at 4 cm per frame; the leader is missed once. Predicted at
    # rest where it reappears (a velocity from consecutive detections only), the leader would sit, tightly
    # predicted, right where the follower arrives next, and the two would trade ids.
    scenes: list[Scene] = []
    for k in range(12):
        step = 0.04 * max(0, k - 2)
        scene: Scene = [("red cube", (0.10 + step, 0.0)), ("red cube", (0.05 + step, 0.0))]
        scenes.append(scene[1:] if k == 6 else scene)
    frames = frames_of(stream, scenes)

    def leader(config: MemoryConfig) -> str:
        return max(fold(frames, config).objects, key=lambda o: o.position[0]).id

    assert leader(MemoryConfig()) == "obj-0"
    assert leader(MemoryConfig(velocity_max_misses=0)) == "obj-1"


# -- a cover starting to move, and one unseen while it turns ---------------------------------------------


def test_a_cover_that_has_just_started_to_move_is_followed_before_its_motion_event_opens(stream):
    # A starts towards B at 0.35 m/s: 3.5 cm out, under the 5 cm motion onset, it is no longer at rest.
    # Next frame B is not detected (merged into A's image) and A's detection is nearer B's rest pose
    # (6.5 cm) than A's (7.5 cm); predicted along its velocity, A keeps it.
    scenes: list[Scene] = [[(COVER, (0.0, 0.0)), (COVER, (0.14, 0.0))]] * 3
    scenes += [[(COVER, (0.035, 0.0)), (COVER, (0.14, 0.0))], [(COVER, (0.075, 0.0))]]
    frames = frames_of(stream, scenes)
    for config in (None, PAPER):
        snapshot = fold(frames, config)
        assert [(o.id, o.state, o.position[0]) for o in snapshot.objects] == [
            ("obj-0", "visible", 0.075),
            ("obj-1", "missing", 0.14),
        ]


def test_a_cover_unseen_while_it_turns_takes_its_far_detection_through_a_gate_grown_with_its_spread(stream):
    # B comes down past A at rest at 0.45 m/s, is unseen for two frames (merged into A) while it turns,
    # and reappears 13.6 cm from its prediction (beyond the 12 cm gate) and 8.9 cm from A. A fixed gate
    # leaves B only A's detection, and the Hungarian solve, which matches as many pairs as it can, swaps
    # the two; grown with B's spread (its 13.5 cm step), the gate lets each keep its own.
    a = (0.0, 0.0)
    scenes: list[Scene] = [[(COVER, a), (COVER, (0.004, round(0.238 - 0.045 * k, 6)))] for k in range(5)]
    scenes += [[(COVER, a)]] * 2 + [[(COVER, a), (COVER, (0.082, 0.035))]]
    frames = frames_of(stream, scenes)
    places = {o.id: o.position[:2] for o in fold(frames).objects}
    assert places == {"obj-0": list(a), "obj-1": [0.082, 0.035]}
    places = {o.id: o.position[:2] for o in fold(frames, PAPER).objects}
    assert places == {"obj-0": [0.082, 0.035], "obj-1": list(a)}


# -- the uncertainty per track: a position covariance, containment as a probability per cover -------------
# A planar covariance that grows while an object is missing (`process_noise_m2_per_s`) and follows its
# container, and containment as a probability per cover, carried along ambiguous cover assignments; absent
# under the paper's rule. Schema checks of both fields.

CFG = MemoryConfig()
SIGMA2, Q = CFG.position_sigma_m**2, CFG.process_noise_m2_per_s


def test_a_missing_objects_covariance_grows_with_the_time_unseen_and_shrinks_when_it_is_seen_again(stream):
    memory = Memory()
    seen = [("red cube", (0.0, 0.0, 0.02)), ("green cube", (0.2, 0.0, 0.02))]
    for _ in range(3):
        memory.step(stream.frame(*seen))
    variances = []
    for _ in range(5):  # the red cube unseen, in view
        memory.step(stream.frame(seen[1]))
        red = memory.snapshot().by_id()["obj-0"]
        assert red.state == "missing" and red.covariance is not None
        (xx, xy), (yx, yy) = red.covariance
        assert xy == yx == 0.0 and xx == yy
        variances.append(xx)
    assert variances == pytest.approx([SIGMA2 + Q * 0.1 * k for k in range(1, 6)], rel=1e-6)
    assert memory.snapshot().by_id()["obj-1"].covariance == [[SIGMA2, 0.0], [0.0, SIGMA2]]
    memory.step(stream.frame(*seen))
    assert memory.snapshot().by_id()["obj-0"].covariance == [[SIGMA2, 0.0], [0.0, SIGMA2]]


def test_a_contained_objects_covariance_follows_its_cover(stream):
    memory = Memory()
    for _ in range(3):
        memory.step(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    for _ in range(3):
        memory.step(stream.frame((COVER, (0.0, 0.0, 0.02))))
    for _ in range(4):  # the cover unseen too, for longer than the cube
        memory.step(stream.frame())
    by_id = memory.snapshot().by_id()
    red, cover = by_id["obj-0"], by_id["obj-1"]
    assert red.contained_in == "obj-1" and [c.cover_id for c in red.containment or []] == ["obj-1"]
    assert cover.covariance == [[SIGMA2 + Q * 0.4, 0.0], [0.0, SIGMA2 + Q * 0.4]]
    assert red.covariance == cover.covariance  # not the cube's own (unseen for 0.7 s)


A, B, C = np.array([0.0, 0.0]), np.array([-0.14, -0.14]), np.array([0.16, -0.1])


def shuffle(stream, unseen: set[int]) -> list[DetectionFrame]:
    """Three cubes under three covers; the red cube's cover (at A) and the green one's (at B) swap by a
    half-turn of 8 frames beside the third cover at rest, both covers unseen in the turn's frames `unseen`."""
    rest = [A, B, C]
    scenes = [
        [(c, (p[0], p[1])) for c, p in zip(("red cube", "green cube", "blue cube"), rest, strict=True)]
    ] * 3
    scenes += [[(COVER, (p[0], p[1])) for p in rest]] * 3
    for k, (a, b) in enumerate(half_turn(A, B, 8, -1.0)):
        scenes.append(
            [(COVER, (C[0], C[1]))] + ([] if k in unseen else [(COVER, (a[0], a[1])), (COVER, (b[0], b[1]))])
        )
    scenes += [[(COVER, (B[0], B[1])), (COVER, (A[0], A[1])), (COVER, (C[0], C[1]))]] * 3
    return frames_of(stream, scenes)


def red_cover(snapshot: MemorySnapshot) -> tuple[ObjectRecord, dict[str, float], dict[str, list[float]]]:
    """The red cube's record, its probability per cover id, and where each cover is."""
    (red,) = [o for o in snapshot.objects if o.label == "red cube"]
    assert red.contained_in is not None and red.containment is not None
    places = {o.id: o.position[:2] for o in snapshot.objects if o.label == COVER}
    return red, {c.cover_id: c.p for c in red.containment}, places


def at(places: dict[str, list[float]], where: np.ndarray) -> str:
    (cover,) = [i for i, p in places.items() if np.hypot(*(np.array(p) - where)) < 0.01]
    return cover


def test_a_cleanly_seen_shuffle_leaves_the_cube_under_its_cover_with_p_1(stream):
    red, p, places = red_cover(fold(shuffle(stream, set())))
    assert red.contained_in == at(places, B)  # the cover that started at A ends at B
    assert p[red.contained_in] > 0.99


def test_a_shuffle_seen_with_misses_leaves_a_probability_on_both_swapped_covers(stream):
    red, p, places = red_cover(fold(shuffle(stream, {2, 3, 4})))
    right, other = at(places, B), at(places, A)
    assert red.contained_in == right
    assert 0.5 < p[right] < 0.9 and 0.1 < p[other] < 0.5  # "under obj-3 with p = 0.64, obj-4 p = 0.35"
    assert p.get(at(places, C), 0.0) < 0.05  # the cover at rest is hardly a candidate
    assert sum(p.values()) == pytest.approx(1.0, abs=1e-5)
    # the covariance spans both candidates: its spread along the line between them is that of a mixture
    cov = np.array(red.covariance)
    assert cov[0, 0] > 0.1 * float(np.sum((A - B) ** 2) / 2)


def test_a_shuffle_the_rule_loses_is_no_confident_wrong_answer(stream):
    red, p, places = red_cover(fold(shuffle(stream, {2, 3, 4, 5})))
    assert red.contained_in == at(places, A)  # the hard answer is wrong here ...
    assert p[at(places, B)] > 0.3  # ... and says so


def test_merged_cover_detections_in_a_swap_leave_most_of_the_probability_on_the_right_cover(stream):
    frames, _ = swap_stream(stream)
    red, p, places = red_cover(fold(frames))
    assert places[red.contained_in] == pytest.approx([-0.14, -0.14], abs=1e-6)
    assert 0.5 < p[red.contained_in] < 1.0


def test_the_paper_rule_reports_neither_covariance_nor_containment(stream):
    snapshot = fold(shuffle(stream, {2, 3, 4}), PAPER)
    for o in snapshot.objects:
        assert o.covariance is None and o.containment is None
    assert all(
        "covariance" not in o and "containment" not in o
        for o in json.loads(snapshot.model_dump_json())["objects"]
    )


def test_process_noise_is_configurable_and_validated(stream):
    memory = Memory(MemoryConfig(process_noise_m2_per_s=0.0))
    memory.step(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    memory.step(stream.frame(("red cube", (0.0, 0.0, 0.02))))
    for _ in range(3):
        memory.step(stream.frame())
    assert memory.snapshot().objects[0].covariance == [[SIGMA2, 0.0], [0.0, SIGMA2]]
    for bad in (-1e-4, float("nan"), float("inf")):
        with pytest.raises(ValidationError, match="process_noise_m2_per_s"):
            MemoryConfig(process_noise_m2_per_s=bad)


RECORD = {
    "id": "obj-0",
    "label": "red cube",
    "position": [0.0, 0.0, 0.02],
    "state": "missing",
    "first_seen": 0.0,
    "last_seen": 0.5,
    "misses": 3,
    "contained_in": "obj-4",
    "inferred_position": [0.1, 0.0, 0.02],
    "covariance": [[1e-4, 0.0], [0.0, 1e-4]],
    "containment": [{"cover_id": "obj-4", "p": 0.7}, {"cover_id": "obj-5", "p": 0.3}],
}


def test_a_record_with_a_covariance_and_a_containment_validates():
    record = ObjectRecord.model_validate(RECORD)
    assert [c.p for c in record.containment or []] == [0.7, 0.3]
    assert ObjectRecord.model_validate(RECORD | {"covariance": None, "containment": None}).covariance is None


@pytest.mark.parametrize(
    ("change", "error"),
    [
        ({"covariance": [[1e-4, 1e-5], [0.0, 1e-4]]}, "symmetric"),
        ({"covariance": [[-1e-4, 0.0], [0.0, 1e-4]]}, "positive semi-definite"),
        ({"covariance": [[1e-4, 1.0], [1.0, 1e-4]]}, "positive semi-definite"),
        ({"covariance": [[1e-4, 0.0], [0.0, float("nan")]]}, "finite number"),
        ({"covariance": [[1e-4, 0.0, 0.0], [0.0, 1e-4]]}, "at most 2 items"),
        ({"covariance": [[1e-4, 0.0]]}, "at least 2 items"),
        ({"containment": [{"cover_id": "obj-4", "p": 0.7}, {"cover_id": "obj-5", "p": 0.2}]}, "sum to 1"),
        ({"containment": [{"cover_id": "obj-4", "p": 0.5}, {"cover_id": "obj-4", "p": 0.5}]}, "twice"),
        (
            {"containment": [{"cover_id": "obj-4", "p": 0.3}, {"cover_id": "obj-5", "p": 0.7}]},
            "most probable",
        ),
        ({"containment": [{"cover_id": "obj-4", "p": 1.2}]}, "less than or equal to 1"),
        (
            {"containment": [{"cover_id": "obj-4", "p": 1.0}, {"cover_id": "obj-5", "p": 0.0}]},
            "greater than 0",
        ),
        ({"contained_in": None, "inferred_position": None}, "containment needs contained_in"),
    ],
)
def test_a_bad_covariance_or_containment_is_rejected_with_a_clear_error(change, error):
    with pytest.raises(ValidationError, match=error):
        ObjectRecord.model_validate(RECORD | change)


# -- motion onsets under noise ------------------------------------------------------------------------------


def test_one_outlying_detection_opens_no_motion_event(stream):
    # A resting cube's one detection 7 cm off (a false positive taken in a frame the cube was missed), then
    # the cube where it was: one detection is no motion (confirm_hits: 2). The paper's rule opens an event.
    scenes: list[Scene] = [[("red cube", (0.0, 0.0))]] * 4 + [[("red cube", (0.07, 0.0))]]
    scenes += [[("red cube", (0.0, 0.0))]] * 3
    frames = frames_of(stream, scenes)
    memory = Memory()
    kinds = [e.kind for f in frames for e in memory.step(f)]
    assert "motion_onset" not in kinds and memory.snapshot().objects[0].motion_events == []
    assert len(fold(frames, PAPER).objects[0].motion_events) == 1
    assert len(fold(frames, MemoryConfig(confirm_hits=1)).objects[0].motion_events) == 1


def test_a_motion_onset_is_confirmed_by_a_second_departed_detection_and_starts_at_the_first(stream):
    # A cube leaves its rest pose at 6 cm a frame, missed once on the way: the onset is announced at the
    # second detection beyond motion_onset_m and starts at the first, from the rest pose it left.
    scenes: list[Scene] = [[("red cube", (0.0, 0.0))]] * 4 + [[("red cube", (0.06, 0.0))], []]
    scenes += [[("red cube", (0.18, 0.0))]]
    memory = Memory()
    onsets = [
        (e.frame, e.kind)
        for f in frames_of(stream, scenes)
        for e in memory.step(f)
        if e.kind == "motion_onset"
    ]
    assert onsets == [(6, "motion_onset")]
    (event,) = memory.snapshot().objects[0].motion_events
    assert event.start == 0.4 and event.pre_motion_position == [0.0, 0.0, 0.02]
