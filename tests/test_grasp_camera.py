import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from grasp.camera import (Intrinsics, camera_pose_to_base, grasp_in_camera, grasp_on_table, quaternion_from_matrix,
                          quaternion_from_yaw, robust_depth, table_opening)
from grasp.rectangle import Grasp
from tests.support.geometry import rotate

K = Intrinsics(fx=600.0, fy=500.0, cx=320.0, cy=240.0)


def _rotation_z(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_intrinsics_validate():
    with pytest.raises(ValueError, match="focal"):
        Intrinsics(0, 500, 320, 240)
    with pytest.raises(ValueError, match="finite"):
        Intrinsics(600, 500, math.nan, 240)
    with pytest.raises(ValueError, match="number"):
        Intrinsics("x", 500, 320, 240)
    half = K.scaled(0.5)
    assert (half.fx, half.fy, half.cx, half.cy) == (300, 250, 159.75, 119.75)


def test_scaled_intrinsics_project_where_cv2_resize_puts_the_point():
    """A bright pixel's centroid after cv2.resize lands where the scaled intrinsics project its ray."""
    image = np.zeros((480, 640), np.float32)
    image[241:243, 357:359] = 1.0  # a 2 x 2 block centred on (357.5, 241.5)
    ray = ((357.5 - K.cx) / K.fx, (241.5 - K.cy) / K.fy)
    for scale in (0.5, 0.25):
        small = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        rows, cols = np.nonzero(small)
        weights = small[rows, cols]
        k = K.scaled(scale)
        assert np.average(cols, weights=weights) == pytest.approx(k.cx + ray[0] * k.fx, abs=1e-6)
        assert np.average(rows, weights=weights) == pytest.approx(k.cy + ray[1] * k.fy, abs=1e-6)


def test_robust_depth_median_ignores_holes():
    depth = np.full((50, 60), 0.8, np.float32)
    depth[20:25, 30:35] = 0.0
    depth[22, 31] = np.nan
    depth[19, 30] = 5.0  # one outlier: the median ignores it
    assert robust_depth(depth, 32, 22, radius=3) == pytest.approx(0.8)
    assert robust_depth(depth, 32, 22, radius=1) is None  # only holes within 1 px
    assert robust_depth(depth, -50, -50) is None
    assert robust_depth(depth, 0, 0, radius=0) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="2-D"):
        robust_depth(np.zeros(5), 0, 0)


def test_grasp_in_camera_hand_computed():
    depth = np.full((480, 640), 0.5, np.float32)
    g = Grasp(x=440, y=140, angle=math.radians(30), length=60, width=20)
    pose = grasp_in_camera(g, depth, K)
    # x = (440 - 320) * 0.5 / 600 = 0.1 ; y = (140 - 240) * 0.5 / 500 = -0.1
    assert pose.position == pytest.approx((0.1, -0.1, 0.5))
    assert pose.opening_m == pytest.approx(60 * 0.5 / 600)
    assert pose.jaw_m == pytest.approx(20 * 0.5 / 600)
    assert pose.yaw == pytest.approx(-math.radians(30))
    assert pose.quaternion == pytest.approx((0, 0, math.sin(-math.radians(15)), math.cos(math.radians(15))))
    assert grasp_in_camera(g, np.zeros((480, 640)), K) is None
    assert grasp_in_camera(g, 1.0, K).position == pytest.approx((0.2, -0.2, 1.0))


def test_yaw_turns_the_opening_axis_as_seen_in_the_image():
    # The grasp's opening axis in the image, back-projected on a fronto-parallel plane, must be
    # the optical-frame +x axis rotated by the quaternion.
    g = Grasp(300, 200, math.radians(40), 50, 10)
    pose = grasp_in_camera(g, 1.0, Intrinsics(500, 500, 320, 240))
    c = g.corners()
    axis_px = c[1] - c[0]  # (dx, dy) in the image, y down = optical +y
    expected = np.array([axis_px[0], axis_px[1], 0.0]) / np.linalg.norm(axis_px)
    got = rotate(pose.quaternion, [1.0, 0.0, 0.0])
    assert np.allclose(got, expected, atol=1e-9) or np.allclose(got, -expected, atol=1e-9)


def test_camera_pose_to_base_hand_computed():
    # Camera 1 m above the base origin looking straight down: optical z = base -z,
    # optical x = base x, optical y = base -y (a rotation of pi about x).
    t = np.eye(4)
    t[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
    t[:3, 3] = [0.2, 0.0, 1.0]
    position, quaternion = camera_pose_to_base((0.1, -0.1, 0.5), quaternion_from_yaw(0.3), t)
    assert position == pytest.approx((0.3, 0.1, 0.5))
    # The gripper's closing direction (its x axis) in the base: x turned by -0.3 about base z
    # (looking down flips the sense of rotation).
    assert rotate(quaternion, [1, 0, 0]) == pytest.approx([math.cos(0.3), -math.sin(0.3), 0], abs=1e-9)
    assert rotate(quaternion, [0, 0, 1]) == pytest.approx([0, 0, -1], abs=1e-9)  # approach: down


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
       st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_camera_pose_to_base_composes_rotations(a, b, p):
    t = np.eye(4)
    t[:3, :3] = _rotation_z(a)
    t[:3, 3] = [1, 2, 3]
    pos, q = camera_pose_to_base(p, quaternion_from_yaw(b), t)
    assert np.allclose(pos, _rotation_z(a) @ p + [1, 2, 3])
    assert np.allclose(rotate(q, [1, 0, 0]), _rotation_z(a + b) @ [1, 0, 0], atol=1e-9)
    assert q[3] >= 0 and math.isclose(np.linalg.norm(q), 1.0)


def test_quaternion_from_matrix_all_branches():
    for axis in np.eye(3):
        for theta in (0.1, 2.0, math.pi - 1e-3, math.pi):
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            r = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k
            q = quaternion_from_matrix(r)
            for v in np.eye(3):
                assert rotate(q, v) == pytest.approx(r @ v, abs=1e-9)


def test_rigid_transform_is_validated():
    good = np.eye(4)
    with pytest.raises(ValueError, match="4 x 4"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 1), np.eye(3))
    bad = good.copy(); bad[3] = [0, 0, 1, 1]
    with pytest.raises(ValueError, match="last row"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 1), bad)
    bad = good.copy(); bad[0, 0] = 2
    with pytest.raises(ValueError, match="orthonormal"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 1), bad)
    bad = good.copy(); bad[2, 2] = -1
    with pytest.raises(ValueError, match="reflection"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 1), bad)
    bad = good.copy(); bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 1), bad)
    with pytest.raises(ValueError, match="zero length"):
        camera_pose_to_base((0, 0, 1), (0, 0, 0, 0), good)
    with pytest.raises(ValueError, match="position"):
        camera_pose_to_base((0, 0), (0, 0, 0, 1), good)


# ----------------------------------------------------------------- the grasp on a tilted table
def _pixel(k, point):
    x, y, z = point
    return np.array([k.fx * x / z + k.cx, k.fy * y / z + k.cy])


def _image_grasp(k, end0, end1, jaw_px):
    """The image grasp whose opening line runs between the projections of two 3-D points."""
    a, b = _pixel(k, end0), _pixel(k, end1)
    dx, dy = b - a
    centre = (a + b) / 2
    return Grasp(float(centre[0]), float(centre[1]), math.atan2(-dy, dx), float(np.hypot(dx, dy)), jaw_px)


def _on_plane(k, pixel, normal, offset):
    ray = np.array([(pixel[0] - k.cx) / k.fx, (pixel[1] - k.cy) / k.fy, 1.0])
    return ray * offset / (normal @ ray)


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 55.0])
@pytest.mark.parametrize("direction_deg", [0.0, 50.0, 90.0])
def test_grasp_on_table_measures_the_opening_on_the_tilted_table(tilt_deg, direction_deg):
    # A table tilted about the camera's x axis (as a camera looking obliquely down sees it) and an
    # opening of 8 cm on it in some direction: the pose's x axis is that direction, its z axis goes
    # down onto the table, and the opening is the 8 cm, where length * z / fx shrinks with the tilt.
    k = Intrinsics(600.0, 600.0, 320.0, 240.0)
    t = math.radians(tilt_deg)
    normal = np.array([0.0, -math.sin(t), -math.cos(t)])  # pointing at the camera
    centre = np.array([0.03, 0.02, 0.7])
    offset = float(normal @ centre)
    # Two unit directions in the table's plane, then one of them turned by direction_deg.
    first = np.cross(normal, [0.0, 1.0, 0.0])
    first /= np.linalg.norm(first)
    second = np.cross(normal, first)
    d = math.radians(direction_deg)
    direction = math.cos(d) * first + math.sin(d) * second
    grasp = _image_grasp(k, centre - 0.04 * direction, centre + 0.04 * direction, 20.0)
    position = _on_plane(k, (grasp.x, grasp.y), normal, offset)  # the image centre's point on the table

    table = grasp_on_table(grasp, position, k, normal)
    assert table.opening_m == pytest.approx(0.08, rel=1e-9)
    assert table_opening(grasp, position, k, normal) == pytest.approx(table.opening_m, rel=1e-12)
    assert table.tilt_deg == pytest.approx(tilt_deg, abs=1e-9)
    assert table.normal == pytest.approx(tuple(normal), abs=1e-12)
    # x runs from the grasp's first end to its second (its angle may have wrapped by a half turn).
    half = 0.5 * grasp.length * np.array([math.cos(grasp.angle), -math.sin(grasp.angle)])
    first_end, second_end = (_on_plane(k, np.array([grasp.x, grasp.y]) + sign * half, normal, offset)
                             for sign in (-1, 1))
    x_axis, z_axis = rotate(table.quaternion, [1, 0, 0]), rotate(table.quaternion, [0, 0, 1])
    assert x_axis == pytest.approx((second_end - first_end) / 0.08, abs=1e-9)
    assert abs(x_axis @ direction) == pytest.approx(1.0, abs=1e-9)
    assert z_axis == pytest.approx(-normal, abs=1e-9)
    pinhole = grasp_in_camera(grasp, float(position[2]), k)
    if tilt_deg == 0:  # a camera looking straight down: the same pose as about the optical axis
        assert table.quaternion == pytest.approx(pinhole.quaternion, abs=1e-9)
        assert table.jaw_m == pytest.approx(pinhole.jaw_m, rel=1e-9)
    elif direction_deg == 90:  # along the tilt: foreshortened in the image, by about cos(tilt)
        assert pinhole.opening_m == pytest.approx(0.08 * math.cos(t), rel=0.05)
        assert table.jaw_m == pytest.approx(pinhole.jaw_m, rel=0.01)  # the jaw runs across the tilt
    elif direction_deg == 0:  # the jaw along the tilt, measured along the pose's y axis
        assert table.jaw_m == pytest.approx(pinhole.jaw_m / math.cos(t), rel=0.05)
    # The normal may be given either way round.
    assert grasp_on_table(grasp, position, k, -normal) == table


def test_grasp_on_table_none_where_a_ray_misses_the_plane():
    # A floor seen edge-on (normal across the optical axis): a grasp reaching above its horizon.
    k = Intrinsics(600.0, 600.0, 320.0, 240.0)
    normal = np.array([0.0, -1.0, 0.0])
    position = np.array([0.0, 0.01, 1.0])  # 1 cm below the camera's height, at 1 m
    grasp = Grasp(320.0, 246.0, math.radians(90), 40.0, 10.0)  # from row 226 to 266: 226 is above the horizon
    assert grasp_on_table(grasp, position, k, normal) is None
    assert grasp_on_table(replace(grasp, angle=0.0), position, k, normal) is not None  # along the horizon
    with pytest.raises(ValueError, match="zero length"):
        grasp_on_table(grasp, position, k, [0.0, 0.0, 0.0])
