"""Images that are not RGB frames, and frames without objects: a clear ImageError or no detections."""

from __future__ import annotations

import numpy as np
import pytest

from occ4m.geometry import look_at
from occ4m.perception import ImageError, OfflineDetector, Perception, PerceptionConfig
from occ4m.perception.detector import as_rgb
from occ4m.perception.offline import parse_phrase

VOCAB = ["red cube", "green cube", "blue cube", "grey cover", "cyan marker", "magenta sign"]
CAMERA = look_at([0.0, -0.5, 0.6], [0.0, 0.0, 0.0]).to_camera("shoulder")  # any camera over the table


@pytest.fixture(scope="module")
def perception() -> Perception:
    return Perception(PerceptionConfig(), vocabulary=VOCAB)


@pytest.mark.parametrize(
    ("image", "why"),
    [
        (np.zeros((224, 224), np.uint8), "HxWx3"),
        (np.zeros((224, 224, 2), np.uint8), "HxWx3"),
        (np.zeros((3, 224, 224), np.uint8), "HxWx3"),
        (np.zeros((224, 224, 3), np.int32), "dtype"),
        (np.zeros((224, 224, 3), np.uint16), "dtype"),
        (np.zeros((224, 224, 3), bool), "dtype"),
        (np.full((224, 224, 3), np.nan, np.float32), "NaN"),
        (np.full((224, 224, 3), 2.0, np.float64), "[0, 1]"),
        (np.zeros((4, 4, 3), np.uint8), "size"),
        (np.zeros((0, 224, 3), np.uint8), "size"),
        ([[0, 0, 0]], "numpy array"),
        ("not an image", "numpy array"),
    ],
)
def test_a_malformed_image_is_refused_with_a_reason(perception, image, why):
    with pytest.raises(ImageError, match=why.replace("[", r"\[").replace("]", r"\]")):
        perception.perceive_frame(image, CAMERA, 0.0, 0)
    with pytest.raises(ImageError):
        OfflineDetector().detect(image, "red cube")


def test_an_image_of_another_size_than_the_camera_is_refused(perception):
    with pytest.raises(ImageError, match="camera 'shoulder' is 224x224"):
        perception.perceive_frame(np.zeros((120, 160, 3), np.uint8), CAMERA, 0.0, 0)


@pytest.mark.parametrize("fill", [0, 255, 128])
def test_a_flat_image_gives_no_detections(perception, fill):
    frame = perception.perceive_frame(np.full((224, 224, 3), fill, np.uint8), CAMERA, 0.0, 0)
    assert frame.detections == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_gives_no_detections(perception, seed):
    rng = np.random.default_rng(seed)
    noise = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
    assert perception.perceive_frame(noise, CAMERA, 0.0, 0).detections == []
    smooth = rng.random((224, 224, 3)).astype(np.float32)  # float noise in [0, 1] is a valid image too
    assert perception.perceive_frame(smooth, CAMERA, 0.0, 0).detections == []


def test_float_and_rgba_frames_are_read_as_rgb():
    rgb = np.zeros((32, 32, 3), np.uint8)
    rgb[8:16, 8:16] = (200, 10, 10)
    rgba = np.concatenate([rgb, np.full((32, 32, 1), 255, np.uint8)], axis=2)
    assert np.array_equal(as_rgb(rgba), rgb)
    assert np.array_equal(as_rgb(rgb.astype(np.float32) / 255.0), rgb)


def test_a_painted_cube_is_found_and_a_painted_one_pixel_line_is_not():
    """A two-tone square (top and side) is a cube; a thin line of the same colour is not an object."""
    rgb = np.full((224, 224, 3), 215, np.uint8)
    rgb[100:112, 60:80] = (220, 40, 40)  # top
    rgb[112:124, 60:80] = (170, 30, 30)  # side, darker
    rgb[30:31, 100:200] = (220, 40, 40)
    found = OfflineDetector().detect(rgb, "red cube")
    assert len(found) == 1
    u, v = found[0].pixel
    assert 60 <= u < 80 and 100 <= v < 124
    assert found[0].top is not None and found[0].top[1] < v  # the top face lies above the centroid


def test_two_same_colour_cubes_one_behind_the_other_are_two_instances():
    rgb = np.full((224, 224, 3), 215, np.uint8)
    for y, x in ((80, 100), (100, 104)):  # the front cube's top touches the back cube's side
        rgb[y : y + 10, x : x + 18] = (40, 60, 225)
        rgb[y + 10 : y + 20, x : x + 18] = (30, 45, 180)
    found = OfflineDetector().detect(rgb, "blue cube")
    assert len(found) == 2
    tops = sorted(i.top[1] for i in found if i.top is not None)
    assert np.allclose(tops, [84.5, 104.5], atol=1.0)


def test_a_flat_sign_is_not_a_cube_and_a_cube_is_not_a_sign():
    rgb = np.full((224, 224, 3), 215, np.uint8)
    rgb[50:66, 50:70] = (40, 200, 60)  # one tone: a sign
    rgb[150:160, 150:166] = (40, 200, 60)  # two tones: a cube
    rgb[160:170, 150:166] = (30, 150, 45)
    det = OfflineDetector()
    signs, cubes = det.detect(rgb, "green sign"), det.detect(rgb, "green cube")
    assert [round(i.pixel[1]) for i in signs] == [58]
    assert [round(i.pixel[1]) for i in cubes] == [160]


@pytest.mark.parametrize("phrase", ["cube", "red green cube", "", "   "])
def test_a_phrase_without_exactly_one_colour_word_is_refused(phrase):
    with pytest.raises(ValueError, match="colour word"):
        parse_phrase(phrase)
    with pytest.raises(ValueError, match="cannot read phrases"):
        Perception(PerceptionConfig(), vocabulary=["red cube", phrase or "x"])


def test_perception_without_a_vocabulary_is_refused():
    with pytest.raises(ValueError, match="vocabulary"):
        Perception(PerceptionConfig())
