"""Every task condition records, and each recording agrees with itself and with its task's script.

These read the shared ``recordings`` fixture (two seeds of every condition, recorded once per sim source).
"""

from __future__ import annotations

import colorsys
import itertools
import re
from pathlib import Path

import numpy as np
import pytest

from occ4m.recording import FRAME_KEYS, Episode, list_episodes, load_episode
from occ4m.sim.oracle import camera_info

pytestmark = pytest.mark.sim

TASKS = ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"]
SIZE = 224


def _episodes(recordings: Path, task: str | None = None) -> list[Episode]:
    eps = [load_episode(p) for p in list_episodes(recordings, task)]
    assert eps, f"no recordings of {task or 'any task'} in {recordings}"
    return eps


def _first(mask: np.ndarray) -> int:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else -1


def _last(mask: np.ndarray) -> int:
    idx = np.flatnonzero(mask)
    return int(idx[-1]) if len(idx) else -1


def _xy(ep: Episode, name: str, frame: int) -> np.ndarray:
    return np.asarray(ep.frames["object_poses"][frame, ep.meta.object_index(name), :2])


def test_every_condition_records_two_seeds(recordings: Path) -> None:
    for task in TASKS:
        seeds = sorted(load_episode(p).meta.seed for p in list_episodes(recordings, task))
        assert seeds == [0, 1], (task, seeds)


def test_recorded_arrays_are_consistent(recordings: Path) -> None:
    for ep in _episodes(recordings):
        f, m = ep.frames, ep.meta
        n, k = m.num_frames, len(m.objects)
        name = ep.path.name
        assert set(FRAME_KEYS) <= set(f), name
        assert 10 <= n <= 40, (name, n)
        for cam in ("shoulder", "wrist"):
            assert f[f"{cam}_rgb"].shape == (n, SIZE, SIZE, 3) and f[f"{cam}_rgb"].dtype == np.uint8
            assert f[f"{cam}_K"].shape == (n, 3, 3)
            assert f[f"{cam}_world_to_camera"].shape == (n, 3, 4)
            for i in range(n):
                camera_info(ep, i, cam)  # the wire model validates K and a rigid world_to_camera
        assert f["t"].shape == (n,) and np.all(np.diff(f["t"]) > 0) and f["t"][0] == 0.0
        assert np.allclose(f["t"], m.t) and np.allclose(np.diff(f["t"]), m.dt)
        assert f["base_pose"].shape == (n, 3)
        assert f["object_poses"].shape == (n, k, 7)
        assert f["object_present"].shape == f["object_visible"].shape == (n, k)
        present, visible = f["object_present"], f["object_visible"]
        assert present.dtype == visible.dtype == np.bool_
        assert not (visible & ~present).any(), name
        xy = f["object_poses"][..., :2]
        dist = np.linalg.norm(xy, axis=-1)
        # absent objects are parked far away, present ones stand on a table (A at y = 0, B at y = 1.6)
        assert (dist[~present] > 10).all(), name
        assert (np.abs(xy[present][:, 0]) < 0.4).all(), name
        assert (np.minimum(np.abs(xy[present][:, 1]), np.abs(xy[present][:, 1] - 1.6)) < 0.55).all(), name
        assert (f["object_poses"][present][:, 2] >= 0).all(), name
        # every object of the episode is seen at some point, and every frame shows something
        assert visible.any(axis=0).all(), (name, visible.any(axis=0))
        assert (f["shoulder_rgb"].reshape(n, -1).std(axis=1) > 10).all(), name
        assert [o.label for o in m.objects] and set(m.vocabulary) == {o.label for o in m.objects}
        assert m.goal and m.e2e["kind"] in ("place", "grasp")


def _hsv(rgb: np.ndarray) -> tuple[float, float, float]:
    return colorsys.rgb_to_hsv(*(np.asarray(rgb, dtype=float) / 255.0))


def _hue_distance(a: float, b: float) -> float:
    d = abs(a - b) % 1.0
    return min(d, 1.0 - d)


def test_calibration_projects_objects_onto_their_colour(recordings: Path) -> None:
    """A visible object's true centre, projected with its frame's K and world_to_camera, lands on a pixel of
    that object's colour (hue for coloured objects; darker than the table for the grey covers). Objects with
    another one within 6 cm are skipped (a cover coming down over its cube hides the cube's centre)."""
    checked = 0
    for ep in _episodes(recordings):
        f = ep.frames
        for j, obj in enumerate(ep.meta.objects):
            want_h, want_s, _ = colorsys.rgb_to_hsv(*obj.rgb)
            for i in np.flatnonzero(f["object_visible"][:, j]):
                others = f["object_present"][i] & (np.arange(len(ep.meta.objects)) != j)
                near = np.linalg.norm(f["object_poses"][i, others, :2] - f["object_poses"][i, j, :2], axis=1)
                if (near < 0.06).any():  # e.g. a cover coming down over its cube
                    continue
                K, T = f["shoulder_K"][i], f["shoulder_world_to_camera"][i]
                c = T[:, :3] @ f["object_poses"][i, j, :3] + T[:, 3]
                u, v = (K @ c)[:2] / c[2]
                if not (2 <= u < SIZE - 2 and 2 <= v < SIZE - 2):
                    continue
                r, c = round(float(v)), round(float(u))
                patch = f["shoulder_rgb"][i, r - 1 : r + 2, c - 1 : c + 2]
                rgb = np.median(patch.reshape(-1, 3), axis=0)
                h, s, val = _hsv(rgb)
                where = f"{ep.path.name} frame {i} {obj.name} at ({u:.0f}, {v:.0f}): rgb {rgb}"
                if want_s > 0.5:
                    assert s > 0.35 and _hue_distance(h, want_h) < 0.06, where
                else:  # grey cover: unsaturated and darker than the table top
                    assert s < 0.25 and val < 0.75, where
                checked += 1
    assert checked > 500


PLACE_WORDS = re.compile(r"\btable [A-Z]\b|\b\w+ bin\b")


def test_every_place_a_goal_names_is_in_the_episode(recordings: Path) -> None:
    """A planner knows no layout of its own: every place a goal names ("table B", "left bin") is one of the
    episode's places (``tables`` and ``fixtures``); only T5 (tables) and T6 (bins) name any."""
    for ep in _episodes(recordings):
        named = set(PLACE_WORDS.findall(ep.meta.goal))
        places = ep.meta.places()
        assert named <= set(places), (ep.path.name, named, places)
        assert bool(named) == (ep.meta.task in ("T5", "T6")), (ep.path.name, ep.meta.goal)
        if ep.meta.task == "T5":
            assert set(places) == {"table A", "table B"} and places["table A"] != places["table B"]


def test_t1_green_cube_vanishes_and_is_the_place_target(recordings: Path) -> None:
    for task in ("T1", "T1b", "T1c"):
        for ep in _episodes(recordings, task):
            f, m = ep.frames, ep.meta
            g, r = m.object_index("green_cube"), m.object_index("red_cube")
            present = f["object_present"][:, g]
            gone = _first(~present)
            assert gone > 0 and not present[gone:].any(), ep.path.name
            assert f["object_present"][:, r].all()
            (tr,) = m.ground_truth["transfers"]
            assert tr["pick"]["object"] == "red_cube"
            assert np.allclose(tr["pick"]["position"][:2], _xy(ep, "red_cube", -1), atol=1e-4)
            assert np.allclose(tr["place"]["position"][:2], _xy(ep, "green_cube", gone - 1), atol=1e-4)
            assert np.allclose(m.e2e["items"][0]["target"], tr["place"]["position"][:2])
            assert m.e2e["items"][0]["radius"] == 0.08
            want = None if task == "T1" else "final"
            assert m.ground_truth["frame_constraints"]["place_frame"] == want
            base = f["base_pose"]
            if task == "T1c":
                # fixed until the cube vanishes, then a 0.30 m translation without turning
                assert np.allclose(base[:gone], base[0], atol=1e-5)
                shift = np.linalg.norm(base[-1, :2] - base[0, :2])
                assert abs(shift - 0.30) < 0.01, shift
                assert abs(base[-1, 2] - base[0, 2]) < 1e-4
                assert not np.allclose(f["shoulder_world_to_camera"][-1], f["shoulder_world_to_camera"][0])
            else:
                assert np.allclose(base, base[0], atol=1e-5)
                assert np.allclose(f["shoulder_world_to_camera"], f["shoulder_world_to_camera"][0], atol=1e-5)


def test_t2_markers_appear_in_the_recorded_order(recordings: Path) -> None:
    for ep in _episodes(recordings, "T2"):
        f, m = ep.frames, ep.meta
        markers = [o.name for o in m.objects if o.kind == "marker"]
        assert len(markers) == 3
        appear = {n: _first(f["object_present"][:, m.object_index(n)]) for n in markers}
        order = sorted(markers, key=lambda n: appear[n])
        assert len(set(appear.values())) == 3 and min(appear.values()) > 0
        ids = m.ground_truth["identities"]
        assert [ids["first_marker"], ids["second_marker"], ids["third_marker"]] == order
        blue, red = m.ground_truth["transfers"]
        assert blue["pick"]["object"] == "blue_cube" and red["pick"]["object"] == "red_cube"
        assert np.allclose(blue["place"]["position"][:2], _xy(ep, order[0], -1), atol=1e-4)
        assert np.allclose(red["place"]["position"][:2], _xy(ep, order[1], -1), atol=1e-4)
        assert [it["radius"] for it in m.e2e["items"]] == [0.12, 0.12]


def test_t3_movers_and_pre_motion_pose(recordings: Path) -> None:
    for ep in _episodes(recordings, "T3"):
        f, m = ep.frames, ep.meta
        cubes = [o.name for o in m.objects]
        onset, end = {}, {}
        for n in cubes:
            xy = f["object_poses"][:, m.object_index(n), :2]
            moving = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-4
            onset[n], end[n] = _first(moving), _last(moving)
            assert onset[n] >= 0, f"{ep.path.name}: {n} never moves"
            assert moving[onset[n] : end[n] + 1].all(), f"{n} moves more than once"
            assert 0.15 - 1e-3 <= np.linalg.norm(xy[-1] - xy[0]) <= 0.25 + 1e-3
        movers = sorted(cubes, key=lambda n: onset[n])
        assert all(end[a] < onset[b] for a, b in itertools.pairwise(movers)), "motions overlap"
        assert m.ground_truth["identities"]["movers"] == movers
        (tr,) = m.ground_truth["transfers"]
        assert tr["pick"]["object"] == movers[1] == m.ground_truth["identities"]["pick"]
        assert np.allclose(tr["pick"]["position"][:2], _xy(ep, movers[1], -1), atol=1e-4)
        assert np.allclose(tr["place"]["position"][:2], _xy(ep, movers[0], 0), atol=1e-4)
        assert 20 <= m.num_frames <= 40


def test_t4_shuffle_permutes_the_covers_and_keeps_the_contents(recordings: Path) -> None:
    for ep in _episodes(recordings, "T4"):
        f, m = ep.frames, ep.meta
        ids = m.ground_truth["identities"]
        covers = [o.name for o in m.objects if o.kind == "cover"]
        assert len(covers) == 3 and len({(o.color, o.label) for o in m.objects if o.kind == "cover"}) == 1
        lowered = _first(f["object_present"][:, m.object_index(covers[0])]) + 3
        start = {c: _xy(ep, c, lowered) for c in covers}
        for c in covers:
            assert np.allclose(start[c], ids["start_slots"][c], atol=1e-4)
            # its cube sits under it from lowering to the end, hidden from the camera
            cube = m.object_index(ids["contents"][c])
            track = f["object_poses"][lowered:, cube, :2] - f["object_poses"][lowered:, m.object_index(c), :2]
            assert np.abs(track).max() < 1e-4
            assert not f["object_visible"][lowered:, cube].any()
        # every cover ends on another cover's start place (a derangement)
        for c in covers:
            end = _xy(ep, c, -1)
            hits = [d for d in covers if np.linalg.norm(end - start[d]) < 1e-3]
            assert len(hits) == 1 and hits[0] != c, (ep.path.name, c, hits)
        hider = [c for c in covers if ids["contents"][c] == "red_cube"]
        assert hider == [ids["pick"]] and m.e2e == {"kind": "grasp", "object": ids["pick"]}
        (tr,) = m.ground_truth["transfers"]
        assert tr["place"] is None and m.ground_truth["frame_constraints"]["pick_frame"] == "final"
        assert np.allclose(tr["pick"]["position"][:2], _xy(ep, ids["pick"], -1), atol=1e-4)
        # the shuffle is watched: no cover jumps more than 6 cm between frames
        for c in covers:
            xy = f["object_poses"][lowered:, m.object_index(c), :2]
            assert np.linalg.norm(np.diff(xy, axis=0), axis=1).max() <= 0.06 + 1e-4


def test_t5_sign_vanishes_and_the_robot_visits_table_b(recordings: Path) -> None:
    for ep in _episodes(recordings, "T5"):
        f, m = ep.frames, ep.meta
        ids = m.ground_truth["identities"]
        q = ids["query_color"]
        assert ids["sign"] == f"{q}_sign" and ids["pick"] == f"{q}_cube" and q in m.goal
        signs = [o for o in m.objects if o.kind == "sign"]
        cubes = [o for o in m.objects if o.kind == "cube"]
        assert sorted(o.color for o in signs) == sorted(o.color for o in cubes) and len(signs) == 3
        s = m.object_index(ids["sign"])
        last = _last(f["object_present"][:, s])
        assert m.ground_truth["frame_constraints"]["place_frame"] == last
        assert f["object_visible"][last, s] and not f["object_present"][last + 1 :, s].any()
        (tr,) = m.ground_truth["transfers"]
        assert np.allclose(tr["place"]["position"][:2], _xy(ep, ids["sign"], last), atol=1e-4)
        table_a, table_b = m.places()["table A"], m.places()["table B"]
        assert abs(tr["pick"]["position"][1] - table_b[1]) < 0.3
        assert abs(_xy(ep, ids["sign"], last)[1] - table_a[1]) < 0.3
        base = f["base_pose"]
        assert abs(base[:, 1].max() - table_b[1]) < 1e-3 and np.allclose(base[-1], base[0], atol=1e-4)
        assert _first(base[:, 1] > 0.01) > last  # the drive starts after the sign vanished
        # the query cube is seen from table B only
        cube = m.object_index(ids["pick"])
        assert (f["base_pose"][f["object_visible"][:, cube], 1] > 0.8).all()


def test_t6_cubes_turn_blue_in_place(recordings: Path) -> None:
    for ep in _episodes(recordings, "T6"):
        f, m = ep.frames, ep.meta
        blues = [o.name for o in m.objects if o.color == "blue"]
        originals = [o.name for o in m.objects if o.color in ("red", "green")]
        assert len(blues) == len(originals) == 4
        ids = m.ground_truth["identities"]
        switch = _first(f["object_present"][:, m.object_index(blues[0])])
        assert switch > 0
        for o in originals:
            j = m.object_index(o)
            assert f["object_present"][:switch, j].all() and not f["object_present"][switch:, j].any()
        for b in blues:
            assert f["object_present"][switch:, m.object_index(b)].all()
            same = [
                o for o in originals if np.linalg.norm(_xy(ep, o, switch - 1) - _xy(ep, b, switch)) < 1e-4
            ]
            assert len(same) == 1, (b, same)
            assert ids[b] == same[0].split("_")[0]
        red = sum(c == "red" for c in (ids[b] for b in blues))
        assert m.ground_truth["counts"] == {"red": red, "green": 4 - red} and 1 <= red <= 3
        bins = {fx["name"]: fx["position"][:2] for fx in m.fixtures}
        for tr in m.ground_truth["transfers"]:
            want = "bin_left" if tr["pick"]["original_color"] == "red" else "bin_right"
            assert tr["place"]["reference"] == want
            assert np.allclose(tr["place"]["position"][:2], bins[want])
        # left is +y in the robot's view (it faces +x)
        assert bins["bin_left"][1] > 0 > bins["bin_right"][1]
