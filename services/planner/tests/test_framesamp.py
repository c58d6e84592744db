"""FrameSamp: uniform frame sampling, answer parsing, frame constraints and the paper's addendum, and
back-projection with the named frame's calibration, through the real clients against the local server."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occ4m.geometry import Calibration, project_points
from occ4m.planner import BackendError, GeminiConfig, OpenAIConfig, PlanningError
from occ4m.planner import framesamp as fs
from occ4m.planner.llm import GeminiModel, OpenAIModel
from occ4m.recording import list_episodes, load_episode
from occ4m.schemas import CameraInfo
from occ4m.sim import layout
from occ4m.sim.oracle import ground_truth_points


def camera(base: tuple[float, float, float] = layout.HOME_BASE) -> CameraInfo:
    """The suite's nominal shoulder camera for a base pose."""
    return CameraInfo(
        name="shoulder",
        width=layout.CAMERA_SIZE,
        height=layout.CAMERA_SIZE,
        K=layout.shoulder_K().tolist(),
        world_to_camera=layout.shoulder_world_to_camera(base).tolist(),
    )


def normalised(point: list[float], cam: CameraInfo) -> list[float]:
    pix, _ = project_points(point, Calibration.from_camera(cam))
    return list(fs.to_normalised(pix[0], cam.width, cam.height))


# -- sampling -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "k"), [(13, 32), (13, 16), (16, 16), (30, 16), (100, 32), (31, 30), (1000, 16)]
)
def test_uniform_sampling(n: int, k: int) -> None:
    frames = fs.sample_frames(n, k)
    if n <= k:
        assert frames == list(range(n)), "fewer frames than K: all supplied once"
        return
    assert len(frames) == k and len(set(frames)) == k
    assert frames[0] == 0 and frames[-1] == n - 1
    gaps = np.diff(frames)
    assert gaps.max() - gaps.min() <= 1, "uniform spacing"


def test_sampling_all_frames_and_required_frames() -> None:
    assert fs.sample_frames(45, None) == list(range(45))
    frames = fs.sample_frames(100, 16, required=[3, 99])
    assert len(frames) == 16 and 3 in frames and 99 in frames
    with pytest.raises(PlanningError, match="frame 12"):
        fs.sample_frames(10, 16, required=[12])
    assert fs.resolve_constraint("final", 20) == 19 and fs.resolve_constraint(None, 20) is None
    with pytest.raises(PlanningError):
        fs.resolve_constraint(25, 20)


# -- parsing and constraints --------------------------------------------------------------------------------


GOOD = {"pick": [500, 400], "place": [300, 700], "pick_label": "red cube", "pick_frame": 0, "place_frame": 2}


@pytest.mark.parametrize(
    "text",
    [
        json.dumps({"transfers": [GOOD]}),
        json.dumps([GOOD]),
        json.dumps(GOOD),
        "```json\n" + json.dumps({"transfers": [GOOD]}) + "\n```",
    ],
)
def test_parse_good_answers(text: str) -> None:
    (t,) = fs.parse_answer(text, "m", [0, 1, 2])
    assert t.pick == (500, 400) and t.place == (300, 700) and t.pick_frame == 0 and t.place_frame == 2


def test_parse_pick_only() -> None:
    (t,) = fs.parse_answer(
        json.dumps([{"pick": [1, 2], "pick_label": "grey cover", "pick_frame": 5}]), "m", [5]
    )
    assert t.place is None and t.place_frame is None


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ({**GOOD, "pick": [500, 1200]}, r"\[0, 1000\]"),
        ({**GOOD, "pick": [500]}, "pick"),
        ({k: v for k, v in GOOD.items() if k != "pick_label"}, "pick_label"),
        ({**GOOD, "pick_frame": "first"}, "pick_frame"),
        ({**GOOD, "place_frame": 7}, "not supplied"),
        ({**GOOD, "place_frame": None}, "together"),
    ],
)
def test_parse_bad_transfers(item: dict[str, Any], match: str) -> None:
    with pytest.raises(PlanningError, match=match):
        fs.parse_answer(json.dumps([item]), "m", [0, 1, 2])


@pytest.mark.parametrize(
    ("text", "match"),
    [("", "empty"), ("the red cube is left", "malformed JSON"), ("[]", "no transfers"), ("42", "not a list")],
)
def test_parse_malformed(text: str, match: str) -> None:
    with pytest.raises(BackendError, match=match):
        fs.parse_answer(text, "m", [0])


def test_constraints_fail_or_override() -> None:
    (t,) = fs.parse_answer(json.dumps([GOOD]), "m", [0, 1, 2])
    assert fs.enforce_constraints([t], None, 2, "m") == [t]
    with pytest.raises(PlanningError, match="places in frame 2, must be 1"):
        fs.enforce_constraints([t], None, 1, "m")
    with pytest.raises(PlanningError, match="picks in frame 0, must be 2"):
        fs.enforce_constraints([t], 2, None, "m")
    (o,) = fs.enforce_constraints([t], 2, 1, "m", on_violation="override")
    assert (o.pick_frame, o.place_frame, o.pick, o.place) == (2, 1, t.pick, t.place)


def test_addendum_is_the_papers() -> None:
    (text,) = fs.constraint_text(None, 12, final=12)
    assert text == (
        "You MUST give the place point in the CURRENT (last) frame and set place_frame = 12. Use earlier "
        "frames only to remember the vanished target; do not point to an earlier frame."
    )
    (t4,) = fs.constraint_text(22, None, final=22)
    assert t4.startswith("You MUST give the pick point in the CURRENT (last) frame and set pick_frame = 22.")
    (t5,) = fs.constraint_text(None, 3, final=18)
    assert "frame 3" in t5 and "place_frame = 3" in t5


# -- back-projection -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("height", [0.0, 0.001, 0.025, 0.035])
def test_back_projection_recovers_the_world_point(height: float) -> None:
    rng = np.random.default_rng(7)
    for base in [layout.HOME_BASE, (-0.72, 0.29, 0.0), (-0.65, 1.6, 0.0)]:
        cam = camera(base)
        for _ in range(5):
            p = [base[0] + 0.65 + rng.uniform(-0.15, 0.15), base[1] + rng.uniform(-0.2, 0.2), height]
            got = fs.ground(normalised(p, cam), 0, cam, height, "m")
            assert math.dist(got.world, p) < 1e-6
            wrong = fs.ground(normalised(p, cam), 0, cam, height + 0.025, "m")
            assert math.dist(wrong.world[:2], p[:2]) > 0.01, "the plane height matters"


def test_pixel_convention_round_trip() -> None:
    assert fs.to_pixel([0, 0], 224, 224) == (-0.5, -0.5)
    assert fs.to_pixel([1000, 1000], 224, 224) == (223.5, 223.5)
    yx = fs.to_normalised((100.25, 37.0), 224, 200)
    assert np.allclose(fs.to_pixel(yx, 224, 200), (100.25, 37.0))


# -- one call through the local server ------------------------------------------------------------------------


def history(n: int, move_at: int) -> tuple[list[np.ndarray], list[CameraInfo]]:
    """n frames; the base translates 0.30 m sideways from frame `move_at` on (as in T1c)."""
    images = [np.full((224, 224, 3), i, dtype=np.uint8) for i in range(n)]
    cams = [camera(layout.HOME_BASE if i < move_at else (-0.72, 0.29, 0.0)) for i in range(n)]
    return images, cams


def test_framesamp_gemini_viewpoint_transfer(model_server: Any, bodies: Any) -> None:
    n = 40
    images, cams = history(n, move_at=30)
    pick, place = [0.05, 0.3, 0.025], [0.02, 0.05, 0.025]
    answer = {
        "pick": normalised(pick, cams[-1]),
        "pick_label": "red cube",
        "pick_frame": n - 1,
        "place": normalised(place, cams[-1]),  # in the current, post-motion frame
        "place_frame": n - 1,
    }
    model_server.answer(bodies.gemini(json.dumps({"transfers": [answer]})))
    model = GeminiModel(GeminiConfig(api_key="k", base_url=model_server.url, timeout_s=10))
    goal = "Put the red cube where the green cube was."
    result = fs.framesamp(goal, images, cams, model, k=16, place_frame="final", heights=[(0.025, 0.025)])
    assert len(result.frames) == 16 and result.frames[-1] == n - 1
    (t,) = result.transfers
    assert math.dist(t.pick.world, pick) < 1e-6 and math.dist(t.place.world, place) < 1e-6  # type: ignore[union-attr]
    assert [s.skill for s in result.plan.steps] == ["pick", "place"]
    assert result.plan.steps[1].target.point == t.place.world  # type: ignore[union-attr]

    (req,) = model_server.requests
    parts = req.body["contents"][0]["parts"]
    inline = [p for p in parts if "inlineData" in p]
    assert len(inline) == 16 and all(
        (p["inlineData"].get("mimeType") or p["inlineData"].get("mime_type")) == "image/png" for p in inline
    )
    data = inline[0]["inlineData"]["data"]  # the SDK sends url-safe base64 without padding
    first = base64.urlsafe_b64decode(data + "=" * (-len(data) % 4))
    assert first.startswith(b"\x89PNG")
    texts = " ".join(p["text"] for p in parts if "text" in p)
    assert goal in texts and f"set place_frame = {n - 1}" in texts
    labels = [p["text"] for p in parts if p.get("text", "").startswith("Frame ")]
    assert labels == [f"Frame {f}:" for f in result.frames]


def test_framesamp_openai_images_and_violation(model_server: Any, bodies: Any) -> None:
    images, cams = history(12, move_at=100)
    answer = [
        {"pick": [500, 500], "pick_label": "grey cover", "pick_frame": 4}
    ]  # T4: must be the final frame
    model = OpenAIModel(OpenAIConfig(base_url=model_server.url + "/v1", model="llava", timeout_s=10))
    model_server.answer(bodies.openai(json.dumps(answer)))
    with pytest.raises(PlanningError, match="picks in frame 4, must be 11"):
        fs.framesamp(
            "Pick up the cover that is hiding the red cube.", images, cams, model, pick_frame="final"
        )
    (req,) = model_server.requests
    content = req.body["messages"][1]["content"]
    urls = [c["image_url"]["url"] for c in content if c["type"] == "image_url"]
    assert len(urls) == 12 and all(u.startswith("data:image/png;base64,") for u in urls)
    assert "set pick_frame = 11" in content[-1]["text"]
    model_server.reset()
    model_server.answer(bodies.openai("sorry, I cannot see a cover"))
    with pytest.raises(BackendError, match="malformed JSON"):
        fs.framesamp("Pick up the cover.", images, cams, model, pick_frame="final")


# -- on recorded episodes --------------------------------------------------------------------------------------


def last_seen(episode: Any, name: str) -> int:
    """The last frame in which the simulator saw an object (where a perfect model would point)."""
    if name not in [o.name for o in episode.meta.objects]:  # a fixture (T6 bins): fixed, in every frame
        return int(episode.num_frames - 1)
    seen = np.flatnonzero(episode.frames["object_visible"][:, episode.meta.object_index(name)])
    return int(seen[-1])


@pytest.mark.sim
@pytest.mark.parametrize("task", ["T1", "T1b", "T1c", "T2", "T3", "T4", "T5", "T6"])
def test_framesamp_on_recordings(recordings: Path, task: str, model_server: Any, bodies: Any) -> None:
    """An answer that points exactly at the ground truth in the constrained frames comes back as the ground
    truth world points: the frame's own calibration and the target height are used."""
    model = GeminiModel(GeminiConfig(api_key="k", base_url=model_server.url, timeout_s=10))
    for path in list_episodes(recordings, task)[:1]:
        episode = load_episode(path)
        targets = ground_truth_points(episode)
        _, cams = fs.episode_inputs(episode)
        n = episode.num_frames
        answer = []
        for tr in targets:
            pick_frame = last_seen(episode, tr.pick.object) if tr.pick.frame is None else tr.pick.frame
            item: dict[str, Any] = {
                "pick": normalised(list(tr.pick.position), cams[pick_frame]),
                "pick_label": tr.pick.label,
                "pick_frame": pick_frame,
            }
            if tr.place is not None:
                place_frame = tr.place.frame
                if place_frame is None:
                    place_frame = last_seen(episode, tr.place.object)
                item["place"] = normalised(list(tr.place.position), cams[place_frame])
                item["place_frame"] = place_frame
            answer.append(item)
        model_server.reset()
        model_server.answer(bodies.gemini(json.dumps({"transfers": answer})))
        result = fs.framesamp_episode(episode, model, fs.FrameSampConfig(k=16))
        assert len(result.transfers) == len(targets)
        for got, want in zip(result.transfers, targets, strict=True):
            assert math.dist(got.pick.world[:2], want.pick.xy) < 1e-3
            if want.place is not None:
                assert got.place is not None and math.dist(got.place.world[:2], want.place.xy) < 1e-3
        fc = episode.meta.ground_truth["frame_constraints"]
        texts = " ".join(p for p in result.prompt if isinstance(p, str))
        for what in ("pick", "place"):
            if fc[f"{what}_frame"] is not None:
                assert f"set {what}_frame = {fs.resolve_constraint(fc[f'{what}_frame'], n)}" in texts
