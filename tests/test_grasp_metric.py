import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from grasp.metric import angle_difference, grasp_success, intersection_area, iou, is_match
from grasp.rectangle import Grasp

grasps = st.builds(Grasp, st.floats(0, 200), st.floats(0, 200), st.floats(-4, 4),
                   st.floats(2, 120), st.floats(2, 120))


def test_hand_computed_axis_aligned():
    a = Grasp(0, 0, 0, 10, 10)
    b = Grasp(5, 0, 0, 10, 10)  # half overlap: 50 / (100 + 100 - 50)
    assert iou(a, b) == pytest.approx(1 / 3)
    c = Grasp(5, 5, 0, 10, 10)  # quarter overlap: 25 / 175
    assert iou(a, c) == pytest.approx(25 / 175)
    assert iou(a, Grasp(20, 0, 0, 10, 10)) == 0.0
    inner = Grasp(0, 0, 0, 5, 4)  # contained: 20 / 100
    assert iou(a, inner) == pytest.approx(0.2)
    assert iou(a, Grasp(10, 0, 0, 10, 10)) == pytest.approx(0.0, abs=1e-12)  # edge contact


def test_hand_computed_rotated():
    # A square and itself turned by 45 degrees: the intersection is a regular octagon.
    s = 10.0
    a = Grasp(0, 0, 0, s, s)
    b = Grasp(0, 0, math.pi / 4, s, s)
    octagon = 2 * (1 + math.sqrt(2)) * (s * (math.sqrt(2) - 1)) ** 2  # regular, side s(sqrt2 - 1)
    assert intersection_area(a, b) == pytest.approx(octagon)
    assert iou(a, b) == pytest.approx(octagon / (2 * s * s - octagon))
    # Thin cross: 90 degrees apart, overlap of 2 x 2 out of 20 + 20.
    assert iou(Grasp(0, 0, 0, 10, 2), Grasp(0, 0, math.pi / 2, 10, 2)) == pytest.approx(4 / 36)


def test_angle_difference():
    assert angle_difference(0.0, math.pi) == pytest.approx(0.0, abs=1e-12)
    assert angle_difference(math.radians(80), math.radians(-80)) == pytest.approx(math.radians(20))
    assert angle_difference(0.1, 0.3) == pytest.approx(0.2)
    assert angle_difference(0.0, math.pi / 2) == pytest.approx(math.pi / 2)
    assert angle_difference(Grasp(0, 0, 0.2, 1, 1), Grasp(0, 0, -0.2, 1, 1)) == pytest.approx(0.4)


def test_is_match_thresholds():
    gt = Grasp(50, 50, 0.0, 40, 20)
    assert is_match(Grasp(52, 50, math.radians(29), 40, 20), gt)
    assert not is_match(Grasp(50, 50, math.radians(31), 40, 20), gt)  # angle too far
    assert not is_match(Grasp(85, 50, 0.0, 40, 20), gt)  # iou 5/75 too small
    # IoU just either side of 0.25: shift d along x gives (40-d)/(40+d); 0.25 at d = 24.
    assert is_match(Grasp(50 + 23.9, 50, 0, 40, 20), gt)
    assert not is_match(Grasp(50 + 24.1, 50, 0, 40, 20), gt)


def test_grasp_success_skips_nan_and_none():
    nan_gt = Grasp.from_corners(np.full((4, 2), np.nan))
    good = Grasp(10, 10, 0.0, 20, 10)
    pred = Grasp(10, 10, 0.05, 20, 10)
    assert grasp_success(pred, [nan_gt, good])
    assert not grasp_success(pred, [nan_gt])
    assert not grasp_success(pred, [])
    assert not grasp_success(None, [good])
    assert iou(nan_gt, good) == 0.0


@settings(max_examples=100, deadline=None)
@given(grasps)
def test_iou_with_itself_is_one(g):
    assert iou(g, g) == pytest.approx(1.0, abs=1e-6)
    turned = Grasp(g.x, g.y, g.angle + math.pi, g.length, g.width)
    assert iou(g, turned) == pytest.approx(1.0, abs=1e-6)
    assert angle_difference(g, turned) == pytest.approx(0.0, abs=1e-9)
    assert grasp_success(turned, [g])


@settings(max_examples=100, deadline=None)
@given(grasps, grasps)
def test_iou_symmetric_and_bounded(a, b):
    ab, ba = iou(a, b), iou(b, a)
    assert ab == pytest.approx(ba, abs=1e-9)
    assert 0.0 <= ab <= 1.0


def test_intersection_area_agrees_with_opencv_on_random_pairs():
    # Independent check against OpenCV (float32, so a loose tolerance), on generic seeded pairs
    # (OpenCV misbehaves on identical / edge-sharing polygons, which the property tests cover).
    rng = np.random.default_rng(0)
    overlapping = 0
    for _ in range(200):
        a, b = (Grasp(*rng.uniform(40, 60, 2), rng.uniform(-2, 2), *rng.uniform(5, 40, 2)) for _ in range(2))
        area, _ = cv2.intersectConvexConvex(a.corners().astype(np.float32), b.corners().astype(np.float32))
        assert intersection_area(a, b) == pytest.approx(max(area, 0.0), rel=1e-3, abs=1e-2)
        overlapping += area > 1
    assert overlapping > 100
