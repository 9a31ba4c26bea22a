import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from grasp.constants import WIDTH_SCALE
from grasp.maps import GraspMaps, decode, draw_targets, smooth
from grasp.metric import angle_difference
from grasp.rectangle import Grasp


def test_targets_middle_third_values():
    g = Grasp(100, 80, 0.0, 60, 20)
    maps = draw_targets([g], (224, 224))
    # Middle third along x: |dx| <= 10, full jaw along y: |dy| <= 10 -> 21 x 21 pixel centres.
    assert maps.q.sum() == 21 * 21
    rows, cols = np.nonzero(maps.q)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (70, 90, 90, 110)
    assert np.all(maps.cos2[maps.q > 0] == 1.0) and np.all(maps.sin2[maps.q > 0] == 0.0)
    assert maps.width[80, 100] == pytest.approx(60 / WIDTH_SCALE)
    assert maps.q[80, 111] == 0 and maps.width[80, 111] == 0
    assert maps.q.dtype == np.float32 and maps.shape == (224, 224)


def test_gaussian_q_target_profile_on_the_same_pixels():
    g = Grasp(100, 80, 0.0, 60, 20)
    flat, bump = draw_targets([g], (224, 224)), draw_targets([g], (224, 224), q_target="gaussian")
    assert np.array_equal(flat.q > 0, bump.q > 0)
    assert bump.q[80, 100] == pytest.approx(1.0)
    # One sigma at the middle third's ends (10 px along the opening) and at the jaws' edges.
    assert bump.q[80, 110] == pytest.approx(math.exp(-0.5), abs=1e-6)
    assert bump.q[70, 100] == pytest.approx(math.exp(-0.5), abs=1e-6)
    assert bump.q[70, 110] == pytest.approx(math.exp(-1.0), abs=1e-6)
    for name in ("cos2", "sin2", "width"):
        assert np.array_equal(getattr(flat, name), getattr(bump, name))


def test_gaussian_q_target_overlap_keeps_the_nearer_centre():
    across = Grasp(100, 80, 0.0, 60, 20)
    tilted = Grasp(104, 80, math.radians(90), 60, 20)  # later, its centre 4 px to the right
    maps = draw_targets([across, tilted], (224, 224), q_target="gaussian")
    assert maps.cos2[80, 99] == pytest.approx(1.0)      # nearer the first centre: the first's angle
    assert maps.cos2[80, 105] == pytest.approx(-1.0)    # nearer the second's
    assert maps.q[80, 99] == pytest.approx(draw_targets([across], (224, 224), "gaussian").q[80, 99])
    with pytest.raises(ValueError, match="q_target"):
        draw_targets([across], (224, 224), q_target="cone")


def test_targets_angle_encoding_and_clipping():
    g = Grasp(50, 50, math.radians(60), 400, 30)  # opening beyond WIDTH_SCALE: clipped to 1
    maps = draw_targets([g], (100, 100))
    assert maps.width.max() == 1.0
    assert maps.cos2[50, 50] == pytest.approx(math.cos(math.radians(120)), abs=1e-6)
    assert maps.sin2[50, 50] == pytest.approx(math.sin(math.radians(120)), abs=1e-6)


def test_targets_skip_nan_and_outside_and_keep_tiny():
    nan = Grasp.from_corners(np.full((4, 2), np.nan))
    outside = Grasp(-100, -100, 0, 20, 20)
    tiny = Grasp(10.2, 20.4, 0.3, 0.5, 0.5)
    maps = draw_targets([nan, outside, tiny], (40, 40))
    assert maps.q.sum() == 1 and maps.q[20, 10] == 1


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="shape"):
        draw_targets([], (0, 10))
    with pytest.raises(ValueError, match="2-D"):
        GraspMaps(np.zeros((1, 4, 4)), np.zeros((4, 4)), np.zeros((4, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="expected"):
        GraspMaps(np.zeros((4, 4)), np.zeros((4, 5)), np.zeros((4, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="4 x H x W"):
        GraspMaps.from_array(np.zeros((3, 4, 4)))
    maps = draw_targets([], (8, 8))
    with pytest.raises(ValueError, match="top_k"):
        decode(maps, top_k=0)
    with pytest.raises(ValueError, match="threshold"):
        decode(maps, threshold=1.5)
    with pytest.raises(ValueError, match="GraspMaps"):
        decode(np.zeros((4, 8, 8)))


def test_array_round_trip():
    arr = np.random.default_rng(0).random((1, 4, 16, 32)).astype(np.float32)
    maps = GraspMaps.from_array(arr)
    np.testing.assert_array_equal(maps.to_array(), arr[0])
    parts = GraspMaps.from_array([arr[:, i:i + 1] for i in range(4)])
    np.testing.assert_array_equal(parts.width, arr[0, 3])


def test_decode_empty_when_below_threshold():
    assert decode(draw_targets([], (64, 64))) == []
    maps = GraspMaps.from_array(np.full((4, 32, 32), 0.1, np.float32))
    assert decode(maps, threshold=0.2) == []


def test_smooth_angle_does_not_break_at_half_pi():
    # Angles either side of +-pi/2 (the same direction): blurring cos/sin keeps them there.
    left = Grasp(30, 32, math.pi / 2 - 0.05, 60, 40)
    right = Grasp(36, 32, -math.pi / 2 + 0.05, 60, 40)
    _, angle, _ = smooth(draw_targets([left, right], (64, 64)))
    assert angle_difference(float(angle[32, 33]), math.pi / 2) < 0.06


def test_decode_top_k_distance_and_order():
    gs = [Grasp(40, 40, 0.2, 30, 20), Grasp(150, 60, -0.5, 45, 15), Grasp(100, 170, 1.0, 60, 30)]
    drawn = draw_targets(gs, (224, 224))
    q = np.zeros((224, 224), np.float32)
    for g, height in zip(gs, (0.5, 0.9, 0.7)):  # distinct peak heights
        q[draw_targets([g], (224, 224)).q > 0] = height
    maps = GraspMaps(q, drawn.cos2, drawn.sin2, drawn.width)
    found = decode(maps, top_k=5)
    assert [round(f.x) for f in found] == [150, 100, 40]
    assert [f.quality for f in found] == sorted((f.quality for f in found), reverse=True)
    for f, g in zip(found, (gs[1], gs[2], gs[0])):
        assert angle_difference(f, g) < math.radians(1) and f.length == pytest.approx(g.length, abs=0.5)
        assert f.width == pytest.approx(f.length / 2)
    assert len(decode(maps, top_k=2)) == 2


def test_decode_min_distance_suppresses_close_peaks():
    q = np.zeros((64, 64), np.float32)
    q[20, 20], q[20, 30] = 1.0, 0.9  # 10 px apart
    maps = GraspMaps(q * 20, np.ones_like(q), np.zeros_like(q), np.full_like(q, 0.2))
    assert len(decode(maps, top_k=5, min_distance=20, threshold=0.01)) == 1
    two = decode(maps, top_k=5, min_distance=5, threshold=0.01)
    assert [(g.x, g.y) for g in two] == [(20, 20), (30, 20)]


@settings(max_examples=60, deadline=None)
@given(st.floats(60, 164), st.floats(60, 164), st.floats(-math.pi / 2, math.pi / 2),
       st.floats(30, 140), st.floats(10, 50))
def test_decoding_drawn_targets_recovers_the_grasp(x, y, angle, length, width):
    g = Grasp(x, y, angle, length, width)
    found = decode(draw_targets([g], (224, 224)))
    assert len(found) == 1
    f = found[0]
    assert math.hypot(f.x - x, f.y - y) <= 1.0
    assert angle_difference(f, g) <= math.radians(1.0)
    assert f.length == pytest.approx(length, abs=0.5)
    assert f.quality > 0.5


@settings(max_examples=40, deadline=None)
@given(st.floats(60, 164), st.floats(60, 164), st.floats(-math.pi / 2, math.pi / 2),
       st.floats(12, 30), st.floats(4, 10))
def test_decoding_thin_targets_stays_close(x, y, angle, length, width):
    # A middle third a few pixels thick rasterises unevenly; its centre is still found within 2 px.
    g = Grasp(x, y, angle, length, width)
    found = decode(draw_targets([g], (224, 224)))
    assert len(found) == 1
    assert math.hypot(found[0].x - x, found[0].y - y) <= 2.0
    assert angle_difference(found[0], g) <= math.radians(1.0)


def test_decode_constant_map_picks_the_middle():
    maps = GraspMaps.from_array(np.full((4, 48, 64), 0.5, np.float32))
    (g,) = decode(maps, top_k=3)
    assert (g.x, g.y) == pytest.approx((31.5, 23.5))


def test_decoded_points_stay_on_their_summit():
    # Smooth random hills, some overlapping: each decoded grasp sits where Q is within
    # PEAK_TOLERANCE of the highest Q near it, never in a valley between hills.
    import cv2
    from grasp.maps import PEAK_TOLERANCE, smooth
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = np.zeros((160, 160), np.float32)
        for _ in range(6):
            r, c = rng.integers(10, 150, 2)
            q[r, c] = rng.uniform(50, 150)
        q = cv2.GaussianBlur(q, (0, 0), 6)
        maps = GraspMaps(np.clip(q, 0, 1), np.ones_like(q), np.zeros_like(q), np.full_like(q, 0.2))
        smoothed = smooth(maps).q
        for g in decode(maps, top_k=6, min_distance=10, threshold=0.05):
            r, c = int(round(g.y)), int(round(g.x))
            nearby = smoothed[max(r - 10, 0):r + 11, max(c - 10, 0):c + 11].max()
            assert g.quality >= nearby - PEAK_TOLERANCE - 1e-6
            assert g.quality == pytest.approx(smoothed[r, c])


@pytest.mark.parametrize("shape", [(224, 224), (160, 96), (9, 7)])
def test_decode_reads_the_smoothed_maps_at_its_peaks(shape):
    # decode smooths only Q whole and the other maps around each peak: the numbers must be smooth()'s,
    # at the border (where the blur reflects) as well as inside.
    rng = np.random.default_rng(shape[0])
    arrays = rng.uniform(-1, 1, (4, *shape)).astype(np.float32)
    arrays[0] = 0.0
    arrays[0, rng.integers(0, shape[0], 12), rng.integers(0, shape[1], 12)] = 20.0  # separate summits
    maps = GraspMaps.from_array(arrays)
    q, angle, length = smooth(maps)
    grasps = decode(maps, top_k=20, min_distance=2, threshold=0.05)
    assert len(grasps) >= 2
    on_border = False
    for g in grasps:
        r, c = int(round(g.y)), int(round(g.x))
        on_border |= min(r, c, shape[0] - 1 - r, shape[1] - 1 - c) < 8
        assert g.quality == q[r, c]
        assert g.angle == pytest.approx(float(angle[r, c]), abs=1e-6)
        assert g.length == pytest.approx(max(float(length[r, c]), 0.0), abs=1e-4)
    assert on_border
