"""One POST /grasp from uploaded bytes to the response: decode, validate, predict, poses, maps.

Synchronous and free of shared mutable state, so the app runs it in a worker thread and many
requests can be in flight at once.
"""
from __future__ import annotations

import base64
import time

import numpy as np

from grasp.camera import Intrinsics, camera_pose_to_base, grasp_in_camera
from service.errors import unprocessable
from service.images import decode_depth, decode_rgb
from service.runner import GraspRunner, Prediction, Roi
from service.schemas import (BasePose, CameraPose, GraspOptions, GraspResponse, GraspResult, MapsResult,
                             ModelSummary, Timing)


def encode_map(values: np.ndarray) -> str:
    """Base64 of the little-endian float16 values, row-major (numpy: ``frombuffer(b64decode(s), '<f2')``)."""
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f2").tobytes()).decode("ascii")


def maps_result(prediction: Prediction) -> MapsResult:
    q, angle, length_px = prediction.maps
    # The opening map in pixels of the image as sent, like the grasps' lengths.
    image_length = length_px / float(np.mean(prediction.scale))
    return MapsResult(
        shape=list(q.shape), roi=prediction.roi.as_list(), scale=[float(s) for s in prediction.scale],
        q=encode_map(q), angle=encode_map(angle), width=encode_map(image_length),
    )


def _poses(grasp, depth: np.ndarray, options: GraspOptions) -> tuple[CameraPose | None, BasePose | None]:
    """The grasp in the camera frame (with intrinsics) and the base frame (with camera_to_base);
    None where there is no valid depth near the grasp's centre."""
    if not options.has_intrinsics:
        return None, None
    intrinsics = Intrinsics(options.fx, options.fy, options.cx, options.cy)
    pose = grasp_in_camera(grasp, depth, intrinsics)
    if pose is None:
        return None, None
    camera = CameraPose(position=list(pose.position), yaw=pose.yaw, quaternion=list(pose.quaternion),
                        opening=pose.opening_m, jaw=pose.jaw_m, depth=pose.depth_m)
    transform = options.transform
    if transform is None:
        return camera, None
    position, quaternion = camera_pose_to_base(pose.position, pose.quaternion, transform)
    return camera, BasePose(position=list(position), quaternion=list(quaternion))


def handle_grasp(runner: GraspRunner, rgb_bytes: bytes, depth_bytes: bytes, options: GraspOptions,
                 max_pixels: int) -> GraspResponse:
    start = time.perf_counter()
    rgb = decode_rgb(rgb_bytes, max_pixels)
    depth = decode_depth(depth_bytes, max_pixels, options.depth_scale)
    if rgb.shape[:2] != depth.shape:
        raise unprocessable(
            "size_mismatch",
            f"rgb is {rgb.shape[1]} x {rgb.shape[0]} but depth is {depth.shape[1]} x {depth.shape[0]} "
            "(width x height): they must be the same size",
        )
    decode_ms = (time.perf_counter() - start) * 1000

    height, width = depth.shape
    box = options.roi_box
    roi = Roi(*box) if box is not None else Roi.default(width, height)
    roi.check_inside(width, height)
    prediction = runner.predict(rgb, depth, roi, options.size, options.top_k, with_maps=options.maps != "none")

    post_start = time.perf_counter()
    results = []
    for grasp in prediction.grasps:
        camera, base = _poses(grasp, depth, options)
        results.append(GraspResult(
            x=grasp.x, y=grasp.y, angle=grasp.angle, length=grasp.length, width=grasp.width,
            quality=grasp.quality, corners=grasp.corners().tolist(), camera=camera, base=base,
        ))
    maps = maps_result(prediction) if prediction.maps is not None else None
    timing = dict(prediction.timing_ms)
    timing["postprocess"] += (time.perf_counter() - post_start) * 1000
    timing["decode"] = decode_ms
    timing["total"] = (time.perf_counter() - start) * 1000
    info = runner.info
    return GraspResponse(
        grasps=results, maps=maps, timing_ms=Timing(**timing),
        model=ModelSummary(name=info.name, version=info.version, sha256=info.sha256),
    )
