"""`cffgn predict` (the shipped model in process, no server) on real camera frames: POST /grasp's
JSON, folders of frame pairs, overlays, and clear errors for bad input."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from grasp.camera import CameraModel, Intrinsics
from grasp.imageio import read_depth
from grasp.region import object_region
from robot import cli
from service.app import create_app
from service.settings import Settings

FRAME = "ucn-000003"


@pytest.fixture(scope="module")
def frame(sample_data):
    return sample_data / "realcam" / FRAME


def run(capsys, *args) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def without_timing(response: dict) -> dict:
    return {key: value for key, value in response.items() if key != "timing_ms"}


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert all(command in out for command in ("serve", "predict", "bag"))


def test_predict_prints_what_post_grasp_answers(frame, capsys):
    meta = json.loads((frame / "meta.json").read_text())
    intrinsics = {name: meta[name] for name in ("fx", "fy", "cx", "cy")}
    code, out, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--camera-info",
                         frame / "meta.json", "--top-k", "3", "--json", "--maps")
    assert code == 0, err
    offline = json.loads(out)
    with TestClient(create_app(Settings(threads=1))) as http:
        served = http.post("/grasp", params={**intrinsics, "top_k": 3},
                           files={"rgb": (frame / "rgb.png").read_bytes(), "depth": (frame / "depth.tiff").read_bytes()})
    assert served.status_code == 200, served.text
    assert offline["grasps"] and offline["maps"]["q"], "no grasp on a real frame"
    assert without_timing(offline) == without_timing(served.json())
    box = object_region(read_depth(frame / "depth.tiff"))  # with a camera the default is roi=auto
    assert box is not None and offline["roi"] == list(box), "the frame's objects were not found"
    code, out, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--json")
    peak = json.loads(out)  # without one, roi=peak: a 224 square inside the frame, turned (rotations=auto)
    x, y, w, h = peak["roi"]
    assert code == 0 and (w, h) == (224, 224) and 0 <= x <= 640 - w and 0 <= y <= 480 - h, err
    assert peak["rotations"] == 4
    code, out, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--roi", "centre", "--json")
    assert code == 0 and json.loads(out)["roi"] == [208, 128, 224, 224], err
    code, out, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--rotations", "1", "--json")
    assert code == 0 and json.loads(out)["rotations"] == 1, err


def test_predict_with_a_distorted_camera_moves_only_the_positions(frame, tmp_path, capsys):
    meta = json.loads((frame / "meta.json").read_text())
    camera_info = {"k": [meta["fx"], 0, meta["cx"], 0, meta["fy"], meta["cy"], 0, 0, 1], "width": 640,
                   "height": 480, "distortion_model": "plumb_bob", "d": [0.12, -0.25, 0.001, 0.0005, 0.1]}
    (tmp_path / "camera_info.json").write_text(json.dumps(camera_info))
    args = ("predict", frame / "rgb.png", frame / "depth.tiff", "--json", "--camera-to-base",
            "0,-1,0,0.1,1,0,0,0.2,0,0,1,0.3,0,0,0,1")
    pinhole = json.loads(run(capsys, *args, "--fx", meta["fx"], "--fy", meta["fy"], "--cx", meta["cx"],
                             "--cy", meta["cy"])[1])["grasps"][0]
    distorted = json.loads(run(capsys, *args, "--camera-info", tmp_path / "camera_info.json")[1])["grasps"][0]
    camera = CameraModel.from_mapping(camera_info)
    assert distorted["camera"]["position"] == pytest.approx(
        camera.point(pinhole["x"], pinhole["y"], pinhole["camera"]["depth"]), abs=1e-9)
    assert distorted["camera"]["position"] != pytest.approx(pinhole["camera"]["position"], abs=1e-5)
    moved = ("camera", "base")
    assert {k: v for k, v in distorted.items() if k not in moved} == {k: v for k, v in pinhole.items() if k not in moved}
    assert distorted["base"]["position"] != pytest.approx(pinhole["base"]["position"], abs=1e-5)
    assert distorted["table"] and distorted["base"]["table_quaternion"] == pinhole["base"]["table_quaternion"]
    assert distorted["base"]["quaternion"] == pytest.approx(pinhole["base"]["quaternion"], abs=1e-12)


def test_a_folder_of_frame_pairs_gives_one_json_line_and_one_overlay_each(sample_data, tmp_path, capsys):
    folder = tmp_path / "frames"
    for name in ("ucn-000000", FRAME):  # the realcam layout: <frame>/rgb.png + <frame>/depth.tiff
        shutil.copytree(sample_data / "realcam" / name, folder / name)
    depth = cv2.imread(str(folder / FRAME / "depth.tiff"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(folder / "0001-rgb.png"), cv2.imread(str(folder / FRAME / "rgb.png")))
    cv2.imwrite(str(folder / "0001-depth.png"), np.round(depth * 1000).astype(np.uint16))  # millimetres
    (folder / "notes-rgb.png").write_bytes(b"")  # no depth beside it: not a pair
    code, out, err = run(capsys, "predict", folder, "--fx", 612.9, "--fy", 613.2, "--cx", 322.5, "--cy", 248.2,
                         "--json", "--overlay", tmp_path / "drawn")
    assert code == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert [line["rgb"] for line in lines] == [str(folder / p) for p in
                                               ("0001-rgb.png", "ucn-000000/rgb.png", f"{FRAME}/rgb.png")]
    assert all(line["result"]["grasps"][0]["camera"] for line in lines)
    # The 16-bit millimetre PNG and the float TIFF of the same frame give the same best grasp.
    assert lines[0]["result"]["grasps"][0]["x"] == pytest.approx(lines[2]["result"]["grasps"][0]["x"], abs=1.0)
    assert "3/3" in err  # the progress bar, on stderr
    drawn = sorted(p.relative_to(tmp_path / "drawn").as_posix() for p in (tmp_path / "drawn").rglob("*.png"))
    assert drawn == ["0001-overlay.png", "ucn-000000/overlay.png", f"{FRAME}/overlay.png"]
    original = cv2.imread(str(folder / "0001-rgb.png"))
    assert (cv2.imread(str(tmp_path / "drawn" / "0001-overlay.png")) != original).any()


def test_a_frame_s_own_camera_file_beside_it_wins_over_the_camera_options(sample_data, tmp_path, capsys):
    folder = tmp_path / "frames"
    for name in ("ucn-000000", FRAME):
        shutil.copytree(sample_data / "realcam" / name, folder / name)
    own = {"k": [500.0, 0, 300.0, 0, 500.0, 200.0, 0, 0, 1], "width": 640, "height": 480}
    (folder / FRAME / "camera.json").write_text(json.dumps(own))
    options = ["--fx", 612.9, "--fy", 613.2, "--cx", 322.5, "--cy", 248.2]
    code, out, err = run(capsys, "predict", folder, *options, "--json")
    assert code == 0, err
    by_frame = {Path(line["rgb"]).parent.name: line["result"]["grasps"][0] for line in map(json.loads, out.splitlines())}
    mine, other = by_frame[FRAME], by_frame["ucn-000000"]
    assert mine["camera"]["position"] == pytest.approx(
        CameraModel.from_mapping(own).point(mine["x"], mine["y"], mine["camera"]["depth"]), abs=1e-9)
    assert other["camera"]["position"] == pytest.approx(
        CameraModel(Intrinsics(612.9, 613.2, 322.5, 248.2)).point(other["x"], other["y"], other["camera"]["depth"]),
        abs=1e-9)
    (folder / FRAME / "camera.json").write_text("{not json")
    code, _, err = run(capsys, "predict", folder, "--json")
    assert code == 2 and "camera.json" in err and "Traceback" not in err


def test_text_output(frame, capsys):
    code, out, _ = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--top-k", "2")
    assert code == 0
    assert out.startswith("2 grasp(s) from cffgn-synthetic")
    assert "camera xyz" not in out  # no intrinsics given


@pytest.mark.parametrize("extra, message", [
    (["--fx", "600"], "need all of --fx --fy --cx --cy; got only fx"),
    (["--fx", "600", "--fy", "600", "--cx", "1", "--cy", "1", "--camera-info", "x.yaml"], "either --camera-info or"),
    (["--camera-info", "missing.yaml"], "no such camera file: missing.yaml"),
    (["--top-k", "0"], "top_k: Input should be greater than or equal to 1"),
    (["--roi", "1,2,3"], "roi: roi must be x,y,w,h in pixels, auto, centre or peak, got '1,2,3'"),
    (["--rotations", "2"], "rotations must be one of 1, 4 or auto, got 2"),
    (["--model", "missing.onnx"], "model file not found: missing.onnx"),
])
def test_bad_arguments_exit_2_with_one_clear_line(frame, capsys, extra, message):
    code, out, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", *extra)
    assert code == 2 and out == ""
    assert err.startswith("error: ") and message in err and "Traceback" not in err


def test_bad_camera_files_and_images_are_refused(frame, tmp_path, capsys):
    bad = tmp_path / "camera_info.yaml"
    bad.write_text("camera_matrix: {rows: 3, cols: 3, data: [600, 0, 320, 0, 600]}\n")
    code, _, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--camera-info", bad)
    assert code == 2 and f"camera file {bad}: camera matrix K must have 9 numbers (row-major 3 x 3), got 5" in err
    other_size = tmp_path / "hd.json"
    other_size.write_text(json.dumps({"k": [900, 0, 640, 0, 900, 360, 0, 0, 1], "width": 1280, "height": 720}))
    code, _, err = run(capsys, "predict", frame / "rgb.png", frame / "depth.tiff", "--camera-info", other_size)
    assert code == 2 and "camera info is for 1280 x 720 images but the image is 640 x 480" in err

    small = tmp_path / "small-depth.png"
    cv2.imwrite(str(small), np.full((100, 100), 700, np.uint16))
    code, _, err = run(capsys, "predict", frame / "rgb.png", small)
    assert code == 1 and "error: size_mismatch: rgb is 640 x 480 but depth is 100 x 100" in err
    code, _, err = run(capsys, "predict", frame / "rgb.png", tmp_path / "none.tiff")
    assert code == 2 and "no such file" in err
    code, _, err = run(capsys, "predict", tmp_path)
    assert code == 2 and "no frame pairs in" in err


def test_a_camera_model_and_plain_intrinsics_agree_without_distortion():
    assert CameraModel.from_mapping({"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}).intrinsics == Intrinsics(1, 2, 3, 4)
