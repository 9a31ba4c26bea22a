"""`cffgn bag` on a synthetic bag: a frame the pipeline rejects gets an empty PoseArray and the run goes
on; option values that cannot be right are refused before the bag is read."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is the [ros] extra (requirements/ros.txt)")
from rosbags.rosbag2.enums import StoragePlugin  # noqa: E402

from robot import cli  # noqa: E402
from tests.support.rosbag import image_message, read_output, write_bag  # noqa: E402
from tests.support.service import disc_scene  # noqa: E402

TOPICS = ["--color", "/camera/color/image_raw", "--depth", "/camera/aligned_depth_to_color/image_raw",
          "--info", "/camera/color/camera_info"]
META = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """Three frames of one scene; the second's depth has no valid pixel."""
    rgb, depth = disc_scene(centre=(330, 250))
    frames = [{"rgb": rgb, "meta": META, "colour_msg": lambda s: image_message(rgb, "rgb8", s),
               "depth_msg": lambda s, d=frame_depth: image_message(d, "32FC1", s)}
              for frame_depth in (depth, np.zeros_like(depth), depth)]
    path = tmp_path_factory.mktemp("bag") / "in"
    write_bag(path, frames, StoragePlugin.SQLITE3)
    return path


def test_a_rejected_frame_gets_an_empty_pose_array_and_the_run_goes_on(source, tmp_path, capsys):
    target = tmp_path / "out"
    code = cli.main(["bag", str(source), str(target), *TOPICS])
    out, err = capsys.readouterr()
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("3 frame pair(s) of 3 colour image(s)")
    assert len(lines) == 2 and lines[1].startswith("rejected (no grasps) 1700000000100000000: no_valid_depth: ")
    written = read_output(target)
    assert [len(poses.poses) > 0 for poses in written["/cffgn/grasps"]] == [True, False, True]
    assert [len(markers.markers) for markers in written["/cffgn/markers"]][1] == 1  # the DELETEALL alone


@pytest.mark.parametrize("option, value, message", [
    ("--depth-scale", "0", "error: depth_scale: Input should be greater than 0"),
    ("--depth-scale", "-1", "error: depth_scale: Input should be greater than 0"),
    ("--depth-scale", "nan", "error: depth_scale: Input should be a finite number"),
    ("--tolerance-ms", "-5", "error: --tolerance-ms must be a finite number, 0 or more, not -5"),
    ("--tolerance-ms", "nan", "error: --tolerance-ms must be a finite number, 0 or more, not nan"),
])
def test_impossible_option_values_are_refused(source, tmp_path, capsys, option, value, message):
    code = cli.main(["bag", str(source), str(tmp_path / "out"), *TOPICS, f"{option}={value}"])
    assert code == 2
    assert capsys.readouterr().err == message + "\n"
    assert not (tmp_path / "out").exists()
