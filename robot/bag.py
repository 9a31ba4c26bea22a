"""`cffgn bag`: grasps for every colour/depth pair of a ROS 2 bag (sqlite3 or mcap), into a new bag.

Pairs: each colour image with the depth image nearest in header stamp, within the tolerance, and the
camera info nearest in stamp. Written, per pair and at the colour image's log time (same storage as
the input): ``/cffgn/grasps`` (``geometry_msgs/msg/PoseArray``, best first, in the camera's
frame_id; see ``robot.ros_messages`` for the frame convention) and ``/cffgn/markers``
(``visualization_msgs/msg/MarkerArray``). Messages are read twice (stamps, then pixels) so that only
the frames waiting for their partner are held in memory.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from robot.ros_messages import (GRASPS_TOPIC, MARKERS_TOPIC, camera_model, detect_frame, marker_array, pose_array,
                                 rosbags_factory, stamp_ns)
from service.errors import ServiceError

TOPIC_TYPES = {"color": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image", "info": "sensor_msgs/msg/CameraInfo"}


@dataclass(frozen=True)
class FramePair:
    colour_stamp: int
    depth_stamp: int
    info_stamp: int
    log_time: int  # the colour message's time in the bag


def nearest(stamps: list[int], stamp: int) -> int | None:
    """The element of sorted ``stamps`` nearest to ``stamp`` (None for an empty list)."""
    index = bisect.bisect_left(stamps, stamp)
    candidates = stamps[max(index - 1, 0):index + 1]
    return min(candidates, key=lambda s: abs(s - stamp)) if candidates else None


def pair_frames(colour: dict[int, int], depth: list[int], info: list[int], tolerance_ns: int) -> list[FramePair]:
    """``colour``: header stamp -> log time. Each colour stamp with its nearest depth (within the tolerance)
    and camera info stamps; colour frames without a depth that near are left out."""
    depth, info = sorted(depth), sorted(info)
    pairs = []
    for stamp, log_time in sorted(colour.items()):
        depth_stamp = nearest(depth, stamp)
        if depth_stamp is None or abs(depth_stamp - stamp) > tolerance_ns:
            continue
        pairs.append(FramePair(stamp, depth_stamp, nearest(info, stamp), log_time))
    return pairs


def _connections(reader: Reader, topics: dict[str, str]) -> dict[str, object]:
    """The bag's connection of each role's topic, or ValueError naming what is missing."""
    found = {}
    available = {c.topic: c.msgtype for c in reader.connections}
    for role, topic in topics.items():
        if topic not in available:
            raise ValueError(f"topic {topic} (--{role}) is not in the bag; it has {', '.join(sorted(available))}")
        if available[topic] != TOPIC_TYPES[role]:
            raise ValueError(f"topic {topic} (--{role}) carries {available[topic]}, not {TOPIC_TYPES[role]}")
        found[role] = [c for c in reader.connections if c.topic == topic]
    return found


def _storage(path: Path) -> StoragePlugin:
    is_mcap = path.suffix == ".mcap" or any(path.glob("*.mcap"))
    return StoragePlugin.MCAP if is_mcap else StoragePlugin.SQLITE3


def detect_bag(source: Path, target: Path, detector, color: str, depth: str, info: str, top_k: int = 1,
               roi=None, tolerance_s: float = 0.02, depth_scale: float = 0.001) -> str:
    """Writes ``target``; returns a one-line summary. ValueError for a bag that cannot be processed."""
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    new = rosbags_factory(typestore)
    try:
        reader = Reader(source)
        reader.open()
    except Exception as error:  # rosbags' own errors for folders that are not bags
        raise ValueError(f"cannot open the bag {source}: {error}") from None
    try:
        roles = _connections(reader, {"color": color, "depth": depth, "info": info})
        topic_role = {c.topic: role for role, connections in roles.items() for c in connections}
        everything = [c for connections in roles.values() for c in connections]

        stamps = {"color": {}, "depth": {}, "info": {}}
        cameras = {}
        for connection, log_time, data in reader.messages(connections=everything):
            role = topic_role[connection.topic]
            message = typestore.deserialize_cdr(data, connection.msgtype)
            stamp = stamp_ns(message.header)
            stamps[role][stamp] = log_time
            if role == "info":
                cameras[stamp] = (camera_model(message), message.header.frame_id)
        if not cameras:
            raise ValueError(f"no sensor_msgs/msg/CameraInfo on {info}")
        pairs = pair_frames(stamps["color"], list(stamps["depth"]), list(cameras), round(tolerance_s * 1e9))
        if not pairs:
            raise ValueError(f"no colour image on {color} has a depth image on {depth} within "
                             f"{tolerance_s * 1000:g} ms of its stamp")

        by_colour = {p.colour_stamp: p for p in pairs}
        wanted_depth = {p.depth_stamp for p in pairs}
        waiting = {"color": {}, "depth": {}}
        written, rejected = 0, []
        writer = Writer(target, version=8, storage_plugin=_storage(source))
        with writer:
            grasps_out = writer.add_connection(GRASPS_TOPIC, "geometry_msgs/msg/PoseArray", typestore=typestore)
            markers_out = writer.add_connection(MARKERS_TOPIC, "visualization_msgs/msg/MarkerArray",
                                                typestore=typestore)
            images = roles["color"] + roles["depth"]
            for connection, _, data in reader.messages(connections=images):
                role = topic_role[connection.topic]
                message = typestore.deserialize_cdr(data, connection.msgtype)
                stamp = stamp_ns(message.header)
                if (role == "color" and stamp in by_colour) or (role == "depth" and stamp in wanted_depth):
                    waiting[role][stamp] = message
                for pair in [p for s, p in by_colour.items() if s in waiting["color"]]:
                    if pair.depth_stamp not in waiting["depth"]:
                        continue
                    colour_msg = waiting["color"].pop(pair.colour_stamp)
                    camera, info_frame = cameras[pair.info_stamp]
                    try:
                        grasps = detect_frame(detector, colour_msg, waiting["depth"][pair.depth_stamp], camera,
                                              depth_scale, roi=roi, top_k=top_k).grasps
                    except ServiceError as error:  # this frame only: it gets an empty PoseArray
                        grasps, rejected = [], rejected + [f"{pair.colour_stamp}: {error.code}: {error.detail}"]
                    frame_id = colour_msg.header.frame_id or info_frame
                    for out, message_out, msgtype in (
                            (grasps_out, pose_array(new, grasps, pair.colour_stamp, frame_id),
                             "geometry_msgs/msg/PoseArray"),
                            (markers_out, marker_array(new, grasps, pair.colour_stamp, frame_id),
                             "visualization_msgs/msg/MarkerArray")):
                        writer.write(out, pair.log_time, typestore.serialize_cdr(message_out, msgtype))
                    written += 1
                    del by_colour[pair.colour_stamp]
                # Depth frames no colour frame still waits for are done with.
                still_needed = {p.depth_stamp for p in by_colour.values()}
                waiting["depth"] = {s: m for s, m in waiting["depth"].items() if s in still_needed}
    finally:
        reader.close()
    summary = (f"{written} frame pair(s) of {len(stamps['color'])} colour image(s): {GRASPS_TOPIC} and "
               f"{MARKERS_TOPIC} written to {target}")
    return "\n".join([summary] + [f"rejected (no grasps) {line}" for line in rejected])


