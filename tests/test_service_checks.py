"""POST /grasp with the depth checks: the re-ranking, the parameters and their errors, size=auto,
and no grasp centre on the image border or the padding. The controlled model (tests/support/service.py)
puts a Q blob on every bright disc, opening 30 network pixels at 30 degrees."""
from __future__ import annotations

import base64
import math

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from grasp.camera import Intrinsics
from grasp.checks import Gripper, rank_grasps
from grasp.rectangle import Grasp
from grasp.region import object_region
from service.app import create_app
from service.runner import GraspRunner
from service.settings import Settings
from tests.support.geometry import rotate
from tests.support.service import controlled_model_path, depth_png, png

FULL = "0,0,640,480"   # with size 640: one network pixel per image pixel
TABLE, DISC_TOP = 0.8, 0.75


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    path = controlled_model_path(tmp_path_factory.mktemp("checks-model"))
    runner = GraspRunner(path, threads=1)
    runner.warm_up()
    with TestClient(create_app(Settings(model_path=path), runner=runner)) as test_client:
        yield test_client


def scene(discs, boxes=()):
    """Dark table at 0.8 m; bright discs ``(x, y, red)`` of radius 9 with their top at 0.75 m;
    dark boxes ``(x0, y0, x1, y1, top)`` the model does not see."""
    rgb = np.full((480, 640, 3), 30, np.uint8)
    depth = np.full((480, 640), TABLE, np.float32)
    for x, y, red in discs:
        cv2.circle(rgb, (x, y), 9, (red, red, red), -1)
        cv2.circle(depth, (x, y), 9, DISC_TOP, -1)
    for x0, y0, x1, y1, top in boxes:
        depth[y0:y1, x0:x1] = top
    return rgb, depth


def post(client, rgb, depth, **params):
    return client.post("/grasp", params={"maps": "none", **params},
                       files={"rgb": ("rgb", png(rgb)), "depth": ("depth", depth_png(depth))})


def assert_parameter_error(response, *words):
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["error"] == "invalid_parameter"
    for word in words:
        assert word in body["detail"], body


def finger_end(x, y, reach=18):
    """Where the controlled model's right finger lands: along (cos 30, -sin 30) from the centre."""
    return round(x + reach * math.cos(math.radians(30))), round(y - reach * math.sin(math.radians(30)))


@pytest.fixture(scope="module")
def blocked_scene():
    """Disc A (brighter, higher Q) with a tall dark box where its right finger lands; disc B clear."""
    fx, fy = finger_end(200, 240)
    return scene([(200, 240, 150), (440, 240, 120)], boxes=[(fx - 6, fy - 10, fx + 10, fy + 10, 0.70)])


def test_the_checks_put_the_sound_grasp_first(client, blocked_scene):
    rgb, depth = blocked_scene
    plain = post(client, rgb, depth, roi=FULL, size=640, top_k=2, checks="false").json()["grasps"]
    assert [round(g["x"]) for g in plain] == [200, 440]
    assert plain[0]["quality"] > plain[1]["quality"]
    assert all(g["checks"] is None and g["checked_ok"] is None for g in plain)

    checked = post(client, rgb, depth, roi=FULL, size=640, top_k=2).json()["grasps"]
    assert [round(g["x"]) for g in checked] == [440, 200]
    assert checked[0]["checked_ok"] is True
    assert checked[0]["checks"] == {"support": True, "on_object": True, "opening": None, "fingers_clear": True,
                                    "in_image": True}
    assert checked[1]["checked_ok"] is False and checked[1]["checks"]["fingers_clear"] is False
    # top_k 1 still chooses among all the candidates.
    assert round(post(client, rgb, depth, roi=FULL, size=640).json()["grasps"][0]["x"]) == 440


def test_the_json_body_takes_the_same_parameters(client, blocked_scene):
    import base64

    rgb, depth = blocked_scene
    body = {"rgb": base64.b64encode(png(rgb)).decode(), "depth": base64.b64encode(depth_png(depth)).decode(),
            "roi": [0, 0, 640, 480], "size": 640, "maps": "none", "checks": False}
    assert round(client.post("/grasp", json=body).json()["grasps"][0]["x"]) == 200
    assert_parameter_error(client.post("/grasp", json=body | {"gripper_finger_depth": -1}), "gripper_finger_depth")


def test_gripper_overrides_change_the_verdict(client):
    fx, fy = finger_end(300, 240)
    # A box 1.5 cm under the disc's top: in the way of 2 cm deep fingers, not of 1 cm deep ones.
    rgb, depth = scene([(300, 240, 150)], boxes=[(fx - 6, fy - 10, fx + 10, fy + 10, DISC_TOP + 0.015)])
    intrinsics = {"fx": 600, "fy": 600, "cx": 320, "cy": 240}
    default = post(client, rgb, depth, roi=FULL, size=640, **intrinsics).json()["grasps"][0]
    assert default["checks"]["fingers_clear"] is False
    shallow = post(client, rgb, depth, roi=FULL, size=640, gripper_finger_depth=0.01, **intrinsics).json()
    assert shallow["grasps"][0]["checks"]["fingers_clear"] is True
    # The opening is 30 px at 0.75 m and fx 600: 3.75 cm.
    assert default["checks"]["opening"] is True and default["length"] == pytest.approx(30, abs=0.5)


def test_a_grasp_wider_than_the_gripper_is_narrowed_and_the_fingers_decide(client):
    """The 3.75 cm prediction on the 2.25 cm disc (18 px at 0.75 m): a 3 cm gripper closes it to 3 cm
    and still clears the disc; a 1.5 cm one would put its fingers on it."""
    rgb, depth = scene([(300, 240, 150)])
    intrinsics = {"fx": 600, "fy": 600, "cx": 320, "cy": 240}
    small = post(client, rgb, depth, roi=FULL, size=640, gripper_max_opening=0.03, **intrinsics).json()["grasps"][0]
    assert small["length"] == pytest.approx(0.03 * 600 / DISC_TOP, rel=1e-6)
    assert small["camera"]["opening"] == pytest.approx(0.03, rel=1e-6) and small["checked_ok"] is True
    assert small["width"] == pytest.approx(small["length"] / 2, rel=1e-6)
    tiny = post(client, rgb, depth, roi=FULL, size=640, gripper_max_opening=0.015, **intrinsics).json()["grasps"][0]
    assert tiny["checks"]["opening"] is True and tiny["checks"]["fingers_clear"] is False
    # Without intrinsics an opening cannot be compared with the gripper: the grasp stays as predicted.
    pixels = post(client, rgb, depth, roi=FULL, size=640, gripper_max_opening=0.015).json()["grasps"][0]
    assert pixels["length"] == pytest.approx(30, abs=0.5) and pixels["checks"]["opening"] is None


def test_the_table_pose_comes_down_along_the_tilted_tables_normal(client):
    """A camera 0.8 m from a table tilted 40 degrees from its optical axis (about its x axis, as a
    camera looking obliquely down sees it), a disc 3 cm up: the table pose's z axis runs along the
    fitted normal into the table, its x axis lies in the table's plane, and its opening (along 30
    degrees in the image, partly along the tilt) is longer than length * z / fx."""
    k = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}
    tilt = math.radians(40)
    rows, cols = np.mgrid[:480, :640]
    rays_dot_normal = ((rows - k["cy"]) / k["fy"]) * math.sin(tilt) + math.cos(tilt)
    depth = (0.8 / rays_dot_normal).astype(np.float32)
    rgb = np.full((480, 640, 3), 30, np.uint8)
    cv2.circle(rgb, (320, 240), 9, (150, 150, 150), -1)
    disc = np.zeros((480, 640), np.uint8)
    cv2.circle(disc, (320, 240), 9, 1, -1)
    depth[disc > 0] -= 0.03
    turn = [0, -1, 0, 0.1, 1, 0, 0, 0.2, 0, 0, 1, 0.3, 0, 0, 0, 1]  # a quarter turn about z, then moved
    grasp = post(client, rgb, depth, roi=FULL, size=640, top_k=1, camera_to_base=",".join(map(str, turn)),
                 **k).json()["grasps"][0]
    table = grasp["table"]
    expected_normal = -np.array([0.0, math.sin(tilt), math.cos(tilt)])  # pointing at the camera
    assert table["tilt"] == pytest.approx(40, abs=0.5)
    assert np.array(table["normal"]) == pytest.approx(expected_normal, abs=0.01)
    assert rotate(table["quaternion"], [0, 0, 1]) == pytest.approx(-expected_normal, abs=0.01)
    assert abs(rotate(table["quaternion"], [1, 0, 0]) @ expected_normal) < 0.01
    assert table["opening"] > grasp["camera"]["opening"] * 1.05
    assert table["jaw"] > 0
    # In the base frame: the same orientation turned by the transform's quarter turn about z.
    quarter = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    for axis in ([1, 0, 0], [0, 0, 1]):
        assert rotate(grasp["base"]["table_quaternion"], axis) == pytest.approx(
            rotate(quarter, rotate(table["quaternion"], axis)), abs=1e-9)
    # approach=table: the checks judge that pose's opening, so a gripper that the camera pose's opening
    # fits but the table's does not narrows the grasp to it, in the table's metres.
    gripper = {"gripper_max_opening": round((grasp["camera"]["opening"] + table["opening"]) / 2, 4)}
    as_camera = post(client, rgb, depth, roi=FULL, size=640, **gripper, **k).json()["grasps"][0]
    as_table = post(client, rgb, depth, roi=FULL, size=640, approach="table", **gripper, **k).json()["grasps"][0]
    assert as_camera["length"] == pytest.approx(grasp["length"]) and as_camera["checked_ok"]
    assert as_table["table"]["opening"] == pytest.approx(gripper["gripper_max_opening"], rel=1e-6)
    assert as_table["length"] < grasp["length"] and as_table["checks"]["opening"] is True
    assert_parameter_error(post(client, rgb, depth, approach="down", **k), "approach")
    # Without the checks there is no support plane (unless approach=table asks for that pose), without
    # intrinsics no metres: no table pose.
    assert post(client, rgb, depth, roi=FULL, size=640, checks="false", **k).json()["grasps"][0]["table"] is None
    unchecked = post(client, rgb, depth, roi=FULL, size=640, checks="false", approach="table", **k).json()["grasps"][0]
    assert unchecked["checks"] is None and unchecked["table"]["tilt"] == pytest.approx(40, abs=0.5)
    unplaced = post(client, rgb, depth, roi=FULL, size=640).json()["grasps"][0]
    assert unplaced["table"] is None and unplaced["camera"] is None


@pytest.mark.parametrize("name", ["gripper_max_opening", "gripper_finger_width", "gripper_finger_depth"])
@pytest.mark.parametrize("value", ["0", "-0.02", "nan", "inf", "7", "wide"])
def test_bad_gripper_values_are_a_clear_422(client, blocked_scene, name, value):
    assert_parameter_error(post(client, *blocked_scene, **{name: value}), name)


def test_rotations_keep_a_symmetric_blob_in_place(client):
    """The controlled model's Q follows the red channel pixel by pixel, so the four turns agree on
    the disc: the averaged maps put the grasp where one pass does."""
    rgb, depth = scene([(400, 260, 255)])
    plain, turned = (post(client, rgb, depth, roi=FULL, size=640, checks="false", rotations=r) for r in (1, 4))
    assert plain.status_code == turned.status_code == 200, turned.text
    a, b = plain.json()["grasps"][0], turned.json()["grasps"][0]
    assert abs(a["x"] - b["x"]) < 0.5 and abs(a["y"] - b["y"]) < 0.5 and abs(a["x"] - 400) < 1.5


def test_four_turns_of_an_input_larger_than_the_memory_budget_are_refused(client, blocked_scene):
    # The four turns run as one batch: at most the pixels of one 2048 x 2048 input.
    refused = post(client, *blocked_scene, rotations=4, size=1056)
    assert refused.status_code == 422 and refused.json()["error"] == "rotations_too_large"
    assert "size of at most 1024 or rotations=1" in refused.json()["detail"]
    assert post(client, *blocked_scene, rotations=4, size=1024, maps="none").status_code == 200
    assert post(client, *blocked_scene, size=2048, maps="none").json()["rotations"] == 1  # auto: one pass


@pytest.mark.parametrize("value", ["2", "0", "8", "four", "4.5"])
def test_bad_rotations_are_a_clear_422(client, blocked_scene, value):
    assert_parameter_error(post(client, *blocked_scene, rotations=value), "rotations")


def test_bad_checks_flag_and_size_auto_without_intrinsics(client, blocked_scene):
    assert_parameter_error(post(client, *blocked_scene, checks="maybe"), "checks")
    assert_parameter_error(post(client, *blocked_scene, size="auto"), "size=auto needs the camera intrinsics")
    assert_parameter_error(post(client, *blocked_scene, size="big"), "size")


def test_size_auto_gives_the_training_pixels_per_metre(client, blocked_scene):
    # 640 px wide ROI, median depth 0.8 m, fx 600: 0.8 / 600 m per pixel * 640 px * 700 px/m = 597 -> 608.
    result = post(client, *blocked_scene, roi=FULL, size="auto", fx=600, fy=600, cx=320, cy=240).json()
    assert result["size"] == 608
    assert post(client, *blocked_scene, roi=FULL, size="auto", fx=6, fy=6, cx=320, cy=240).json()["size"] == 2048
    assert post(client, *blocked_scene, roi=FULL, size=320).json()["size"] == 320


@pytest.mark.parametrize("checks", ["true", "false"])
def test_no_grasp_on_the_image_border(client, checks):
    # A disc cut by the left border and one in the middle.
    rgb, depth = scene([(3, 240, 200), (320, 240, 150)])
    grasps = post(client, rgb, depth, roi=FULL, size=640, top_k=5, checks=checks).json()["grasps"]
    assert [round(g["x"]) for g in grasps] == [320]
    # Without the border at the ROI's edge (an interior ROI, no padding at size 320 x 224) it is found.
    rgb, depth = scene([(100, 240, 200)])
    found = post(client, rgb, depth, roi="96,128,320,224", size=320, top_k=5, checks=checks).json()["grasps"]
    assert [round(g["x"]) for g in found] == [100]
    if checks == "true":
        assert found[0]["checks"]["in_image"] is False  # its finger reaches beyond the ROI


def test_no_grasp_on_the_padding(client):
    # ROI 200 x 150 at size 224: maps 168 x 224, padded to 192 rows; a disc mostly below the ROI's
    # bottom edge (y 330), its visible sliver in the 8 network pixel (7 image pixel) band.
    rgb, depth = scene([(300, 334, 200), (300, 260, 150)])
    params = {"roi": "200,180,200,150", "top_k": 5, "checks": "false"}
    grasps = post(client, rgb, depth, size=224, **params).json()["grasps"]
    assert [(round(g["x"]), round(g["y"])) for g in grasps] == [(300, 260)]
    # At size 256 the ROI gives 192 rows: no padding, the edge is inside the image, the sliver counts.
    grasps = post(client, rgb, depth, size=256, **params).json()["grasps"]
    assert sorted(round(g["y"]) for g in grasps) == [260, 328]


def test_gripper_settings_from_the_environment():
    settings = Settings.from_env({"CFFGN_GRIPPER_MAX_OPENING": "0.14", "CFFGN_GRIPPER_FINGER_DEPTH": "0.03"})
    assert (settings.gripper.max_opening, settings.gripper.finger_depth, settings.gripper.finger_width) == \
        (0.14, 0.03, 0.022)
    for bad in ("0", "-1", "nan", "2", "wide"):
        with pytest.raises(ValueError, match="CFFGN_GRIPPER_FINGER_WIDTH"):
            Settings.from_env({"CFFGN_GRIPPER_FINGER_WIDTH": bad})


@pytest.mark.parametrize("focal", [1e-6, 1e-3, 1e6, 1e300])
def test_absurd_intrinsics_are_served_not_a_server_error(client, blocked_scene, focal):
    intrinsics = {"fx": focal, "fy": focal, "cx": 320, "cy": 240}
    for size in ("auto", 224):
        response = post(client, *blocked_scene, roi=FULL, size=size, top_k=3, **intrinsics)
        assert response.status_code == 200, response.text
        assert all(isinstance(g["checked_ok"], bool) for g in response.json()["grasps"])


def test_absurd_depths_are_refused_not_a_server_error(client, blocked_scene):
    rgb, depth = blocked_scene
    huge = (depth * 1e37).astype(np.float32)
    files = {"rgb": ("rgb", png(rgb)), "depth": ("depth.tiff", cv2.imencode(".tiff", huge)[1].tobytes())}
    response = client.post("/grasp", params={"roi": FULL, "size": 640, "maps": "none"}, files=files)
    assert response.status_code == 422 and response.json()["error"] == "implausible_depth", response.text
    # The checks' own arithmetic survives them, for callers of the library.
    with np.errstate(all="raise"):
        ranked = rank_grasps([Grasp(320, 240, 0.0, 40, 20, 0.9)], huge, Gripper(), Intrinsics(600, 600, 320, 240),
                             approach="table")
    assert len(ranked) == 1 and ranked[0].checks.support is False  # no plane fits 1e37 m: said, not raised


def test_roi_auto_crops_to_the_objects_on_the_table(client):
    # A brighter disc (higher Q) on a shelf running off the left border, a dimmer one on the table.
    rgb, depth = scene([(40, 240, 220), (400, 240, 120)], boxes=[(0, 200, 80, 280, 0.70)])
    cv2.circle(depth, (40, 240), 9, 0.65, -1)   # the shelf's disc stands on the shelf
    whole = post(client, rgb, depth, roi=FULL, size="native", checks="false").json()
    assert whole["roi"] == [0, 0, 640, 480] and whole["size"] == 640
    assert round(whole["grasps"][0]["x"]) == 40
    cropped = post(client, rgb, depth, roi="auto", size="native", checks="false").json()
    x, y, w, h = cropped["roi"]
    assert x < 391 and 409 < x + w and y < 231 and 249 < y + h and x > 80   # the table's disc, not the shelf
    assert cropped["size"] == max(w, h)                                    # native: not resized
    timing = cropped["timing_ms"]   # finding the box counts as preprocessing: the stages add up
    assert sum(timing[s] for s in ("decode", "preprocess", "inference", "postprocess")) >= 0.8 * timing["total"]
    assert [round(g["x"]) for g in cropped["grasps"]] == [400]
    # The JSON body takes it too; the explicit roi and size=native: the ROI's longer side.
    body = {"rgb": base64.b64encode(png(rgb)).decode(), "depth": base64.b64encode(depth_png(depth)).decode(),
            "roi": "auto", "size": "native", "maps": "none", "checks": False}
    assert client.post("/grasp", json=body).json()["roi"] == cropped["roi"]
    assert post(client, rgb, depth, roi="100,50,320,200", size="native").json()["size"] == 320


def test_the_default_window_is_the_objects_with_a_camera_and_the_centre_without(client):
    # An object off the image's centre: the centred square holds none of it.
    rgb, depth = scene([(520, 360, 200)])
    camera = dict(fx=600, fy=600, cx=320, cy=240)
    found = post(client, rgb, depth, **camera, maps="none").json()
    asked = post(client, rgb, depth, **camera, roi="auto", size="auto", maps="none").json()
    assert found["roi"] == asked["roi"] and found["size"] == asked["size"]
    assert found["grasps"] == asked["grasps"]
    x, y, w, h = found["roi"]
    assert x < 520 < x + w and y < 360 < y + h and x > 320   # around the object, not the image
    # At least a training view's side of the table (0.32 m) at the box's depth (the disc's top, 0.75 m).
    assert w == h == round(0.32 * 600 / DISC_TOP)
    assert [round(found["grasps"][0][k]) for k in ("x", "y")] == [520, 360]
    # Without the camera, or with roi=centre: the centred 224 x 224 square at 224.
    centred = [208, 128, 224, 224]
    for params in ({}, {**camera, "roi": "centre"}, {"roi": " centre "}):
        result = post(client, rgb, depth, **params, maps="none").json()
        assert (result["roi"], result["size"]) == (centred, 224), params
    # roi=auto without the camera: the box, at least 96 pixels, at its own resolution; an explicit box
    # keeps 224, with the camera too.
    native = post(client, rgb, depth, roi="auto", maps="none").json()
    nx, ny, nw, nh = native["roi"]
    assert nw == nh == 96 and nx < 520 < nx + nw and ny < 360 < ny + nh and native["size"] == 96
    assert post(client, rgb, depth, **camera, roi="400,240,240,240", maps="none").json()["size"] == 224


def test_roi_auto_falls_back_to_the_whole_image(client):
    rgb, depth = scene([])   # a bare table: nothing stands on it
    result = post(client, rgb, depth, roi="auto", size=320).json()
    assert result["roi"] == [0, 0, 640, 480] and result["size"] == 320


def test_roi_peak_the_default_without_intrinsics_centres_the_window_on_the_first_looks_grasp(client):
    # The disc lies left of the centred 224 x 224 square (x 208-431) but inside the centred 320 one.
    rgb, depth = scene([(180, 300, 200)])
    centred = post(client, rgb, depth, roi="centre").json()
    assert centred["roi"] == [208, 128, 224, 224] and all(abs(g["x"] - 180) > 20 for g in centred["grasps"])
    for params in ({}, {"roi": "peak"}):
        found = post(client, rgb, depth, **params).json()
        assert found["roi"] == [180 - 112, 300 - 112, 224, 224] and found["size"] == 224
        best = found["grasps"][0]
        assert round(best["x"]) == 180 and round(best["y"]) == 300 and best["checked_ok"]
        timing = found["timing_ms"]   # the first look counts in the stages, once: they add up
        stages = sum(timing[s] for s in ("decode", "preprocess", "inference", "postprocess"))
        assert 0.8 * timing["total"] <= stages <= timing["total"] * 1.001
    # The window is shifted to lie inside the image, and the intrinsics' default stays roi=auto.
    rgb, depth = scene([(170, 100, 200)])
    assert post(client, rgb, depth).json()["roi"] == [170 - 112, 0, 224, 224]
    camera = {"fx": 600, "fy": 600, "cx": 320, "cy": 240}
    assert post(client, rgb, depth, **camera).json()["roi"] != post(client, rgb, depth, roi="peak", **camera).json()["roi"]


def test_roi_peak_sizes_its_windows_at_the_training_scale(client):
    rgb, depth = scene([(180, 300, 200)])
    # Twice the resolution without intrinsics: twice the window (and look), resized to 224.
    big_rgb, big_depth = (cv2.resize(a, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) for a in (rgb, depth))
    found = post(client, big_rgb, big_depth).json()
    x, y, w, h = found["roi"]
    assert (w, h, found["size"]) == (448, 448, 224)
    assert abs(x + 224 - 360.5) <= 1 and abs(y + 224 - 600.5) <= 1   # the disc, at twice its coordinates
    best = found["grasps"][0]
    assert abs(best["x"] - 360.5) < 1.5 and abs(best["y"] - 600.5) < 1.5 and best["checked_ok"]
    # The same grasp as at the training's resolution, in twice the pixels.
    small = post(client, rgb, depth).json()["grasps"][0]
    assert best["length"] == pytest.approx(2 * small["length"], rel=0.05)
    # With the intrinsics: 0.32 m (224 network pixels at 700 px/m) at the table's depth, the median
    # of the centred 320 square; the look finds the disc, and the window is centred on it.
    found = post(client, rgb, depth, roi="peak", fx=600, fy=600, cx=320, cy=240).json()
    side = round(224 / 700 * 600 / TABLE)
    assert found["roi"] == [180 - side // 2, 300 - side // 2, side, side] and found["size"] == 224
    # Holes over the whole centred 320 square: the frame's depth sizes the windows; no depth at all
    # is a clear 422.
    holed = depth.copy()
    holed[80:400, 160:480] = 0
    assert post(client, rgb, holed, roi="peak", fx=600, fy=600, cx=320, cy=240).json()["roi"][2] == side
    empty = post(client, rgb, np.zeros_like(depth), roi="peak", fx=600, fy=600, cx=320, cy=240)
    assert empty.status_code == 422 and empty.json()["error"] == "no_valid_depth", empty.text
    # A narrower image than the training's may be a crop: its window is not shrunk.
    rgb, depth = scene([(180, 150, 200)])
    crop = post(client, rgb[:240, :320], depth[:240, :320]).json()
    assert crop["roi"] == [180 - 112, 240 - 224, 224, 224] and round(crop["grasps"][0]["x"]) == 180


def test_roi_peak_falls_back_to_the_centred_square(client):
    rgb, depth = scene([(30, 30, 200)])   # outside the first look's 320 square: it finds nothing
    assert post(client, rgb, depth).json()["roi"] == [208, 128, 224, 224]
    small_rgb, small_depth = rgb[:200, :220], depth[:200, :220]   # the window is the whole image: one pass
    answer = post(client, small_rgb, small_depth, roi="peak").json()
    assert answer["roi"] == [0, 0, 220, 200] and [round(g["x"]) for g in answer["grasps"]] == [30]


@pytest.mark.parametrize("roi", ["automatic", "auto,1", "AUTO2", "", "centr", "1,2,3"])
def test_bad_roi_values_are_a_clear_422(client, blocked_scene, roi):
    response = post(client, *blocked_scene, roi=roi)
    assert_parameter_error(response, f"roi must be x,y,w,h in pixels, auto, centre or peak, got {roi!r}")
    assert "Value error" not in response.json()["detail"] and "pattern" not in response.json()["detail"]


def test_bad_size_names_are_a_clear_422(client, blocked_scene):
    assert_parameter_error(post(client, *blocked_scene, size="natve"), "size")


def test_roi_auto_on_absurd_or_missing_depth_is_a_clear_422(client, blocked_scene):
    rgb, depth = blocked_scene
    for bad in (depth * 1e37, np.full_like(depth, 1e-30)):
        files = {"rgb": ("rgb", png(rgb)), "depth": ("depth.tiff", cv2.imencode(".tiff", bad.astype(np.float32))[1].tobytes())}
        response = client.post("/grasp", params={"roi": "auto", "size": "native", "maps": "none"}, files=files)
        assert response.status_code == 422 and response.json()["error"] == "implausible_depth", response.text
        object_region(bad.astype(np.float32), 600.0, 0.32)  # the library's box finder survives them
    holes = np.zeros_like(depth)
    response = post(client, rgb, holes, roi="auto", size="native")
    assert response.status_code == 422 and response.json()["error"] == "no_valid_depth", response.text
