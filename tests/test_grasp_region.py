"""grasp.region on made-up depth: the box around what stands on a (flat or tilted) table, fixtures
running off the frame left out, speckle and holes ignored."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from grasp.region import REGION_MARGIN, REGION_MIN_HEIGHT, REGION_MIN_SIDE, object_region
from tests.test_grasp_checks import SHAPE, add_box, table_depth


def contains(region, x0, y0, x1, y1) -> bool:
    x, y, w, h = region
    return x <= x0 and y <= y0 and x1 <= x + w and y1 <= y + h


def inside_frame(region) -> bool:
    x, y, w, h = region
    return x >= 0 and y >= 0 and x + w <= SHAPE[1] and y + h <= SHAPE[0]


@pytest.mark.parametrize("tilt", [0.0, 25.0])
def test_the_box_is_the_objects_square_with_its_margin(tilt):
    depth = table_depth(tilt)
    add_box(depth, 260, 200, 340, 240, 0.04)   # 80 x 40 px
    add_box(depth, 300, 260, 330, 290, 0.02)   # 30 x 30 px, below it
    region = object_region(depth)
    assert region is not None and contains(region, 260, 200, 340, 290) and inside_frame(region)
    x, y, w, h = region
    assert w == h == round(90 * (1 + REGION_MARGIN))   # the larger extent (rows 200-290), grown
    assert abs((x + w / 2) - 300) <= 1 and abs((y + h / 2) - 245) <= 1   # centred on the objects


def test_fixtures_running_off_the_frame_are_left_out():
    depth = table_depth()
    add_box(depth, 0, 100, 60, 400, 0.3)        # a shelf at the left border
    add_box(depth, 200, 440, 500, 480, 0.2)     # the robot's base at the bottom
    add_box(depth, 400, 150, 450, 190, 0.05)
    region = object_region(depth)
    assert contains(region, 400, 150, 450, 190)
    assert not contains(region, 59, 150, 60, 151) and region[1] + region[3] < 440


def test_speckle_holes_and_the_tables_noise_do_not_count():
    rng = np.random.default_rng(3)
    depth = table_depth() + rng.normal(0, 0.0015, SHAPE).astype(np.float32)
    for row, col in rng.integers(20, 460, size=(40, 2)):   # lone 2 x 2 spikes 5 cm high
        depth[row:row + 2, col:col + 2] -= 0.05
    depth[rng.random(SHAPE) < 0.05] = 0.0                  # 5 % holes, on the object too
    add_box(depth, 100, 100, 130, 120, 0.03)
    depth[105:110, 105:125] = np.nan
    region = object_region(depth)
    assert contains(region, 100, 100, 130, 120)
    assert region[2] == region[3] == REGION_MIN_SIDE       # only the small object: the smallest box


def test_a_low_object_near_the_border_gives_a_box_inside_the_frame():
    depth = table_depth()
    add_box(depth, 600, 420, 630, 470, REGION_MIN_HEIGHT * 2)
    region = object_region(depth)
    assert contains(region, 600, 420, 630, 470) and inside_frame(region)
    assert region[0] + region[2] == SHAPE[1] and region[1] + region[3] == SHAPE[0]


def test_an_object_lower_than_the_minimum_height_is_not_found():
    depth = table_depth()
    add_box(depth, 300, 200, 340, 240, REGION_MIN_HEIGHT / 2)
    assert object_region(depth) is None


@pytest.mark.parametrize("case", ["flat", "only a fixture", "no valid depth"])
def test_none_where_there_is_nothing_to_crop_to(case):
    depth = table_depth()
    if case == "only a fixture":
        add_box(depth, 0, 0, 100, 480, 0.2)
    if case == "no valid depth":
        depth[:] = 0.0
    assert object_region(depth) is None


def test_the_box_covers_everything_when_the_objects_span_the_frame():
    depth = table_depth()
    add_box(depth, 20, 200, 60, 240, 0.05)
    add_box(depth, 580, 200, 620, 240, 0.05)
    assert object_region(depth) == (0, 0, SHAPE[1], SHAPE[0])


def test_a_depth_that_is_not_an_image_is_refused():
    with pytest.raises(ValueError, match="2-D"):
        object_region(np.zeros((4, 4, 3), np.float32))


def test_a_large_frame_gives_the_same_box_scaled_and_little_memory():
    import tracemalloc

    import cv2

    depth = table_depth(10.0)
    add_box(depth, 260, 200, 340, 240, 0.04)
    small = object_region(depth)
    large_depth = cv2.resize(depth, (SHAPE[1] * 4, SHAPE[0] * 4), interpolation=cv2.INTER_NEAREST)
    tracemalloc.start()
    large = object_region(large_depth)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert np.allclose(large, np.array(small) * 4, atol=6), (large, small)
    assert peak < 20e6, peak   # a VGA-sized working copy, not 16 x the frame (the frame alone is 19.7 MB)


def test_with_the_focal_length_the_smallest_box_is_a_side_in_metres_at_any_resolution():
    depth = table_depth()
    add_box(depth, 310, 230, 330, 250, 0.04)   # 20 x 20 px, its top at 0.76 m
    assert object_region(depth)[2] == REGION_MIN_SIDE
    x, y, w, h = object_region(depth, fx=600.0, min_side_m=0.32)
    assert w == h == round(0.32 * 600 / 0.76) and contains((x, y, w, h), 310, 230, 330, 250)
    twice = cv2.resize(depth, (1280, 960), interpolation=cv2.INTER_NEAREST)  # a camera of twice the resolution
    assert object_region(twice)[2] == REGION_MIN_SIDE   # in pixels: half the table it was
    assert object_region(twice, fx=1200.0, min_side_m=0.32)[2] == round(0.32 * 1200 / 0.76)
