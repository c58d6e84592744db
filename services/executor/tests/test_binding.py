"""Target binding, cue reprojection and rendering, base trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from occ4m.executor.base import BaseTrajectory
from occ4m.executor.binding import BindingError, CueBinder, resolve
from occ4m.executor.render import YELLOW, draw_ring
from occ4m.geometry import Calibration, look_at, reproject
from occ4m.schemas import MemorySnapshot, PlanStep, Target


def camera_at(x: float) -> Calibration:
    """The shoulder camera of a base at (x, -0.5): 0.6 m up, looking at the table ahead."""
    return look_at([x, -0.5, 0.6], [x, 0.0, 0.0])


def snapshot(t: float, **objects: list[float]) -> MemorySnapshot:
    return MemorySnapshot.model_validate(
        {
            "t": t,
            "frame": int(t * 10),
            "objects": [
                {
                    "id": k,
                    "label": "red cube",
                    "position": p,
                    "state": "visible",
                    "first_seen": 0.0,
                    "last_seen": t,
                    "misses": 0,
                }
                for k, p in objects.items()
            ],
        }
    )


def test_historical_place_cue_stays_fixed_in_the_world_while_its_pixel_moves_with_the_base():
    place = [0.05, 0.1, 0.02]
    binder = CueBinder(0, PlanStep(skill="place", target=Target(point=place)))
    cues = [
        binder.cue(t, k, snapshot(t), camera_at(0.1 * k), "shoulder")
        for k, t in enumerate([0.0, 1.0, 2.0, 3.0])
    ]
    assert all(c.world_point == pytest.approx(place) for c in cues)
    for k, c in enumerate(cues):
        assert c.pixel == pytest.approx(reproject(place, camera_at(0.1 * k)).pixel.tolist(), abs=1e-9)
    assert cues[0].pixel[0] - cues[-1].pixel[0] > 30  # the base moved 0.3 m to the right: the cue moves left


def test_track_bound_cue_follows_the_object_at_chunk_boundaries_only():
    binder = CueBinder(0, PlanStep(skill="pick", target=Target(track_id="obj-1")), chunk_s=0.8)
    cam = camera_at(0.0)
    first = binder.cue(0.0, 0, snapshot(0.0, **{"obj-1": [0.0, 0.0, 0.02]}), cam, "shoulder")
    moved = {"obj-1": [0.2, 0.0, 0.02]}
    within = binder.cue(0.5, 5, snapshot(0.5, **moved), cam, "shoulder")  # mid-chunk: not yet re-grounded
    after = binder.cue(0.8, 8, snapshot(0.8, **moved), cam, "shoulder")
    assert within.world_point == first.world_point == [0.0, 0.0, 0.02]
    assert after.world_point == [0.2, 0.0, 0.02]
    assert after.pixel == pytest.approx(reproject(moved["obj-1"], cam).pixel.tolist())
    assert binder.updates == 2 and [c.seq for c in (first, within, after)] == [0, 1, 2]


def test_contained_track_resolves_to_its_cover_and_unknown_tracks_fail():
    snap = MemorySnapshot.model_validate(
        {
            "t": 1.0,
            "frame": 10,
            "objects": [
                {
                    "id": "obj-0",
                    "label": "red cube",
                    "position": [0, 0, 0.02],
                    "state": "missing",
                    "first_seen": 0,
                    "last_seen": 0.5,
                    "misses": 5,
                    "contained_in": "obj-1",
                    "inferred_position": [0.15, 0.0, 0.03],
                },
                {
                    "id": "obj-1",
                    "label": "grey cover",
                    "position": [0.15, 0.0, 0.03],
                    "state": "visible",
                    "first_seen": 0,
                    "last_seen": 1.0,
                    "misses": 0,
                },
            ],
        }
    )
    assert resolve(Target(track_id="obj-0"), snap).tolist() == [0.15, 0.0, 0.03]
    with pytest.raises(BindingError, match="obj-9"):
        resolve(Target(track_id="obj-9"), snap)


def test_cue_behind_the_camera_has_no_pixel_and_is_not_in_view():
    binder = CueBinder(0, PlanStep(skill="place", target=Target(point=[0.0, -2.0, 0.0])))
    cue = binder.cue(0.0, 0, snapshot(0.0), camera_at(0.0), "shoulder")
    assert cue.pixel is None and not cue.in_view


def test_ring_is_drawn_centred_on_the_cue_pixel():
    image = np.zeros((224, 224, 3), np.uint8)
    out = draw_ring(image, (100.25, 60.75))
    ys, xs = np.nonzero(np.all(out == YELLOW, axis=2) | (out.sum(axis=2) > 0))
    assert abs(xs.mean() - 100.25) < 0.5 and abs(ys.mean() - 60.75) < 0.5
    assert image.sum() == 0  # the input is not modified
    assert np.array_equal(draw_ring(image, None), image)
    with pytest.raises(ValueError, match="RGB uint8"):
        draw_ring(np.zeros((224, 224), np.float32), (1, 1))


def test_base_trajectory_ramps_up_cruises_and_stops_at_the_goal():
    traj = BaseTrajectory(start=(0.0, 0.0), goal=(0.3, 0.0), max_speed=0.2, accel=0.5)
    ts = np.linspace(0, traj.duration, 400)
    speeds = np.array([traj.speed(t) for t in ts])
    assert traj.position(traj.duration) == pytest.approx([0.3, 0.0])
    assert traj.position(traj.duration + 5) == pytest.approx([0.3, 0.0])
    assert speeds.max() == pytest.approx(0.2, abs=1e-3) and speeds[0] == 0 and speeds[-1] == 0
    assert np.all(np.abs(np.diff(speeds) / np.diff(ts)) <= 0.5 + 1e-6)
    dist = np.array([traj.distance(t) for t in ts])
    assert np.all(np.diff(dist) >= -1e-12)
    short = BaseTrajectory(start=(0.0, 0.0), goal=(0.0, 0.01), max_speed=1.0, accel=0.5)
    assert max(short.speed(t) for t in np.linspace(0, short.duration, 50)) < 1.0  # never reaches cruise
