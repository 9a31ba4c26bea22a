"""`cffgn bag` on ROS 2 bags written here with rosbags from real camera frames, and the ROS message
conversions the bag tool and the rclpy node share."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tests.support.paths import REPO_ROOT

rosbags = pytest.importorskip("rosbags", reason="rosbags is the [ros] extra (requirements/ros.txt)")
from rosbags.rosbag2.enums import StoragePlugin  # noqa: E402

from robot import cli  # noqa: E402
from robot.bag import FramePair, pair_frames  # noqa: E402
from robot.node import PARAMETERS, detection_options  # noqa: E402
from robot.ros_messages import colour_image, depth_image, gripper_lines, placed  # noqa: E402
from service.schemas import GraspOptions  # noqa: E402
from tests.support.rosbag import (FRAME_ID, T, TYPESTORE, frames, image_message, read_output,  # noqa: E402, F401
                                  write_bag)

def predicted_poses(frame, capsys, *options: str) -> list[list[float]]:
    """`cffgn predict --json` on the frame's files: each grasp's camera position and quaternion."""
    code = cli.main(["predict", str(frame["rgb_file"]), str(frame["depth_file"]), "--camera-info",
                     str(frame["meta_file"]), "--top-k", "3", "--json", *options])
    out = capsys.readouterr().out
    assert code == 0, out
    return [g["camera"]["position"] + g["camera"]["quaternion"] for g in json.loads(out)["grasps"] if g["camera"]]


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=["sqlite3", "mcap"])
def test_bag_poses_are_those_of_cffgn_predict_on_the_same_frames(frames, storage, tmp_path, capsys):
    source, target = tmp_path / "in", tmp_path / "out"
    write_bag(source, frames, storage)
    code = cli.main(["bag", str(source), str(target), "--color", "/camera/color/image_raw",
                     "--depth", "/camera/aligned_depth_to_color/image_raw", "--info", "/camera/color/camera_info",
                     "--top-k", "3"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert out.startswith("3 frame pair(s) of 3 colour image(s)")
    written = read_output(target)
    assert len(written["/cffgn/grasps"]) == len(written["/cffgn/markers"]) == 3
    assert any(target.glob("*.mcap" if storage == StoragePlugin.MCAP else "*.db3"))
    for index, (frame, poses, markers) in enumerate(zip(frames, written["/cffgn/grasps"], written["/cffgn/markers"])):
        expected = predicted_poses(frame, capsys)
        assert expected, f"{frame['name']}: predict placed no grasp"
        assert poses.header.frame_id == FRAME_ID
        assert poses.header.stamp.nanosec == index * 100_000_000  # the colour image's stamp
        got = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
                p.orientation.w] for p in poses.poses]
        np.testing.assert_allclose(got, expected, atol=1e-6, err_msg=frame["name"])
        assert markers.markers[0].action == 3  # DELETEALL, then one LINE_LIST per grasp
        assert [m.action for m in markers.markers[1:]] == [0] * len(got)
        assert markers.markers[1].pose.position.z == pytest.approx(got[0][2])


def test_bag_takes_the_roi_and_size_of_cffgn_predict(frames, tmp_path, capsys):
    options = ("--roi", "centre", "--size", "native")  # not the default with the camera (auto, auto)
    write_bag(tmp_path / "in", frames[:1], StoragePlugin.SQLITE3)
    code = cli.main(["bag", str(tmp_path / "in"), str(tmp_path / "out"), "--color", "/camera/color/image_raw",
                     "--depth", "/camera/aligned_depth_to_color/image_raw", "--info", "/camera/color/camera_info",
                     "--top-k", "3", *options])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    poses = read_output(tmp_path / "out")["/cffgn/grasps"][0].poses
    got = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
            p.orientation.w] for p in poses]
    expected = predicted_poses(frames[0], capsys, *options)
    assert expected != predicted_poses(frames[0], capsys)  # the options change the answer
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_bag_with_the_table_approach_has_the_table_poses_of_cffgn_predict(frames, tmp_path, capsys):
    write_bag(tmp_path / "in", frames[:1], StoragePlugin.SQLITE3)
    code = cli.main(["bag", str(tmp_path / "in"), str(tmp_path / "out"), "--color", "/camera/color/image_raw",
                     "--depth", "/camera/aligned_depth_to_color/image_raw", "--info", "/camera/color/camera_info",
                     "--top-k", "3", "--approach", "table"])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    written = read_output(tmp_path / "out")
    poses, markers = written["/cffgn/grasps"][0].poses, written["/cffgn/markers"][0].markers
    code = cli.main(["predict", str(frames[0]["rgb_file"]), str(frames[0]["depth_file"]), "--camera-info",
                     str(frames[0]["meta_file"]), "--top-k", "3", "--json", "--approach", "table"])
    grasps = [g for g in json.loads(capsys.readouterr().out)["grasps"] if g["table"]]
    assert code == 0 and grasps, "predict gave no grasp with a table pose"
    got = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
            p.orientation.w] for p in poses]
    np.testing.assert_allclose(got, [g["camera"]["position"] + g["table"]["quaternion"] for g in grasps], atol=1e-6)
    assert got[0][3:] != pytest.approx(grasps[0]["camera"]["quaternion"], abs=1e-3)  # the camera looks obliquely
    opening_line = markers[1].points[:2]
    assert math.dist(*([q.x, q.y, q.z] for q in opening_line)) == pytest.approx(grasps[0]["table"]["opening"])
    with pytest.raises(ValueError, match="approach must be one of camera, table"):
        placed([], "sideways")


def test_bag_with_a_missing_topic_says_which(frames, tmp_path, capsys):
    source = tmp_path / "in"
    write_bag(source, frames[:1], StoragePlugin.SQLITE3)
    code = cli.main(["bag", str(source), str(tmp_path / "out"), "--color", "/camera/color/image_raw",
                     "--depth", "/camera/depth/image_rect_raw", "--info", "/camera/color/camera_info"])
    err = capsys.readouterr().err
    assert code == 2
    assert "topic /camera/depth/image_rect_raw (--depth) is not in the bag" in err
    assert "/camera/aligned_depth_to_color/image_raw" in err  # what it has instead
    assert not (tmp_path / "out").exists()


def test_frames_pair_by_nearest_stamp_within_the_tolerance():
    ms = 1_000_000
    colour = {0: 10, 100 * ms: 11, 200 * ms: 12}  # header stamp -> log time
    pairs = pair_frames(colour, depth=[199 * ms, 5 * ms, 130 * ms], info=[0, 150 * ms], tolerance_ns=20 * ms)
    assert pairs == [FramePair(0, 5 * ms, 0, 10), FramePair(200 * ms, 199 * ms, 150 * ms, 12)]  # 100 ms: none near
    assert pair_frames(colour, depth=[], info=[0], tolerance_ns=20 * ms) == []


def test_a_folder_that_is_not_a_bag_is_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code = cli.main(["bag", str(tmp_path / "empty"), str(tmp_path / "out"), "--color", "/c", "--depth", "/d",
                     "--info", "/i"])
    assert code == 2 and f"error: cannot open the bag {tmp_path / 'empty'}" in capsys.readouterr().err


def test_image_conversion_undoes_row_padding_and_byte_order():
    pixels = np.arange(6 * 5 * 3, dtype=np.uint8).reshape(6, 5, 3)
    assert np.array_equal(colour_image(image_message(pixels, "rgb8", 0, pad=3)), pixels)
    assert np.array_equal(colour_image(image_message(pixels, "bgr8", 0, pad=1)), pixels[:, :, ::-1])
    millimetres = (np.arange(30, dtype=np.uint16) * 37).reshape(6, 5)
    big = image_message(millimetres.astype(">u2"), "16UC1", 0, pad=2)
    big.is_bigendian = 1
    np.testing.assert_allclose(depth_image(big), millimetres * 0.001, rtol=1e-6)
    with pytest.raises(ValueError, match="'mono8' is not supported"):
        colour_image(image_message(pixels[:, :, 0].copy(), "mono8", 0))
    short = image_message(pixels, "rgb8", 0)
    short.step = 10
    with pytest.raises(ValueError, match="step 10"):
        colour_image(short)


def test_gripper_marker_lines_span_the_opening_and_the_jaws():
    points = np.array(gripper_lines(0.08, 0.02))
    assert math.isclose(np.linalg.norm(points[1] - points[0]), 0.08)
    assert np.allclose(points[[2, 4], 0], [-0.04, 0.04]) and np.allclose(points[[3, 5], 1] - points[[2, 4], 1], 0.02)


def test_the_node_module_imports_without_ros_and_maps_its_parameters():
    probe = "import sys, robot.node; assert 'rclpy' not in sys.modules and 'message_filters' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", probe], cwd=REPO_ROOT).returncode == 0
    options = detection_options({**PARAMETERS, "roi": "100,80,300,300", "size": "224", "gripper_max_opening": 0.06,
                                 "top_k": 2, "approach": "table"})
    assert options == {"top_k": 2, "size": 224, "checks": True, "rotations": "auto", "roi": "100,80,300,300",
                       "gripper_max_opening": 0.06, "approach": "table"}
    assert detection_options(PARAMETERS) == {"top_k": 3, "size": "auto", "checks": True, "rotations": "auto",
                                             "roi": "auto", "approach": "camera"}
    assert GraspOptions(**detection_options({**PARAMETERS, "size": "224", "rotations": "4"})).rotations == 4
    assert detection_options({**PARAMETERS, "roi": ""})["roi"] is None  # "": the service's default ROI
    assert GraspOptions(**detection_options({**PARAMETERS, "size": " 320 "})).size == 320


def test_a_bag_with_unsupported_images_says_so_and_leaves_no_output(frames, tmp_path, capsys):
    mono = dict(frames[0], colour_msg=lambda s: image_message(frames[0]["rgb"][:, :, 0].copy(), "mono8", s))
    write_bag(tmp_path / "in", [mono], StoragePlugin.SQLITE3)
    code = cli.main(["bag", str(tmp_path / "in"), str(tmp_path / "out"), "--color", "/camera/color/image_raw",
                     "--depth", "/camera/aligned_depth_to_color/image_raw", "--info", "/camera/color/camera_info"])
    assert code == 2 and "colour image encoding 'mono8' is not supported: use rgb8 or bgr8" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
