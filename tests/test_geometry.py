"""Eq. 1 and its inverses: property tests of the round trip world -> pixel -> world."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from occ4m.geometry import (
    Calibration,
    back_project_depth,
    back_project_to_plane,
    in_image,
    look_at,
    project_points,
    reproject,
)

coord = st.floats(-0.4, 0.4, allow_nan=False)
eyes = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.9, -0.3), st.floats(0.3, 1.0))


@settings(max_examples=200, deadline=None)
@given(eye=eyes, x=coord, y=coord, h=st.floats(0.0, 0.1), f=st.floats(60, 400))
def test_point_on_plane_round_trips_through_its_pixel(eye, x, y, h, f):
    calib = look_at(eye, (0.0, 0.0, 0.0), f=f)
    point = np.array([x, y, h])
    proj = reproject(point, calib)
    assert proj.in_front
    back = back_project_to_plane(proj.pixel, calib, height=h)
    assert back is not None
    np.testing.assert_allclose(back, point, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(eye=eyes, x=coord, y=coord, z=st.floats(-0.2, 0.3))
def test_depth_back_projection_inverts_projection(eye, x, y, z):
    calib = look_at(eye, (0.0, 0.0, 0.0))
    point = np.array([x, y, z])
    proj = reproject(point, calib)
    if not proj.in_front:  # on or behind the camera plane: no measured depth can put it there
        with pytest.raises(ValueError, match="depth must be a positive"):
            back_project_depth(proj.pixel, proj.depth, calib)
        return
    assume(proj.depth > 1e-3)  # within a millimetre of the camera plane the pixel is ill-conditioned
    np.testing.assert_allclose(back_project_depth(proj.pixel, proj.depth, calib), point, atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(eye=eyes, tx=coord, ty=coord, size=st.sampled_from([(224, 224), (64, 48), (8, 8)]))
def test_look_at_centres_the_target_keeps_the_image_x_axis_level_and_sits_at_the_eye(eye, tx, ty, size):
    width, height = size
    calib = look_at(eye, (tx, ty, 0.0), width=width, height=height)
    np.testing.assert_allclose(reproject((tx, ty, 0.0), calib).pixel, [width / 2, height / 2], atol=1e-9)
    R = calib.world_to_camera[:, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0) and abs(R[0, 2]) < 1e-12  # a rotation; no roll
    assert R[1, 2] < 0 or R[2].tolist() == [0, 0, -1]  # image down is world down (unless looking down)
    np.testing.assert_allclose(calib.camera_center, eye, atol=1e-12)
    wire = Calibration.from_camera(calib.to_camera("shoulder"))
    assert (wire.width, wire.height) == (width, height)
    assert np.array_equal(wire.K, calib.K) and np.array_equal(wire.world_to_camera, calib.world_to_camera)


def test_look_at_straight_down_keeps_world_x_as_image_x():
    calib = look_at((0.3, 0.2, 0.8), (0.3, 0.2, 0.0), f=180.0)
    assert calib.world_to_camera.tolist() == [[1, 0, 0, -0.3], [0, -1, 0, 0.2], [0, 0, -1, 0.8]]
    assert reproject((0.4, 0.2, 0.0), calib).pixel[0] > 112  # world +x is image right


def test_depth_back_projection_of_many_pixels_is_each_pixels_and_refuses_a_bad_depth():
    calib = look_at((0.1, -0.5, 0.6), (0.0, 0.0, 0.0))
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, 0.02], [-0.2, 0.1, 0.1]])
    pixels, depths = project_points(points, calib)
    np.testing.assert_allclose(back_project_depth(pixels, depths, calib), points, atol=1e-9)
    for pixel, depth, point in zip(pixels, depths, points, strict=True):
        np.testing.assert_allclose(back_project_depth(pixel, depth, calib), point, atol=1e-9)
    with pytest.raises(ValueError, match="got nan"):
        back_project_depth(pixels, [0.5, np.nan, 0.5], calib)
    with pytest.raises(ValueError, match="3 pixels but 2 depths"):
        back_project_depth(pixels, depths[:2], calib)


def test_reprojection_matches_the_pinhole_formula_and_visibility_tests():
    calib = look_at((0.0, -0.5, 0.5), (0.0, 0.0, 0.0))
    p = np.array([0.05, 0.02, 0.0])
    cam = calib.world_to_camera @ np.append(p, 1.0)
    expected = (calib.K @ cam)[:2] / cam[2]
    proj = reproject(p, calib)
    np.testing.assert_allclose(proj.pixel, expected)
    assert proj.visible
    behind = reproject([0.0, -2.0, 1.5], calib)  # behind the camera
    assert not behind.in_front and not behind.visible
    far_left = reproject([-5.0, 0.0, 0.0], calib)
    assert far_left.in_front and not far_left.in_image
    pix, depth = project_points([[0.0, -2.0, 1.5], p], calib)
    assert np.isnan(pix[0]).all() and depth[0] < 0 and np.allclose(pix[1], expected)
    assert in_image([-0.5, 0.0], 224, 224) and not in_image([223.5, 0.0], 224, 224)


def test_ray_parallel_to_or_away_from_the_plane_gives_no_point():
    level = look_at((0.0, -0.5, 0.3), (0.0, 0.5, 0.3))  # looking horizontally
    assert back_project_to_plane([112.0, 112.0], level, height=0.0) is None  # the centre ray is parallel
    assert back_project_to_plane([112.0, 10.0], level, height=0.0) is None  # upward ray: behind
    with pytest.raises(ValueError, match="positive finite"):
        back_project_depth([1.0, 1.0], float("nan"), level)
