import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from grasp.rectangle import Grasp, wrap_angle

coords = st.floats(-500, 500, allow_nan=False)
angles = st.floats(-10, 10, allow_nan=False)
sizes = st.floats(1, 200, allow_nan=False)


def test_wrap_angle_range_and_values():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(math.pi) == pytest.approx(0.0, abs=1e-12)
    assert wrap_angle(3 * math.pi / 4) == pytest.approx(-math.pi / 4)
    arr = wrap_angle(np.linspace(-20, 20, 1001))
    assert arr.min() >= -math.pi / 2 and arr.max() < math.pi / 2
    assert math.isnan(wrap_angle(math.nan))


def test_corners_follow_spec_convention():
    # angle 0: opening along +x; corner0 -> corner1 is the opening axis.
    c = Grasp(10, 20, 0.0, 8, 4).corners()
    np.testing.assert_allclose(c[1] - c[0], [8, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(c[2] - c[1]), 4)
    np.testing.assert_allclose(c.mean(axis=0), [10, 20])
    # angle +pi/4 is counter-clockwise as seen: the opening axis goes right and UP (y decreasing).
    c = Grasp(0, 0, math.pi / 4, math.sqrt(2), 1).corners()
    np.testing.assert_allclose(c[1] - c[0], [1, -1], atol=1e-12)


def test_from_corners_cornell_rectangle():
    # First rectangle of the Cornell sample pcd0100cpos.txt
    pts = [[253, 319.7], [309, 324], [307, 350], [251, 345.7]]
    g = Grasp.from_corners(pts)
    assert g.x == pytest.approx(280.0) and g.y == pytest.approx(334.85)
    assert g.length == pytest.approx(math.hypot(56, 4.3))
    assert g.width == pytest.approx(math.hypot(2, 26), rel=1e-3)
    assert g.angle == pytest.approx(math.atan2(-4.3, 56))


def test_nan_corners_give_invalid_grasp():
    g = Grasp.from_corners([[math.nan, math.nan], [256, 313], [277, 313], [math.nan, math.nan]])
    assert not g.is_valid and g.has_nan
    assert Grasp(1, 2, 0.1, 3, 4).is_valid


def test_bad_values_raise():
    with pytest.raises(ValueError, match="length and width"):
        Grasp(0, 0, 0, -1, 2)
    with pytest.raises(ValueError, match="must be a number"):
        Grasp("a", 0, 0, 1, 2)
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        Grasp.from_corners([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        Grasp(0, 0, 0, 1, 1).transformed(np.eye(3))
    with pytest.raises(ValueError, match="> 0"):
        Grasp(0, 0, 0, 1, 1).scaled(0)


@settings(max_examples=80, deadline=None)
@given(coords, coords, angles, sizes, sizes)
def test_corners_round_trip(x, y, a, length, width):
    g = Grasp(x, y, a, length, width)
    assert -math.pi / 2 <= g.angle < math.pi / 2
    back = Grasp.from_corners(g.corners())
    assert back.x == pytest.approx(x, abs=1e-9) and back.y == pytest.approx(y, abs=1e-9)
    assert back.length == pytest.approx(length) and back.width == pytest.approx(width)
    assert abs(wrap_angle(back.angle - g.angle)) < 1e-9


@settings(max_examples=60, deadline=None)
@given(coords, coords, angles, sizes, sizes)
def test_turned_by_pi_has_same_corner_set(x, y, a, length, width):
    c1 = Grasp(x, y, a, length, width).corners()
    c2 = Grasp(x, y, a + math.pi, length, width).corners()
    key = lambda c: sorted(map(tuple, np.round(c, 6)))
    assert key(c1) == key(c2)


def test_transformed_horizontal_flip_mirrors_angle():
    w = 100
    flip = np.array([[-1.0, 0.0, w - 1], [0.0, 1.0, 0.0]])
    g = Grasp(30, 40, 0.4, 20, 10, quality=0.7).transformed(flip)
    assert g.x == pytest.approx(69) and g.y == pytest.approx(40)
    assert g.angle == pytest.approx(-0.4)
    assert (g.length, g.width, g.quality) == pytest.approx((20, 10, 0.7))


def test_transformed_rotation_matches_cv2_convention():
    import cv2
    # cv2 angle is counter-clockwise as seen (y down), like our grasp angle.
    m = cv2.getRotationMatrix2D((50.0, 50.0), 30.0, 2.0)
    g = Grasp(50, 50, 0.1, 10, 4).transformed(m)
    assert (g.x, g.y) == pytest.approx((50, 50))
    assert g.angle == pytest.approx(0.1 + math.radians(30))
    assert (g.length, g.width) == pytest.approx((20, 8))


def test_scaled_and_translated():
    g = Grasp(10, 20, 0.5, 30, 6, 0.9)
    s = g.scaled(0.5)
    assert (s.x, s.y, s.angle, s.length, s.width, s.quality) == pytest.approx((5, 10, 0.5, 15, 3, 0.9))
    assert g.translated(1, -2).centre == (11, 18)
    assert g.to_dict()["length"] == 30
