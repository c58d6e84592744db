"""Instances to world points: ray and plane at the class's height, measured depth, workspace rejection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from occ4m.geometry import Calibration, project_points
from occ4m.perception import ImageError, Instance, Perception, PerceptionConfig, WorkspaceBounds
from occ4m.perception.config import load_config
from occ4m.perception.world import as_depth, depth_point
from occ4m.schemas import CameraInfo

# the shoulder camera of the suite: 0.79 m from the table centre, pitched down about 37 degrees
CAMERA = CameraInfo(
    name="shoulder",
    width=224,
    height=224,
    K=[[217.78, 0.0, 112.0], [0.0, 217.78, 112.0], [0.0, 0.0, 1.0]],
    world_to_camera=[
        [0.0, -1.0, 0.0, 0.06],
        [-0.80162, 0.0, -0.597834, -0.036131],
        [0.597834, 0.0, -0.80162, 0.787905],
    ],
)
CALIB = Calibration.from_camera(CAMERA)


class StubDetector:
    """Answers every phrase with fixed instances: the geometry is tested, not the detector."""

    def __init__(self, instances: list[Instance]) -> None:
        self.answer = instances

    def detect(self, rgb, phrase):
        return [i for i in self.answer if i.label == phrase]

    def detect_all(self, rgb, phrases):
        return {p: self.detect(rgb, p) for p in phrases}


def pixel_of(point) -> tuple[float, float]:
    pix, _ = project_points(np.asarray(point, float), CALIB)
    return float(pix[0, 0]), float(pix[0, 1])


def disc_mask(u: float, v: float, r: float = 4.0) -> np.ndarray:
    vs, us = np.mgrid[:224, :224]
    return (us - u) ** 2 + (vs - v) ** 2 <= r * r


def perceive(instances, config=None, heights=None, depth=None):
    labels = sorted({i.label for i in instances}) or ["red cube"]
    perception = Perception(
        config or PerceptionConfig(),
        vocabulary=labels,
        object_heights=heights or {},
        detector=StubDetector(instances),
    )
    return perception.perceive_frame(np.zeros((224, 224, 3), np.uint8), CAMERA, 0.5, 5, depth=depth)


@pytest.mark.parametrize("point", [(0.05, 0.08, 0.025), (-0.15, -0.2, 0.025), (0.2, 0.1, 0.025)])
def test_a_pixel_goes_back_to_its_point_on_the_plane_at_the_class_height(point):
    inst = Instance("red cube", 0.9, (0, 0, 1, 1), pixel_of(point))
    frame = perceive([inst], heights={"red cube": 0.025})
    assert len(frame.detections) == 1
    assert np.allclose(frame.detections[0].position, point, atol=2e-4)
    assert frame.t == 0.5 and frame.frame == 5 and frame.camera == CAMERA


def test_the_wrong_plane_height_moves_the_point_along_the_ray():
    point = (0.05, 0.08, 0.025)
    inst = Instance("red cube", 0.9, (0, 0, 1, 1), pixel_of(point))
    low = perceive([inst], heights={"red cube": 0.0}).detections[0].position
    assert low[2] == 0.0
    assert np.hypot(low[0] - point[0], low[1] - point[1]) > 0.02  # why the height matters
    configured = perceive([inst], PerceptionConfig(heights={"red cube": 0.025})).detections[0].position
    assert np.allclose(configured, point, atol=2e-4)


def test_a_top_face_is_cut_with_the_top_plane_and_reported_at_the_centre_height():
    centre = (0.05, 0.08, 0.025)
    top_centre = (0.05, 0.08, 0.05)
    inst = Instance("red cube", 0.9, (0, 0, 1, 1), pixel_of((0.03, 0.08, 0.025)), top=pixel_of(top_centre))
    position = perceive([inst], heights={"red cube": 0.025}).detections[0].position
    assert np.allclose(position, centre, atol=2e-4)
    off = perceive([inst], PerceptionConfig(use_top_faces=False), heights={"red cube": 0.025})
    assert not np.allclose(off.detections[0].position, centre, atol=0.01)


def plane_depth(z: float) -> np.ndarray:
    """Depth (camera z, metres) of every pixel's ray where it meets the plane at height z."""
    vs, us = np.mgrid[:224, :224].astype(float)
    rays = np.linalg.inv(CALIB.K) @ np.stack([us.ravel(), vs.ravel(), np.ones(us.size)])
    R, t = CALIB.world_to_camera[:, :3], CALIB.world_to_camera[:, 3]
    centre = -R.T @ t
    d_world = R.T @ rays  # direction per unit of camera z
    s = (z - centre[2]) / d_world[2]
    return s.reshape(224, 224)


def test_depth_back_projection_recovers_points_off_the_plane_assumption():
    """A cube lifted 12 cm: the ray-plane point is wrong, the measured depth gives it back."""
    lifted = np.array([0.05, 0.08, 0.145])
    u, v = pixel_of(lifted)
    inst = Instance("red cube", 0.9, (u - 4, v - 4, u + 5, v + 5), (u, v), disc_mask(u, v))
    depth = plane_depth(lifted[2])
    measured = perceive([inst], heights={"red cube": 0.025}, depth=depth).detections[0].position
    assert np.allclose(measured, lifted, atol=2e-3)
    assumed = perceive([inst], heights={"red cube": 0.025}).detections[0].position
    assert np.hypot(assumed[0] - lifted[0], assumed[1] - lifted[1]) > 0.05


def test_integer_depth_is_read_in_millimetres_and_invalid_readings_are_ignored():
    point = np.array([-0.1, 0.05, 0.025])
    u, v = pixel_of(point)
    mask = disc_mask(u, v)
    mm = np.rint(plane_depth(point[2]) * 1000).astype(np.uint16)
    mm[::2, :] = 0  # no reading on every other row
    inst = Instance("red cube", 0.9, (u - 4, v - 4, u + 5, v + 5), (u, v), mask)
    got = perceive([inst], depth=mm).detections[0].position
    assert np.allclose(got, point, atol=3e-3)
    metres = as_depth(mm, 224, 224, 0.001)
    assert np.isnan(metres[0, 0]) and np.isfinite(metres[223, 223])


def test_no_valid_depth_on_an_instance_falls_back_to_the_plane():
    point = (0.02, -0.05, 0.025)
    u, v = pixel_of(point)
    inst = Instance("red cube", 0.9, (u - 4, v - 4, u + 5, v + 5), (u, v), disc_mask(u, v))
    depth = np.full((224, 224), np.nan, np.float32)
    assert depth_point(inst, as_depth(depth, 224, 224, 0.001), CALIB) is None
    got = perceive([inst], heights={"red cube": 0.025}, depth=depth).detections[0].position
    assert np.allclose(got, point, atol=2e-4)


@pytest.mark.parametrize(
    ("depth", "why"),
    [
        (np.zeros((100, 100), np.float32), "224x224"),
        (np.zeros((224, 224, 3), np.float32), "224x224"),
        (np.zeros((224, 224), bool), "dtype"),
        ([[1.0]], "numpy array"),
    ],
)
def test_a_malformed_depth_image_is_refused(depth, why):
    inst = Instance("red cube", 0.9, (0, 0, 1, 1), (112.0, 150.0))
    with pytest.raises(ImageError, match=why):
        perceive([inst], depth=depth)


def at(label: str, pixel: tuple[float, float]) -> Instance:
    u, v = pixel
    return Instance(label, 0.9, (u - 3, v - 3, u + 3, v + 3), pixel)


def test_points_outside_the_workspace_are_rejected():
    inside = at("red cube", pixel_of((0.05, 0.08, 0.025)))
    far = at("blue cube", pixel_of((1.5, 0.0, 0.025)))  # beyond the table
    above = at("green cube", (112.0, 2.0))  # the ray meets the plane far behind the table
    frame = perceive([inside, far, above], heights={"red cube": 0.025, "blue cube": 0.025})
    assert [d.label for d in frame.detections] == ["red cube"]
    tight = PerceptionConfig(workspace=WorkspaceBounds(x=(-0.01, 0.01)))
    assert perceive([inside], tight, heights={"red cube": 0.025}).detections == []


def test_a_ray_that_never_meets_the_plane_gives_no_detection():
    # looking up: above the horizon the ray rises and never meets the table plane
    up = Instance("red cube", 0.9, (0, 0, 1, 1), (112.0, -400.0))
    assert perceive([up]).detections == []


def test_overlapping_answers_to_two_phrases_are_one_detection():
    mask = disc_mask(100, 150, 6)
    a = Instance("red cube", 0.9, (94, 144, 107, 157), (100.0, 150.0), mask)
    b = Instance("orange cube", 0.6, (94, 144, 107, 157), (100.0, 150.0), mask)
    assert [d.label for d in perceive([a, b]).detections] == ["red cube"]


def test_low_scores_are_dropped_when_configured():
    inst = Instance("red cube", 0.3, (0, 0, 1, 1), pixel_of((0.05, 0.08, 0.025)))
    assert len(perceive([inst]).detections) == 1
    assert perceive([inst], PerceptionConfig(min_score=0.5)).detections == []


def test_a_config_file_with_a_typo_or_a_bad_bound_is_refused(tmp_path):
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"heights": {"grey cover": 0.035}, "workspace": {"x": [-1, 1]}}))
    assert load_config(good).heights == {"grey cover": 0.035}
    for bad, why in [
        ({"hieghts": {}}, "hieghts"),
        ({"workspace": {"x": [1, -1]}}, "low < high"),
        ({"detector": "yolo"}, "detector"),
        ({"offline": {"min_area": 2}}, "min_area"),
    ]:
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=why):
            load_config(path)
    with pytest.raises(ValueError, match="cannot read"):
        load_config(tmp_path / "missing.json")
