"""grasp.checks on made-up depth: a table (flat or tilted) with boxes, holes, the gripper model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from grasp.camera import Intrinsics
from grasp.checks import (GRIPPER_LIMITS, Gripper, check_grasp, elevation_for, finger_footprints, fit_support,
                          opening_metres, rank_grasps)
from grasp.rectangle import Grasp
from tests.support.geometry import TiltedTable

K = Intrinsics(600.0, 600.0, 320.0, 240.0)
SHAPE = (480, 640)
GRIPPER = Gripper()


def table_depth(tilt_deg: float = 0.0, distance: float = 0.8) -> np.ndarray:
    """z-depth of a plane ``distance`` from the camera, its normal tilted by ``tilt_deg`` about the x axis."""
    tilt = math.radians(tilt_deg)
    normal = np.array([0.0, math.sin(tilt), math.cos(tilt)])
    rows, cols = np.mgrid[:SHAPE[0], :SHAPE[1]]
    rays = np.stack([(cols - K.cx) / K.fx, (rows - K.cy) / K.fy, np.ones(SHAPE)], axis=-1)
    return (distance / (rays @ normal)).astype(np.float32)


def add_box(depth: np.ndarray, x0: int, y0: int, x1: int, y1: int, height: float) -> None:
    """A box whose top stands ``height`` above the table along the optical axis."""
    depth[y0:y1, x0:x1] -= height


def grasp_px(x, y, angle_deg, opening_m, depth_m) -> Grasp:
    """A grasp whose opening is ``opening_m`` at ``depth_m`` (pixels through K)."""
    length = opening_m * K.fx / depth_m
    return Grasp(x, y, math.radians(angle_deg), length, length / 2, quality=0.9)


# ----------------------------------------------------------------- the gripper
def test_gripper_defaults_are_a_2f85_class_gripper():
    assert (GRIPPER.max_opening, GRIPPER.finger_width, GRIPPER.finger_thickness, GRIPPER.finger_depth) == \
        (0.085, 0.022, 0.01, 0.02)


@pytest.mark.parametrize("name", list(GRIPPER_LIMITS))
@pytest.mark.parametrize("value", [0.0, -0.01, math.nan, math.inf, 5.0, "wide", None])
def test_gripper_refuses_bad_dimensions_by_name(name, value):
    with pytest.raises(ValueError, match=f"gripper {name} must be"):
        Gripper(**{name: value})


def test_gripper_accepts_its_upper_bound():
    assert Gripper(max_opening=GRIPPER_LIMITS["max_opening"][1]).max_opening == 0.5


# ----------------------------------------------------------------- the support plane
@pytest.mark.parametrize("tilt", [0.0, 25.0, -35.0])
def test_support_plane_is_the_table_through_clutter_and_holes(tilt):
    depth = table_depth(tilt)
    rng = np.random.default_rng(3)
    for _ in range(12):  # objects on about a third of the pixels
        x, y = int(rng.integers(0, 560)), int(rng.integers(0, 400))
        add_box(depth, x, y, x + 80, y + 60, float(rng.uniform(0.02, 0.15)))
    depth[rng.random(SHAPE) < 0.2] = 0.0                       # sensor dropouts
    depth[100:140, 300:420] = np.nan
    depth += rng.normal(0, 0.002, SHAPE).astype(np.float32) * (depth > 0)
    plane = fit_support(depth)
    assert plane is not None
    normal, distance = plane.in_camera(K)
    expected = -np.array([0.0, math.sin(math.radians(tilt)), math.cos(math.radians(tilt))])
    assert math.degrees(math.acos(min(1.0, float(normal @ expected)))) < 1.0
    assert distance == pytest.approx(0.8, abs=0.005)
    table = table_depth(tilt)
    assert np.abs(plane.depth_at(*np.meshgrid(np.arange(640), np.arange(480))) - table).max() < 0.005


def test_no_support_without_enough_valid_depth():
    depth = np.zeros(SHAPE, np.float32)
    depth[:3, :3] = 0.8
    assert fit_support(depth) is None


def test_support_is_fitted_inside_the_bounds_only():
    depth = table_depth()
    add_box(depth, 0, 0, 320, 480, 0.1)   # the left half is a big box top
    left = fit_support(depth, (0, 0, 300, 480))
    right = fit_support(depth, (340, 0, 300, 480))
    assert left.depth_at(100, 240) == pytest.approx(0.7, abs=1e-3)
    assert right.depth_at(100, 240) == pytest.approx(0.8, abs=1e-3)


TABLE_ROWS, TABLE_COLS = slice(120, 360), slice(140, 500)  # 28 % of the frame: the floor shows more


def table_over_floor(tilt: float, table: np.ndarray | None = None) -> np.ndarray:
    """The floor 1.6 m from the camera and, over 28 % of the frame, a table top parallel to it 0.8 m
    nearer (or ``table``'s depth there), a 6 cm box on it at x 300-340, y 220-260."""
    depth = table_depth(tilt, distance=1.6)
    top = table_depth(tilt) if table is None else table
    depth[TABLE_ROWS, TABLE_COLS] = top[TABLE_ROWS, TABLE_COLS]
    add_box(depth, 300, 220, 340, 260, 0.06)
    return depth


def test_support_is_the_table_top_not_the_larger_floor_around_it(tilt):
    depth = table_over_floor(tilt)
    plane = fit_support(depth)
    assert abs(plane.depth_at(200, 200) - table_depth(tilt)[200, 200]) < 0.005
    assert plane.inlier_fraction == pytest.approx(0.28 - 1600 / 307200, abs=0.04)
    z = float(depth[240, 320])
    assert check_grasp(grasp_px(320, 240, 90, 56 * z / K.fx, z), depth, GRIPPER, plane, K).passed


@pytest.mark.parametrize("raised", ["slanted board", "box top 10 cm up", "small table"])
def test_a_nearer_plane_is_the_support_only_when_parallel_far_enough_up_and_large(raised):
    """A board slanted against the floor, a box top too low to be a table, a table top too small
    to be a support: the floor stays the support."""
    if raised == "slanted board":
        depth = table_over_floor(0.0, table=table_depth(40.0, distance=0.8))
    elif raised == "box top 10 cm up":
        depth = table_over_floor(0.0, table=table_depth(0.0, distance=1.5))
    else:
        depth = table_depth(0.0, distance=1.6)
        depth[200:300, 250:450] = 0.8  # 6.5 % of the frame
    plane = fit_support(depth)
    assert plane.depth_at(20, 20) == pytest.approx(1.6, abs=0.005)


def test_a_grasp_on_the_table_rim_is_not_on_an_object(tilt):
    """A lip along the table's right edge stands above the table top, but a finger across it hangs
    over the floor: the centre is the support's own rim."""
    depth = table_over_floor(tilt)
    add_box(depth, 490, TABLE_ROWS.start, TABLE_COLS.stop, TABLE_ROWS.stop, 0.012)
    plane = fit_support(depth)
    z = float(depth[240, 495])
    rim = check_grasp(grasp_px(495, 240, 0, 30 * z / K.fx, z), depth, GRIPPER, plane, K)
    assert rim.on_object is False and rim.fingers_clear and not rim.passed
    along = check_grasp(grasp_px(495, 240, 90, 30 * z / K.fx, z), depth, GRIPPER, plane, K)
    assert along.on_object  # both fingers on the lip's ends: above the table, not beyond it


# ----------------------------------------------------------------- one grasp
def boxes(tilt: float, neighbour_height: float = 0.08) -> np.ndarray:
    """A 6 cm tall box at x 300-340, y 220-260 (40 px, about 5 cm at 0.74 m) and a neighbour 10 px
    to its right (x 350-390, y 200-280) on a table tilted by ``tilt`` degrees."""
    depth = table_depth(tilt)
    add_box(depth, 300, 220, 340, 260, 0.06)
    add_box(depth, 350, 200, 390, 280, neighbour_height)
    return depth


@pytest.fixture(params=[0.0, 30.0], ids=["flat", "tilted"])
def tilt(request):
    return request.param


@pytest.fixture
def box_scene(tilt):
    return boxes(tilt)


def box_top(depth: np.ndarray) -> float:
    return float(depth[240, 320])


def test_a_grasp_across_the_box_passes_every_check(box_scene):
    z = box_top(box_scene)
    across = grasp_px(320, 240, 90, 56 * z / K.fx, z)  # opening along the rows, fingers on the table
    checks = check_grasp(across, box_scene, GRIPPER, fit_support(box_scene), K)
    assert checks.as_dict() == {"support": True, "on_object": True, "opening": True, "fingers_clear": True,
                                "in_image": True}
    assert checks.passed


def test_finger_on_the_neighbouring_box_is_rejected_the_one_beside_passes(box_scene, tilt):
    plane = fit_support(box_scene)
    z = box_top(box_scene)
    towards_neighbour = grasp_px(320, 240, 0, 56 * z / K.fx, z)  # opening along x: right finger at x ~ 352
    fingers = finger_footprints(towards_neighbour, GRIPPER, K.fx / z)
    assert 350 <= fingers.centres[1][0] <= 390
    blocked = check_grasp(towards_neighbour, box_scene, GRIPPER, plane, K)
    assert blocked.on_object and blocked.opening and blocked.fingers_clear is False and not blocked.passed
    beside = grasp_px(320, 240, 90, 56 * z / K.fx, z)
    assert check_grasp(beside, box_scene, GRIPPER, plane, K).passed
    # The same neighbour, lower than the fingertips need to reach, is no obstacle.
    low_neighbour = boxes(tilt, neighbour_height=0.03)
    assert check_grasp(towards_neighbour, low_neighbour, GRIPPER, fit_support(low_neighbour), K).fingers_clear


def test_fingers_landing_on_the_object_itself_are_rejected(box_scene):
    z = box_top(box_scene)
    narrow = grasp_px(320, 240, 0, 20 * z / K.fx, z)  # narrower than the 40 px box
    checks = check_grasp(narrow, box_scene, GRIPPER, fit_support(box_scene), K)
    assert checks.on_object and checks.fingers_clear is False


def test_a_grasp_on_the_bare_table_is_not_on_an_object(box_scene):
    z = float(box_scene[400, 100])
    checks = check_grasp(grasp_px(100, 400, 0, 0.05, z), box_scene, GRIPPER, fit_support(box_scene), K)
    assert checks.support and checks.on_object is False and not checks.passed


def test_a_low_object_is_graspable_down_to_the_table():
    depth = table_depth()
    add_box(depth, 300, 220, 340, 260, 0.008)  # 8 mm: lower than finger_depth
    z = float(depth[240, 320])
    checks = check_grasp(grasp_px(320, 240, 0, 60 * z / K.fx, z), depth, GRIPPER, fit_support(depth), K)
    assert checks.on_object and checks.fingers_clear


def test_opening_is_checked_in_metres_with_intrinsics_only(box_scene):
    plane = fit_support(box_scene)
    z = box_top(box_scene)
    too_wide = grasp_px(320, 240, 90, 0.1, z)
    assert check_grasp(too_wide, box_scene, GRIPPER, plane, K).opening is False
    assert check_grasp(too_wide, box_scene, Gripper(max_opening=0.12), plane, K).opening is True
    assert check_grasp(too_wide, box_scene, GRIPPER, plane).opening is None


def test_the_table_approach_measures_the_opening_on_the_tilted_table(tilt):
    # 8 cm of length * z / fx along the rows (the tilt's direction) and along x: on the table tilted by
    # 30 degrees the first is 8 / cos(30) = 9.2 cm (perspective adds a little), more than the gripper
    # opens; across the tilt, and on a level table, 8 cm either way.
    depth = boxes(tilt)
    plane, z = fit_support(depth), box_top(depth)
    along_tilt, across_tilt = grasp_px(320, 240, 90, 0.08, z), grasp_px(320, 240, 0, 0.08, z)
    assert opening_metres(along_tilt, z, K) == pytest.approx(0.08, rel=1e-9)
    normal = plane.in_camera(K)[0]
    assert opening_metres(across_tilt, z, K, normal) == pytest.approx(0.08, rel=1e-3)
    assert opening_metres(along_tilt, z, K, normal) == pytest.approx(0.08 / math.cos(math.radians(tilt)), rel=0.02)
    assert check_grasp(along_tilt, depth, GRIPPER, plane, K).opening
    assert check_grasp(along_tilt, depth, GRIPPER, plane, K, approach="table").opening is (tilt == 0)
    assert check_grasp(across_tilt, depth, GRIPPER, plane, K, approach="table").opening
    # Ranked for the table approach, a wide grasp is narrowed to the gripper in the table's metres.
    wide = grasp_px(320, 240, 90, 0.1, z)
    [camera] = rank_grasps([wide], depth, GRIPPER, K)
    [table] = rank_grasps([wide], depth, GRIPPER, K, approach="table")
    assert opening_metres(table.grasp, z, K, normal) == pytest.approx(GRIPPER.max_opening, rel=1e-6)
    assert table.checks.opening
    assert (table.grasp.length < camera.grasp.length * 0.9) is (tilt > 0)
    with pytest.raises(ValueError, match="approach must be one of camera, table"):
        rank_grasps([wide], depth, GRIPPER, K, approach="down")
    with pytest.raises(ValueError, match="approach must be one of camera, table"):
        check_grasp(wide, depth, GRIPPER, plane, approach="down")  # without intrinsics too
    # A plane already looked for and not found is not looked for again.
    assert rank_grasps([wide], depth, GRIPPER, K, plane=None)[0].checks.support is False
    assert rank_grasps([wide], depth, GRIPPER, K)[0].checks.support is True


def test_pixel_space_checks_without_intrinsics(box_scene):
    plane = fit_support(box_scene)
    beside = Grasp(320, 240, math.radians(90), 100, 30)
    towards_neighbour = Grasp(320, 240, 0.0, 60, 30)
    assert check_grasp(beside, box_scene, GRIPPER, plane).passed
    assert check_grasp(towards_neighbour, box_scene, GRIPPER, plane).fingers_clear is False


def test_holes_under_a_finger(box_scene):
    plane = fit_support(box_scene)
    z = box_top(box_scene)
    beside = grasp_px(320, 240, 90, 56 * z / K.fx, z)
    fingers = finger_footprints(beside, GRIPPER, K.fx / z)
    fx, fy = (int(round(v)) for v in fingers.centres[0])
    holed = box_scene.copy()
    holed[fy - 30:fy + 30, fx - 30:fx] = np.nan  # half the footprint: the valid half decides
    assert check_grasp(beside, holed, GRIPPER, plane, K).fingers_clear is True
    holed[fy - 30:fy + 30, fx - 30:fx + 30] = 0.0  # all of it: nothing shows the finger can go down
    assert check_grasp(beside, holed, GRIPPER, plane, K).fingers_clear is False
    centre_holed = box_scene.copy()
    centre_holed[225:256, 305:336] = 0.0  # no depth near the centre: the top is unknown
    checks = check_grasp(beside, centre_holed, GRIPPER, plane, K)
    assert (checks.on_object, checks.opening, checks.fingers_clear) == (False, False, False)


def test_in_image_covers_the_fingers_and_the_bounds(box_scene):
    plane = fit_support(box_scene)
    # 60 px opening along x centred 40 px from the left border: the rectangle fits, the finger does not.
    near_border = Grasp(40, 240, 0.0, 60, 30)
    assert near_border.corners()[:, 0].min() >= 0
    assert check_grasp(near_border, box_scene, GRIPPER, plane).in_image is False
    assert check_grasp(Grasp(80, 240, 0.0, 60, 30), box_scene, GRIPPER, plane).in_image is True
    inside_roi = Grasp(320, 240, math.radians(90), 100, 30)
    assert check_grasp(inside_roi, box_scene, GRIPPER, plane, bounds=(250, 150, 150, 200)).in_image is True
    assert check_grasp(inside_roi, box_scene, GRIPPER, plane, bounds=(250, 200, 150, 150)).in_image is False


# ----------------------------------------------------------------- ranking
def test_rank_puts_passing_grasps_first_each_group_by_quality(box_scene):
    good_low = Grasp(320, 240, math.radians(90), 100, 30, quality=0.4)
    good_high = Grasp(320, 240, math.radians(89), 100, 30, quality=0.6)
    blocked = Grasp(320, 240, 0.0, 60, 30, quality=0.95)
    table = Grasp(100, 400, 0.0, 40, 20, quality=0.8)
    ranked = rank_grasps([good_low, blocked, table, good_high], box_scene, GRIPPER)
    assert [c.grasp for c in ranked] == [good_high, good_low, blocked, table]
    assert [c.checks.passed for c in ranked] == [True, True, False, False]
    assert ranked[2].checks.fingers_clear is False and ranked[3].checks.on_object is False


def test_rank_narrows_a_grasp_wider_than_the_gripper_and_the_fingers_decide(box_scene):
    z = box_top(box_scene)
    wide = grasp_px(320, 240, 90, 0.12, z)   # 12 cm across the 5 cm box, along the rows
    [checked] = rank_grasps([wide], box_scene, GRIPPER, K)
    assert checked.grasp.length * z / K.fx == pytest.approx(GRIPPER.max_opening, rel=1e-6)
    assert checked.grasp.width / checked.grasp.length == pytest.approx(wide.width / wide.length)
    assert (checked.grasp.x, checked.grasp.y, checked.grasp.angle) == (wide.x, wide.y, wide.angle)
    assert checked.checks.passed
    narrow_gripper = Gripper(max_opening=0.04)  # narrower than the box: the fingers land on it
    [blocked] = rank_grasps([wide], box_scene, narrow_gripper, K)
    assert blocked.checks.opening and blocked.checks.fingers_clear is False
    fitting = grasp_px(320, 240, 90, 0.07, z)
    assert rank_grasps([fitting], box_scene, GRIPPER, K)[0].grasp == fitting
    assert rank_grasps([wide], box_scene, GRIPPER)[0].grasp == wide   # no intrinsics: no metres


def test_hypotheses_scored_in_chunks_count_as_one_by_one():
    from grasp.checks import PLANE_CHUNK, _inlier_counts, _inliers

    rng = np.random.default_rng(5)
    points = np.stack([rng.uniform(0, 640, 500), rng.uniform(0, 480, 500), rng.uniform(0.5, 1.5, 500)], axis=1)
    models = np.stack([rng.normal(0, 1e-4, 2 * PLANE_CHUNK + 7), rng.normal(0, 1e-4, 2 * PLANE_CHUNK + 7),
                       rng.uniform(0.6, 1.6, 2 * PLANE_CHUNK + 7)], axis=1)  # not a multiple of the chunk
    models[3] = np.nan
    expected = [int(np.count_nonzero(_inliers(m, points))) for m in models]
    assert _inlier_counts(models, points).tolist() == expected and max(expected) > 0


# ----------------------------------------------------------------- heights along the table's normal
def oblique_scene(neighbour: bool) -> tuple[TiltedTable, np.ndarray]:
    """A camera 50 degrees off the table's normal: a 2 cm box 5 cm tall under the optical axis and,
    where asked, a neighbour as tall beyond it along the tilt (b -9 to -3.5 cm: under the far finger
    of an 8 cm grasp along the tilt)."""
    scene = TiltedTable(K, SHAPE, 50.0).add_box(-0.01, 0.01, -0.01, 0.01, 0.05)
    if neighbour:
        scene.add_box(-0.03, 0.03, -0.09, -0.035, 0.05)
    return scene, scene.depth()


def grasp_along_the_tilt(scene: TiltedTable, opening_m: float, top: float = 0.05) -> Grasp:
    """A grasp at the table's origin, opening ``opening_m`` along the tilt at height ``top``."""
    (u1, v1, _), (u2, v2, _) = scene.pixel(0, -opening_m / 2, top), scene.pixel(0, opening_m / 2, top)
    u, v, _ = scene.pixel(0, 0, top)
    length = math.hypot(u2 - u1, v2 - v1)
    return Grasp(u, v, math.atan2(-(v2 - v1), u2 - u1), length, length / 2, quality=0.9)


def test_the_table_approach_sees_a_neighbour_under_the_far_finger_on_an_oblique_camera():
    """Along the optical axis the far finger's footprint, on the neighbour's top as high as the
    grasped box, is 4 cm deeper than the box's top (the table's slope over 4.5 cm), past the 2 cm the
    fingertips need, as deep as the bare table would be: only heights above the table see that the
    finger lands on the neighbour. (Along the optical axis the near finger is blocked either way:
    the table rises towards the camera there, as it does for a gripper coming along that axis.)"""
    scene, depth = oblique_scene(neighbour=True)
    _, bare = oblique_scene(neighbour=False)
    grasp = grasp_along_the_tilt(scene, 0.08)
    plane = fit_support(depth)
    assert plane.in_camera(K)[1] == pytest.approx(0.6, abs=0.005)
    table = check_grasp(grasp, depth, GRIPPER, plane, K, approach="table")
    assert table.on_object and table.opening and table.fingers_clear is False and not table.passed
    assert check_grasp(grasp, bare, GRIPPER, fit_support(bare), K, approach="table").passed
    assert check_grasp(grasp, depth, GRIPPER, plane, K) == check_grasp(grasp, bare, GRIPPER, fit_support(bare), K)


def test_the_table_approach_measures_height_above_the_table_for_a_low_neighbour():
    """A neighbour 2.5 cm tall under the far finger of a grasp on a 5 cm box: the fingertips reach
    3 cm above the table, so it is no obstacle; 3.5 cm tall, it is."""
    scene = TiltedTable(K, SHAPE, 50.0).add_box(-0.01, 0.01, -0.01, 0.01, 0.05)
    grasp = grasp_along_the_tilt(scene, 0.08)
    for height, clear in ((0.025, True), (0.035, False)):
        depth = TiltedTable(K, SHAPE, 50.0).add_box(-0.01, 0.01, -0.01, 0.01, 0.05).add_box(
            -0.03, 0.03, -0.09, -0.035, height).depth()
        checks = check_grasp(grasp, depth, GRIPPER, fit_support(depth), K, approach="table")
        assert checks.fingers_clear is clear


def test_on_a_level_table_both_approaches_check_alike():
    """Looking straight down, the table's normal is the optical axis: the same heights, openings and
    verdicts, grasps that pass and grasps that fail alike."""
    depth = boxes(0.0)
    plane, z = fit_support(depth), box_top(depth)
    grasps = [grasp_px(320, 240, angle, opening * z / K.fx, z)
              for angle in (0, 45, 90) for opening in (20, 56, 90)] + [grasp_px(100, 400, 0, 0.05, z)]
    camera = [check_grasp(g, depth, GRIPPER, plane, K) for g in grasps]
    assert camera == [check_grasp(g, depth, GRIPPER, plane, K, approach="table") for g in grasps]
    assert {c.passed for c in camera} == {True, False}


def test_the_table_approach_follows_the_fingers_down_past_a_tall_objects_side():
    """An 8 cm tall, 2 cm wide box seen 50 degrees off the table's normal: the near finger of a 4 cm
    grasp along the tilt goes down 1 cm beside the box, but where it meets the box's top in the
    image the camera sees the box's side, higher than the fingertips' target. Followed down along
    the normal, its path is free; a 1.2 cm grasp's fingers land on the box's top."""
    scene = TiltedTable(K, SHAPE, 50.0).add_box(-0.01, 0.01, -0.01, 0.01, 0.08)
    depth = scene.depth()
    plane = fit_support(depth)
    wide = grasp_along_the_tilt(scene, 0.04, top=0.08)
    elevation = elevation_for(plane, K, "table")
    top = float(depth[int(round(wide.y)), int(round(wide.x))])
    near = finger_footprints(wide, GRIPPER, K.fx / top).centres[1]
    u, v = int(round(near[0])), int(round(near[1]))
    assert elevation.of(u, v, depth[v, u]) > 0.08 - GRIPPER.finger_depth + 0.004  # the side, over the target
    assert check_grasp(wide, depth, GRIPPER, plane, K, approach="table").passed
    narrow = grasp_along_the_tilt(scene, 0.012, top=0.08)
    assert check_grasp(narrow, depth, GRIPPER, plane, K, approach="table").fingers_clear is False


def test_the_table_approach_fails_a_finger_whose_path_the_depth_does_not_show():
    """Holes over the far finger's whole path (rows 150-209 of the image; the centre is at row 214):
    no evidence that it can go down, as for a footprint of holes."""
    scene, depth = oblique_scene(neighbour=False)
    grasp = grasp_along_the_tilt(scene, 0.08)
    plane = fit_support(depth)
    depth[150:210] = 0.0
    checks = check_grasp(grasp, depth, GRIPPER, plane, K, approach="table")
    assert checks.on_object and checks.fingers_clear is False


def test_the_table_approach_fails_a_finger_whose_path_something_nearer_hides():
    """Over the far finger's path the camera sees, in nine pixel columns of ten, a surface 20 cm
    nearer (off the finger's column: an occluder), and the bare table beyond in the tenth: too little
    of the path is seen to call it free."""
    scene, depth = oblique_scene(neighbour=False)
    grasp = grasp_along_the_tilt(scene, 0.08)
    plane = fit_support(depth)
    assert check_grasp(grasp, depth, GRIPPER, plane, K, approach="table").fingers_clear
    hidden = depth.copy()
    band = hidden[150:210]
    keep = np.arange(band.shape[1]) % 10 == 0
    band[:, ~keep] -= 0.2
    checks = check_grasp(grasp, hidden, GRIPPER, plane, K, approach="table")
    assert checks.on_object and checks.fingers_clear is False
