"""The ROS 2 node (rclpy; Humble or Jazzy): colour, aligned depth and camera info in, grasps out.

    python -m robot.node --ros-args -p color_topic:=/camera/color/image_raw \\
        -p depth_topic:=/camera/aligned_depth_to_color/image_raw -p info_topic:=/camera/color/camera_info

Subscribes with approximate time synchronisation (``slop`` seconds) and publishes, per frame,
``/cffgn/grasps`` (PoseArray, best first), ``/cffgn/best_grasp`` (PoseStamped, when a grasp has a
pose) and ``/cffgn/markers`` (MarkerArray), in the colour camera's frame. A thin shell: every
conversion is a function of ``robot.ros_messages``, tested without ROS; rclpy is imported only
when the node starts.
"""
from __future__ import annotations

import importlib
import sys

from grasp.checks import check_approach
from robot.ros_messages import (BEST_GRASP_TOPIC, GRASPS_TOPIC, MARKERS_TOPIC, best_pose, camera_model, detect_frame,
                                marker_array, pose_array, stamp_ns)

# Parameter -> default. 0 / "" keep the service's own default (CFFGN_* environment variables).
PARAMETERS = {
    "color_topic": "/camera/color/image_raw",
    "depth_topic": "/camera/aligned_depth_to_color/image_raw",
    "info_topic": "/camera/color/camera_info",
    "model": "",
    "top_k": 3,
    # A camera stream sends whole frames: by default the network sees the square around the objects
    # found in the depth, scaled by the camera_info's intrinsics to the training views' pixels per metre.
    "roi": "auto",                 # x,y,w,h in pixels, "auto", "peak" or "centre" (docs/service.md)
    "size": "auto",                # the ROI's longer side at the network (e.g. "224"), "native" or "auto"
                                   # (a string parameter, so that all three can be set)
    "rotations": "auto",           # "1", "4" or "auto" (4 for network inputs up to 256 x 256 pixels)
    "depth_scale": 0.001,          # metres per unit of 16UC1 depth (REP 118: millimetres)
    "checks": True,
    "gripper_max_opening": 0.0,    # metres
    "gripper_finger_width": 0.0,
    "gripper_finger_depth": 0.0,
    "approach": "camera",          # the poses' z axis, and the pose the checks judge: "camera" (the
                                   # optical axis) or "table" (down onto the fitted table: for a camera
                                   # that looks obliquely down)
    "slop": 0.02,                  # seconds between colour and depth stamps
    "queue_size": 10,
}
GRIPPER = ("gripper_max_opening", "gripper_finger_width", "gripper_finger_depth")


def message_class(msgtype: str):
    """The installed ROS 2 message class of ``package/msg/Name``."""
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def rclpy_factory(msgtype: str, **fields):
    """``new(msgtype, **fields)`` for ``robot.ros_messages``; rclpy fills the fields left out."""
    return message_class(msgtype)(**fields)


def _choice(value) -> int | str:
    """224 for "224"; words ("native", "auto") as they are (GraspOptions says what is wrong with anything else)."""
    text = str(value).strip()
    return int(text) if text.isdigit() else text


def detection_options(values: dict) -> dict:
    """The node's parameters as ``Detector.detect`` options."""
    options = {"top_k": int(values["top_k"]), "size": _choice(values["size"]), "checks": bool(values["checks"]),
               "rotations": _choice(values["rotations"]), "roi": values["roi"] or None,
               "approach": values["approach"]}
    options.update({name: float(values[name]) for name in GRIPPER if float(values[name]) > 0})
    return options


def main(argv=None) -> int:
    import message_filters
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from robot.detect import Detector
    from service.errors import ServiceError

    rclpy.init(args=argv)
    node = Node("cffgn")
    values = {name: node.declare_parameter(name, default).value for name, default in PARAMETERS.items()}
    approach = check_approach(values["approach"])
    detector = Detector(values["model"] or None)
    options = detection_options(values)
    publishers = {key: node.create_publisher(message_class(msgtype), topic, 10) for key, msgtype, topic in (
        ("grasps", "geometry_msgs/msg/PoseArray", GRASPS_TOPIC),
        ("best", "geometry_msgs/msg/PoseStamped", BEST_GRASP_TOPIC),
        ("markers", "visualization_msgs/msg/MarkerArray", MARKERS_TOPIC))}

    def on_frame(colour, depth, info):
        stamp, frame_id = stamp_ns(colour.header), colour.header.frame_id or info.header.frame_id
        try:
            grasps = detect_frame(detector, colour, depth, camera_model(info), values["depth_scale"], **options).grasps
        except (ValueError, ServiceError) as error:  # this frame only; the next may be fine
            node.get_logger().warning(f"no grasps for this frame: {error}", throttle_duration_sec=5.0)
            grasps = []
        publishers["grasps"].publish(pose_array(rclpy_factory, grasps, stamp, frame_id, approach))
        publishers["markers"].publish(marker_array(rclpy_factory, grasps, stamp, frame_id, approach))
        best = best_pose(rclpy_factory, grasps, stamp, frame_id, approach)
        if best is not None:
            publishers["best"].publish(best)

    subscribers = [message_filters.Subscriber(node, kind, values[topic], qos_profile=qos_profile_sensor_data)
                   for kind, topic in ((Image, "color_topic"), (Image, "depth_topic"), (CameraInfo, "info_topic"))]
    sync = message_filters.ApproximateTimeSynchronizer(subscribers, int(values["queue_size"]), float(values["slop"]))
    sync.registerCallback(on_frame)
    node.get_logger().info(f"cffgn: {values['color_topic']} + {values['depth_topic']} -> {GRASPS_TOPIC}")
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
