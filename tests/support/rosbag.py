"""ROS 2 bags for the tests, written with rosbags from real camera frames (no tests here)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags is the [ros] extra (requirements/ros.txt)")
from rosbags.rosbag2 import Reader, Writer  # noqa: E402
from rosbags.rosbag2.enums import StoragePlugin  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
T = TYPESTORE.types
FRAMES = ("ucn-000000", "ucn-000003", "gqcnn-single_object-primesense-2")
FRAME_ID = "camera_color_optical_frame"


def _header(stamp_ns: int, frame_id: str = FRAME_ID):
    time = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def image_message(pixels: np.ndarray, encoding: str, stamp_ns: int, pad: int = 0):
    """An Image with ``pad`` bytes of padding at the end of each row (drivers may add some)."""
    rows = pixels.reshape(pixels.shape[0], -1).view(np.uint8)
    padded = np.concatenate([rows, np.zeros((rows.shape[0], pad), np.uint8)], axis=1)
    return T["sensor_msgs/msg/Image"](header=_header(stamp_ns), height=pixels.shape[0], width=pixels.shape[1],
                                      encoding=encoding, is_bigendian=0, step=padded.shape[1],
                                      data=padded.ravel())


def camera_info(meta: dict, shape, stamp_ns: int):
    k = np.array([meta["fx"], 0, meta["cx"], 0, meta["fy"], meta["cy"], 0, 0, 1], np.float64)
    p = np.array([meta["fx"], 0, meta["cx"], 0, 0, meta["fy"], meta["cy"], 0, 0, 0, 1, 0], np.float64)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T["sensor_msgs/msg/CameraInfo"](header=_header(stamp_ns), height=shape[0], width=shape[1],
                                           distortion_model="plumb_bob", d=np.zeros(5), k=k,
                                           r=np.eye(3).ravel(), p=p, binning_x=0, binning_y=0, roi=roi)


def write_bag(path: Path, frames: list[dict], storage: StoragePlugin) -> None:
    """One colour, depth and camera info message per frame; depth 5 ms after colour, as drivers stamp."""
    with Writer(path, version=8, storage_plugin=storage) as writer:
        topics = {name: writer.add_connection(topic, msgtype, typestore=TYPESTORE) for name, topic, msgtype in (
            ("color", "/camera/color/image_raw", "sensor_msgs/msg/Image"),
            ("depth", "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
            ("info", "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"))}
        for index, frame in enumerate(frames):
            stamp = 1_700_000_000_000_000_000 + index * 100_000_000
            messages = (("color", frame["colour_msg"](stamp)), ("depth", frame["depth_msg"](stamp + 5_000_000)),
                        ("info", camera_info(frame["meta"], frame["rgb"].shape, stamp)))
            for offset, (name, message) in enumerate(messages):
                writer.write(topics[name], stamp + offset, TYPESTORE.serialize_cdr(message, message.__msgtype__))


@pytest.fixture(scope="module")
def frames(sample_data, tmp_path_factory):
    """Three real frames, each with the files `cffgn predict` reads and the messages of the bag:
    rgb8 + 32FC1 (the float TIFF), bgr8 + 16UC1 millimetres (and the same millimetres as a 16-bit PNG)."""
    folder = tmp_path_factory.mktemp("frames")
    out = []
    for index, name in enumerate(FRAMES):
        source = sample_data / "realcam" / name
        meta = json.loads((source / "meta.json").read_text())
        bgr = cv2.imread(str(source / "rgb.png"), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        depth_m = cv2.imread(str(source / "depth.tiff"), cv2.IMREAD_UNCHANGED).astype(np.float32)
        (folder / f"{name}.json").write_text(json.dumps(meta))
        if index % 2 == 0:
            depth_file = source / "depth.tiff"
            colour_msg = (lambda s, rgb=rgb: image_message(rgb, "rgb8", s))
            depth_msg = (lambda s, d=depth_m: image_message(d, "32FC1", s, pad=8))
        else:
            millimetres = np.round(depth_m * 1000).astype(np.uint16)
            depth_file = folder / f"{name}-depth.png"
            cv2.imwrite(str(depth_file), millimetres)
            colour_msg = (lambda s, bgr=bgr: image_message(bgr, "bgr8", s, pad=4))
            depth_msg = (lambda s, d=millimetres: image_message(d, "16UC1", s))
        out.append({"name": name, "rgb_file": source / "rgb.png", "depth_file": depth_file,
                    "meta_file": folder / f"{name}.json", "meta": meta, "rgb": rgb,
                    "colour_msg": colour_msg, "depth_msg": depth_msg})
    return out


def read_output(path: Path) -> dict[str, list]:
    found = {}
    with Reader(path) as reader:
        for connection, _, data in reader.messages():
            found.setdefault(connection.topic, []).append(TYPESTORE.deserialize_cdr(data, connection.msgtype))
    return found
