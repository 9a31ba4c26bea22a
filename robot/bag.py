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
import shutil
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from grasp.checks import check_approach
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


def _index(reader: Reader, typestore, roles: dict) -> tuple[dict[int, int], list[int], dict[int, tuple]]:
    """First pass: the colour stamps (-> log time), the depth stamps, the cameras by stamp (with their frame_id)."""
    topic_role = {c.topic: role for role, connections in roles.items() for c in connections}
    colour, depth, cameras = {}, [], {}
    for connection, log_time, data in reader.messages(connections=[c for cs in roles.values() for c in cs]):
        role = topic_role[connection.topic]
        message = typestore.deserialize_cdr(data, connection.msgtype)
        stamp = stamp_ns(message.header)
        if role == "color":
            colour[stamp] = log_time
        elif role == "depth":
            depth.append(stamp)
        else:
            cameras[stamp] = (camera_model(message), message.header.frame_id)
    return colour, depth, cameras


def _synchronised(reader: Reader, typestore, roles: dict, pairs: list[FramePair]):
    """Second pass: ``(pair, colour message, depth message)`` as soon as both have been read, holding
    only the frames that still wait for their partner."""
    is_colour = {c.topic for c in roles["color"]}
    pending = {p.colour_stamp: p for p in pairs}
    waiting = {"color": {}, "depth": {}}
    for connection, _, data in reader.messages(connections=roles["color"] + roles["depth"]):
        role = "color" if connection.topic in is_colour else "depth"
        message = typestore.deserialize_cdr(data, connection.msgtype)
        stamp = stamp_ns(message.header)
        needed = {p.depth_stamp for p in pending.values()} if role == "depth" else pending
        if stamp in needed:
            waiting[role][stamp] = message
        for pair in [p for s, p in pending.items() if s in waiting["color"] and p.depth_stamp in waiting["depth"]]:
            del pending[pair.colour_stamp]
            yield pair, waiting["color"].pop(pair.colour_stamp), waiting["depth"][pair.depth_stamp]
        still_needed = {p.depth_stamp for p in pending.values()}
        waiting["depth"] = {s: m for s, m in waiting["depth"].items() if s in still_needed}


def detect_bag(source: Path, target: Path, detector, color: str, depth: str, info: str, top_k: int = 1,
               roi=None, size=None, tolerance_s: float = 0.02, depth_scale: float = 0.001, rotations=None,
               approach: str = "camera") -> str:
    """Writes ``target``; returns a summary. ValueError for a bag that cannot be processed (and no ``target``).
    ``roi``, ``size`` and ``rotations``: POST /grasp's (None: its defaults); ``approach``: the poses'
    (``robot.ros_messages``)."""
    check_approach(approach)
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    new = rosbags_factory(typestore)
    try:
        reader = Reader(source)
        reader.open()
    except Exception as error:  # rosbags' own errors for folders that are not bags
        raise ValueError(f"cannot open the bag {source}: {error}") from None
    written, rejected = 0, []
    try:
        roles = _connections(reader, {"color": color, "depth": depth, "info": info})
        colour, depth_stamps, cameras = _index(reader, typestore, roles)
        if not cameras:
            raise ValueError(f"no sensor_msgs/msg/CameraInfo on {info}")
        pairs = pair_frames(colour, depth_stamps, list(cameras), round(tolerance_s * 1e9))
        if not pairs:
            raise ValueError(f"no colour image on {color} has a depth image on {depth} within "
                             f"{tolerance_s * 1000:g} ms of its stamp")
        with Writer(target, version=8, storage_plugin=_storage(source)) as writer:
            grasps_out = writer.add_connection(GRASPS_TOPIC, "geometry_msgs/msg/PoseArray", typestore=typestore)
            markers_out = writer.add_connection(MARKERS_TOPIC, "visualization_msgs/msg/MarkerArray",
                                                typestore=typestore)
            for pair, colour_msg, depth_msg in _synchronised(reader, typestore, roles, pairs):
                camera, info_frame = cameras[pair.info_stamp]
                try:
                    grasps = detect_frame(detector, colour_msg, depth_msg, camera, depth_scale, roi=roi,
                                          top_k=top_k, size=size, rotations=rotations, approach=approach).grasps
                except ServiceError as error:  # this frame only: it gets an empty PoseArray
                    grasps = []
                    rejected.append(f"{pair.colour_stamp}: {error.code}: {error.detail}")
                frame_id = colour_msg.header.frame_id or info_frame
                poses = pose_array(new, grasps, pair.colour_stamp, frame_id, approach)
                markers = marker_array(new, grasps, pair.colour_stamp, frame_id, approach)
                writer.write(grasps_out, pair.log_time, typestore.serialize_cdr(poses, poses.__msgtype__))
                writer.write(markers_out, pair.log_time, typestore.serialize_cdr(markers, markers.__msgtype__))
                written += 1
    except ValueError:
        shutil.rmtree(target, ignore_errors=True)  # no half-written bag left behind
        raise
    finally:
        reader.close()
    summary = (f"{written} frame pair(s) of {len(colour)} colour image(s): {GRASPS_TOPIC} and "
               f"{MARKERS_TOPIC} written to {target}")
    return "\n".join([summary] + [f"rejected (no grasps) {line}" for line in rejected])
