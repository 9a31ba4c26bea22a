"""ROS 2 messages to and from the grasp pipeline: every piece of logic `cffgn bag` and the rclpy node share.

Nothing here imports ROS. Incoming messages are read by their fields (rosbags' and rclpy's alike);
outgoing ones are made by ``new(msgtype, **fields)``, which ``rosbags_factory`` builds on a rosbags
typestore and the node on rclpy's message classes.

Frames: every pose is in the colour camera's optical frame (the colour image's ``frame_id``, REP 103:
x right, y down, z forward). Its x axis is the opening direction (from one finger to the other);
its z axis, the approach, is the optical axis (``approach="camera"``, POST /grasp's
``camera.quaternion``) or the fitted table's normal, down onto the table (``approach="table"``, its
``table.quaternion``: for a camera that looks obliquely down; grasps without one, where no table
was found, are left out).
Poses are best first.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from grasp.camera import CameraModel
from grasp.checks import check_approach
from service.schemas import GraspResponse, GraspResult

GRASPS_TOPIC = "/cffgn/grasps"        # geometry_msgs/msg/PoseArray, best first
BEST_GRASP_TOPIC = "/cffgn/best_grasp"  # geometry_msgs/msg/PoseStamped (the node)
MARKERS_TOPIC = "/cffgn/markers"      # visualization_msgs/msg/MarkerArray
COLOUR_ENCODINGS = ("rgb8", "bgr8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
MARKER_NAMESPACE = "cffgn"
LINE_WIDTH_M = 0.003
BEST_COLOUR = (0.16, 0.78, 0.24)   # RGB 0-1: the best grasp
OTHER_COLOUR = (1.0, 0.84, 0.0)    # the others, fainter with lower quality

MessageFactory = Callable[..., object]


def stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pixels(msg, channels: int, dtype: np.dtype) -> np.ndarray:
    """The image's pixels as H x W (x channels), whatever its row padding (``step``) and byte order."""
    dtype = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = int(msg.width) * channels * dtype.itemsize
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, np.uint8)
    if int(msg.step) < row_bytes or data.size < int(msg.step) * int(msg.height):
        raise ValueError(f"{msg.encoding} image {msg.width} x {msg.height}: step {msg.step} and {data.size} bytes "
                         f"do not hold its rows of {row_bytes} bytes")
    rows = data[:int(msg.step) * int(msg.height)].reshape(int(msg.height), int(msg.step))[:, :row_bytes]
    shape = (int(msg.height), int(msg.width)) + ((channels,) if channels > 1 else ())
    return np.ascontiguousarray(rows).view(dtype).reshape(shape).astype(dtype.newbyteorder("="))


def colour_image(msg) -> np.ndarray:
    """uint8 H x W x 3 in RGB order from an rgb8 or bgr8 ``sensor_msgs/msg/Image``."""
    if msg.encoding not in COLOUR_ENCODINGS:
        raise ValueError(f"colour image encoding {msg.encoding!r} is not supported: use {' or '.join(COLOUR_ENCODINGS)}")
    pixels = _pixels(msg, 3, np.uint8)
    return pixels[:, :, ::-1].copy() if msg.encoding == "bgr8" else pixels


def depth_image(msg, depth_scale: float = 0.001) -> np.ndarray:
    """float32 metres from a 16UC1 (x ``depth_scale``: REP 118's millimetres by default) or 32FC1 image."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth image encoding {msg.encoding!r} is not supported: use 16UC1 or 32FC1")
    if msg.encoding == "32FC1":
        return _pixels(msg, 1, np.float32)
    return _pixels(msg, 1, np.uint16).astype(np.float32) * np.float32(depth_scale)


def camera_model(info) -> CameraModel:
    """The camera of a ``sensor_msgs/msg/CameraInfo`` (K, D, distortion model, size, frame_id)."""
    return CameraModel.from_camera_info(info)


def detect_frame(detector, colour_msg, depth_msg, camera: CameraModel, depth_scale: float = 0.001,
                 **options) -> GraspResponse:
    """POST /grasp's answer for one synchronised colour and depth image; ValueError for bad messages,
    ``service.errors.ServiceError`` for a frame the pipeline rejects (no valid depth in the ROI...)."""
    rgb, depth = colour_image(colour_msg), depth_image(depth_msg, depth_scale)
    if rgb.shape[:2] != depth.shape:
        raise ValueError(f"colour is {rgb.shape[1]} x {rgb.shape[0]} but depth is {depth.shape[1]} x {depth.shape[0]}: "
                         "the depth must be aligned to the colour image")
    return detector.detect(rgb, depth, camera, **options)


def header(new: MessageFactory, stamp: int, frame_id: str):
    time = new("builtin_interfaces/msg/Time", sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
    return new("std_msgs/msg/Header", stamp=time, frame_id=frame_id)


def _pose(new: MessageFactory, position, quaternion):
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion)
    return new("geometry_msgs/msg/Pose", position=new("geometry_msgs/msg/Point", x=x, y=y, z=z),
               orientation=new("geometry_msgs/msg/Quaternion", x=qx, y=qy, z=qz, w=qw))


def placed(grasps: list[GraspResult], approach: str = "camera") -> list[GraspResult]:
    """The grasps that have a pose for ``approach`` (a valid depth near their centre; for "table" a
    fitted support plane too), best first."""
    check_approach(approach)
    return [g for g in grasps if g.camera is not None and (approach == "camera" or g.table is not None)]


def gripper_pose(grasp: GraspResult, approach: str) -> tuple[list[float], list[float], float, float]:
    """Position, orientation, opening and jaw (metres) of a placed grasp for ``approach``."""
    if approach == "table":
        return grasp.camera.position, grasp.table.quaternion, grasp.table.opening, grasp.table.jaw
    return grasp.camera.position, grasp.camera.quaternion, grasp.camera.opening, grasp.camera.jaw


def pose_array(new: MessageFactory, grasps: list[GraspResult], stamp: int, frame_id: str, approach: str = "camera"):
    """``geometry_msgs/msg/PoseArray`` of the grasps in the camera's optical frame, best first."""
    poses = [_pose(new, *gripper_pose(g, approach)[:2]) for g in placed(grasps, approach)]
    return new("geometry_msgs/msg/PoseArray", header=header(new, stamp, frame_id), poses=poses)


def best_pose(new: MessageFactory, grasps: list[GraspResult], stamp: int, frame_id: str, approach: str = "camera"):
    """``geometry_msgs/msg/PoseStamped`` of the best placed grasp, or None where none has a pose."""
    grasps = placed(grasps, approach)
    if not grasps:
        return None
    return new("geometry_msgs/msg/PoseStamped", header=header(new, stamp, frame_id),
               pose=_pose(new, *gripper_pose(grasps[0], approach)[:2]))


def gripper_lines(opening: float, jaw: float) -> list[tuple[float, float, float]]:
    """LINE_LIST points in the grasp's own frame: the opening (along x) and the two jaws (along y)."""
    half_o, half_j = opening / 2, jaw / 2
    return [(-half_o, 0.0, 0.0), (half_o, 0.0, 0.0),
            (-half_o, -half_j, 0.0), (-half_o, half_j, 0.0),
            (half_o, -half_j, 0.0), (half_o, half_j, 0.0)]


def marker_array(new: MessageFactory, grasps: list[GraspResult], stamp: int, frame_id: str, approach: str = "camera"):
    """``visualization_msgs/msg/MarkerArray`` for RViz and Foxglove: a DELETEALL (the last frame's
    markers go), then each placed grasp's gripper as a LINE_LIST, the best in green."""
    head = header(new, stamp, frame_id)
    zero = new("builtin_interfaces/msg/Duration", sec=0, nanosec=0)
    markers = [_marker(new, head, zero, 0, action=3, pose=_pose(new, (0, 0, 0), (0, 0, 0, 1)), points=[],
                       colour=(0.0, 0.0, 0.0, 0.0))]
    for rank, grasp in enumerate(placed(grasps, approach)):
        colour = (*BEST_COLOUR, 1.0) if rank == 0 else (*OTHER_COLOUR, 0.3 + 0.7 * float(grasp.quality))
        position, quaternion, opening, jaw = gripper_pose(grasp, approach)
        points = [new("geometry_msgs/msg/Point", x=x, y=y, z=z) for x, y, z in gripper_lines(opening, jaw)]
        markers.append(_marker(new, head, zero, rank, action=0, pose=_pose(new, position, quaternion),
                               points=points, colour=colour))
    return new("visualization_msgs/msg/MarkerArray", markers=markers)


def _marker(new: MessageFactory, head, lifetime, marker_id: int, action: int, pose, points, colour):
    r, g, b, a = (float(c) for c in colour)
    return new("visualization_msgs/msg/Marker", header=head, ns=MARKER_NAMESPACE, id=marker_id, type=5,  # LINE_LIST
               action=action, pose=pose, scale=new("geometry_msgs/msg/Vector3", x=LINE_WIDTH_M, y=0.0, z=0.0),
               color=new("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=a), lifetime=lifetime, frame_locked=False,
               points=points)


def rosbags_factory(typestore) -> MessageFactory:
    """``new(msgtype, **fields)`` on a rosbags typestore, whose messages need every field: the
    Marker fields the conversions leave alone get their empty values here (rclpy gives them itself)."""
    types = typestore.types

    def new(msgtype: str, **fields):
        if msgtype == "visualization_msgs/msg/Marker":
            empty_header = header(new, 0, "")
            fields = {"colors": [], "texture_resource": "", "uv_coordinates": [], "text": "", "mesh_resource": "",
                      "mesh_use_embedded_materials": False,
                      "texture": types["sensor_msgs/msg/CompressedImage"](header=empty_header, format="",
                                                                          data=np.zeros(0, np.uint8)),
                      "mesh_file": types["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                      **fields}
        return types[msgtype](**fields)

    return new
