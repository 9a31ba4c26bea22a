"""One POST /grasp from uploaded bytes to the response: decode, validate, predict, check, poses, maps.

With ``checks`` (the default) the runner decodes ``CHECK_CANDIDATES`` grasps (at least top_k),
``grasp.checks.rank_grasps`` puts those that pass the depth and gripper checks first, and the
first top_k are returned with their check results.

Synchronous and free of shared mutable state, so the app runs it in a worker thread and many
requests can be in flight at once.
"""
from __future__ import annotations

import base64
import time
from dataclasses import dataclass

import numpy as np

from grasp.camera import Intrinsics, camera_pose_to_base, grasp_in_camera, grasp_on_table
from grasp.checks import CheckedGrasp, GraspChecks, Gripper, SupportPlane, fit_support, rank_grasps
from grasp.constants import CROP_SIZE
from grasp.rectangle import Grasp
from grasp.region import object_region
from service.errors import unprocessable
from service.images import decode_depth, decode_raw_depth, decode_raw_rgb, decode_rgb
from service.runner import (TRAINING_PIXELS_PER_METRE, GraspRunner, Prediction, Roi, auto_size, check_depth_units,
                            network_shape, padded, training_scale, window_side)
from service.schemas import (MAX_SIZE, PEAK_LOOK_SIDE, BasePose, CameraPose, GraspCheckResults, GraspOptions,
                             GraspResponse, GraspResult, MapsResult, ModelSummary, TablePose, Timing)

CHECK_CANDIDATES = 10  # grasps the checks choose from (top_k where that is more)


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


def intrinsics_of(options: GraspOptions) -> Intrinsics | None:
    return Intrinsics(options.fx, options.fy, options.cx, options.cy) if options.has_intrinsics else None


@dataclass
class Poses:
    """A grasp's poses; each None where it cannot be had (no intrinsics, no support plane, no
    camera_to_base, no valid depth near the grasp's centre)."""

    camera: CameraPose | None = None
    table: TablePose | None = None
    base: BasePose | None = None


def _poses(grasp, depth: np.ndarray, options: GraspOptions, plane: SupportPlane | None) -> Poses:
    if not options.has_intrinsics:
        return Poses()
    intrinsics = intrinsics_of(options)
    pose = grasp_in_camera(grasp, depth, intrinsics)
    if pose is None:
        return Poses()
    poses = Poses(camera=CameraPose(position=list(pose.position), yaw=pose.yaw, quaternion=list(pose.quaternion),
                                    opening=pose.opening_m, jaw=pose.jaw_m, depth=pose.depth_m))
    on_table = None if plane is None else grasp_on_table(grasp, pose.position, intrinsics,
                                                         plane.in_camera(intrinsics)[0])
    if on_table is not None:
        poses.table = TablePose(quaternion=list(on_table.quaternion), opening=on_table.opening_m,
                                jaw=on_table.jaw_m, normal=list(on_table.normal), tilt=on_table.tilt_deg)
    transform = options.transform
    if transform is not None:
        position, quaternion = camera_pose_to_base(pose.position, pose.quaternion, transform)
        table_quaternion = None if on_table is None else camera_pose_to_base(pose.position, on_table.quaternion,
                                                                             transform)[1]
        poses.base = BasePose(position=list(position), quaternion=list(quaternion),
                              table_quaternion=None if table_quaternion is None else list(table_quaternion))
    return poses


@dataclass
class CheckedPrediction:
    """The runner's prediction, its grasps re-ranked by the checks (``checks`` None where they are off)
    and cut to top_k, the ROI and network size used, and the support plane fitted in the ROI (for the
    checks, or for the table pose with approach=table; None where neither asked for one or none was found)."""

    prediction: Prediction
    grasps: list[tuple[Grasp, GraspChecks | None]]
    roi: Roi
    size: int
    plane: SupportPlane | None = None


def network_size(options: GraspOptions, roi: Roi, depth: np.ndarray) -> int:
    size = options.size_choice
    if size == "auto":
        return auto_size(roi, depth, options.fx, MAX_SIZE)
    if size == "native":
        return min(max(roi.w, roi.h), MAX_SIZE)
    return size


@dataclass
class FirstLook:
    """roi=peak's window and what finding it cost (the first look's stage timings, ms)."""

    roi: Roi
    timing_ms: dict[str, float]


def first_look(runner: GraspRunner, rgb: np.ndarray, depth: np.ndarray, options: GraspOptions,
               gripper: Gripper) -> FirstLook:
    """roi=peak: the 224 x 224 window centred on the top grasp of one pass over the centred
    ``PEAK_LOOK_SIDE`` square at ``PEAK_LOOK_SIDE`` network pixels, with the request's checks (the
    centred window where that finds no grasp, or where the window already covers the whole image).
    Both sides are image pixels at the training's scale (``training_scale``).

    The centred 224 square cuts objects that sit off the image's middle (Cornell's lie about 65 px
    from it); the network, trained on windows centred on the objects, grasps best with the object
    in the middle of its view. One pass over a somewhat wider square finds the object; a look at
    the whole frame would also find the table's edges and the fixtures (docs/experiments.md)."""
    height, width = depth.shape
    # Both squares at the training's scale: fixed pixel sizes would zoom into frames from cameras
    # of a higher resolution than the training's.
    scale = training_scale(depth, Roi.default(width, height, PEAK_LOOK_SIDE), options.fx)
    side = window_side(scale, CROP_SIZE, depth.shape)
    window = Roi.default(width, height, side)
    if (window.w, window.h) == (width, height):
        return FirstLook(window, {})
    search = Roi.default(width, height, window_side(scale, PEAK_LOOK_SIDE, depth.shape))
    look = options.model_copy(update={"roi": ",".join(map(str, search.as_list())), "size": PEAK_LOOK_SIDE,
                                      "rotations": 1, "top_k": 1, "maps": "none"})
    found = predict_checked(runner, rgb, depth, look, gripper)
    if found.grasps:
        top = found.grasps[0][0]
        window = Roi.around(top.x, top.y, width, height, side)
    return FirstLook(window, found.prediction.timing_ms)


def request_roi(options: GraspOptions, depth: np.ndarray) -> Roi:
    """The ROI asked for (roi=peak aside: ``first_look``); with roi=auto the box around the objects, or the
    whole image where none is found; with roi=centre the centred square."""
    height, width = depth.shape
    if options.roi_is_auto:
        # With the intrinsics the box covers at least a training view's width of the table (224 px at
        # 700 px/m: 0.32 m), the context the network was trained with around small objects.
        min_side_m = CROP_SIZE / TRAINING_PIXELS_PER_METRE if options.has_intrinsics else None
        box = object_region(depth, options.fx, min_side_m)
        return Roi(*box) if box is not None else Roi(0, 0, width, height)
    box = options.roi_box
    roi = Roi(*box) if box is not None else Roi.default(width, height)
    roi.check_inside(width, height)
    return roi


def check_turns_fit(rotations, roi: Roi, size: int) -> None:
    """``rotations=4`` runs the four turns as one batch: at most the pixels of one ``MAX_SIZE`` square,
    the largest input the memory budget holds (measured, in one process: 2.0 GB peak for the four
    turns of a 2048 x 2048 input against 0.7 GB for one). ``auto`` never turns so large an input."""
    if rotations != 4:
        return
    height, width = (padded(side) for side in network_shape(roi, size))
    if 4 * height * width > MAX_SIZE ** 2:
        raise unprocessable("rotations_too_large",
                            f"rotations=4 runs the network on four turns of the roi at once: at size {size} that "
                            f"is 4 x {width} x {height} pixels, more than one {MAX_SIZE} x {MAX_SIZE} input; use a "
                            f"size of at most {MAX_SIZE // 2} or rotations=1")


def predict_checked(runner: GraspRunner, rgb: np.ndarray, depth: np.ndarray, options: GraspOptions,
                    gripper: Gripper) -> CheckedPrediction:
    """Prediction, checks and ranking of one request on decoded images (what /grasp does after decoding)."""
    check_depth_units(depth, options.depth_scale)
    look = first_look(runner, rgb, depth, options, gripper) if options.roi_is_peak else None
    start = time.perf_counter()
    roi = look.roi if look else request_roi(options, depth)
    size = network_size(options, roi, depth)
    check_turns_fit(options.rotations, roi, size)
    choosing_ms = (time.perf_counter() - start) * 1000  # roi=auto's box and size=auto: preprocessing
    candidates = max(options.top_k, CHECK_CANDIDATES) if options.checks else options.top_k
    prediction = runner.predict(rgb, depth, roi, size, candidates, with_maps=options.maps != "none",
                                rotations=options.rotations)
    prediction.timing_ms["preprocess"] += choosing_ms
    if look:  # the first look's pass counts in each stage too
        for stage, ms in look.timing_ms.items():
            prediction.timing_ms[stage] += ms
    start = time.perf_counter()
    bounds = tuple(roi.as_list())
    # The checks need the support plane, and so does the pose from above the table, which
    # approach=table asks for with the checks off too.
    wants_table = options.approach == "table" and options.has_intrinsics
    plane = fit_support(depth, bounds) if options.checks or wants_table else None
    if options.checks:
        ranked: list[CheckedGrasp] = rank_grasps(prediction.grasps, depth, options.gripper(gripper),
                                                 intrinsics_of(options), bounds=bounds, plane=plane,
                                                 approach=options.approach)
        grasps = [(c.grasp, c.checks) for c in ranked]
    else:
        grasps = [(g, None) for g in prediction.grasps]
    prediction.timing_ms["postprocess"] += (time.perf_counter() - start) * 1000
    return CheckedPrediction(prediction, grasps[:options.top_k], roi, size, plane)


def _result(grasp: Grasp, checks: GraspChecks | None, depth: np.ndarray, options: GraspOptions,
            plane: SupportPlane | None) -> GraspResult:
    poses = _poses(grasp, depth, options, plane)
    return GraspResult(
        x=grasp.x, y=grasp.y, angle=grasp.angle, length=grasp.length, width=grasp.width,
        quality=grasp.quality, corners=grasp.corners().tolist(), camera=poses.camera, table=poses.table,
        base=poses.base,
        checks=None if checks is None else GraspCheckResults(**checks.as_dict()),
        checked_ok=None if checks is None else checks.passed,
    )


def decode_images(rgb_bytes: bytes, depth_bytes: bytes, options: GraspOptions,
                  max_pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """The request's colour (uint8 RGB) and depth (float32 metres), from files or raw frames."""
    if options.rgb_encoding is None:
        rgb = decode_rgb(rgb_bytes, max_pixels)
    else:
        rgb = decode_raw_rgb(rgb_bytes, options.rgb_encoding, options.width, options.height, max_pixels)
    if options.depth_encoding is None:
        depth = decode_depth(depth_bytes, max_pixels, options.depth_scale)
    else:
        depth = decode_raw_depth(depth_bytes, options.depth_encoding, options.width, options.height, max_pixels,
                                 options.depth_scale)
    if rgb.shape[:2] != depth.shape:
        raise unprocessable(
            "size_mismatch",
            f"rgb is {rgb.shape[1]} x {rgb.shape[0]} but depth is {depth.shape[1]} x {depth.shape[0]} "
            "(width x height): they must be the same size",
        )
    return rgb, depth


def handle_grasp(runner: GraspRunner, rgb_bytes: bytes, depth_bytes: bytes, options: GraspOptions,
                 max_pixels: int, gripper: Gripper | None = None) -> GraspResponse:
    """``gripper``: the service's default gripper (the requests' overrides apply on top)."""
    start = time.perf_counter()
    rgb, depth = decode_images(rgb_bytes, depth_bytes, options, max_pixels)
    return grasp_response(runner, rgb, depth, options, gripper, start)


def grasp_response(runner: GraspRunner, rgb: np.ndarray, depth: np.ndarray, options: GraspOptions,
                   gripper: Gripper | None, start: float) -> GraspResponse:
    """The answer for decoded images; ``start``: the request's ``time.perf_counter()`` before decoding."""
    decode_ms = (time.perf_counter() - start) * 1000
    checked = predict_checked(runner, rgb, depth, options, gripper or Gripper())
    prediction = checked.prediction
    post_start = time.perf_counter()
    results = [_result(grasp, checks, depth, options, checked.plane) for grasp, checks in checked.grasps]
    maps = maps_result(prediction) if prediction.maps is not None else None
    timing = dict(prediction.timing_ms)
    timing["postprocess"] += (time.perf_counter() - post_start) * 1000
    timing["decode"] = decode_ms
    timing["total"] = (time.perf_counter() - start) * 1000
    info = runner.info
    return GraspResponse(
        grasps=results, roi=checked.roi.as_list(), size=checked.size, rotations=checked.prediction.rotations,
        maps=maps, timing_ms=Timing(**timing),
        model=ModelSummary(name=info.name, version=info.version, sha256=info.sha256),
    )
