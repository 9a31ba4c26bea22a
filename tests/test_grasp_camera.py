import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from grasp.camera import (Intrinsics, camera_pose_to_base, grasp_in_camera, quaternion_from_matrix,
                          quaternion_from_yaw, robust_depth)
from grasp.rectangle import Grasp

K = Intrinsics(fx=600.0, fy=500.0, cx=320.0, cy=240.0)


def _rotation_z(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rotate(q, v):
    """Rotate vector v by unit quaternion q (x, y, z, w) via its matrix."""
    x, y, z, w = q
    m = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return m @ np.asarray(v)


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
    got = _rotate(pose.quaternion, [1.0, 0.0, 0.0])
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
    assert _rotate(quaternion, [1, 0, 0]) == pytest.approx([math.cos(0.3), -math.sin(0.3), 0], abs=1e-9)
    assert _rotate(quaternion, [0, 0, 1]) == pytest.approx([0, 0, -1], abs=1e-9)  # approach: down


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
       st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_camera_pose_to_base_composes_rotations(a, b, p):
    t = np.eye(4)
    t[:3, :3] = _rotation_z(a)
    t[:3, 3] = [1, 2, 3]
    pos, q = camera_pose_to_base(p, quaternion_from_yaw(b), t)
    assert np.allclose(pos, _rotation_z(a) @ p + [1, 2, 3])
    assert np.allclose(_rotate(q, [1, 0, 0]), _rotation_z(a + b) @ [1, 0, 0], atol=1e-9)
    assert q[3] >= 0 and math.isclose(np.linalg.norm(q), 1.0)


def test_quaternion_from_matrix_all_branches():
    for axis in np.eye(3):
        for theta in (0.1, 2.0, math.pi - 1e-3, math.pi):
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            r = np.eye(3) + math.sin(theta) * k + (1 - math.cos(theta)) * k @ k
            q = quaternion_from_matrix(r)
            for v in np.eye(3):
                assert _rotate(q, v) == pytest.approx(r @ v, abs=1e-9)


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
