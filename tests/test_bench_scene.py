"""The bench's camera frame: the Cornell-style scene as a z-depth camera sends it, and its upload."""
from __future__ import annotations

import numpy as np

from bench.scene import camera_frame, request_parts, synthetic_scene
from grasp.checks import fit_support
from service.pipeline import handle_grasp
from service.runner import GraspRunner
from service.schemas import GraspOptions
from service.settings import DEFAULT_MODEL, Settings


def test_the_camera_frame_is_the_scene_in_z_depth_with_its_intrinsics():
    rgb, distance = synthetic_scene()
    frame_rgb, z, k = camera_frame()
    assert np.array_equal(frame_rgb, rgb)
    valid = np.isfinite(distance) & (distance > 0)
    rows, cols = np.nonzero(valid)
    ray = np.sqrt(1 + ((cols - k.cx) / k.fx) ** 2 + ((rows - k.cy) / k.fy) ** 2)
    np.testing.assert_allclose(z[valid] * ray, distance[valid], rtol=1e-5)  # z = distance / |ray| per z
    # In z the table is a plane (1/z linear in the pixel); in distance no plane explains enough of it.
    assert fit_support(z).inlier_fraction > 0.9 and fit_support(distance) is None


def test_the_camera_upload_gets_post_grasps_defaults_for_a_camera():
    rgb, depth = synthetic_scene()
    parts = request_parts(rgb, depth, camera_frame())
    rgb_part, depth_part, params = parts["raw+camera"]
    assert {"fx", "fy", "cx", "cy"} <= set(params) and "raw+camera" not in request_parts(rgb, depth)
    runner = GraspRunner(DEFAULT_MODEL, threads=1)
    answer = handle_grasp(runner, rgb_part, depth_part, GraspOptions(maps="none", **params), Settings().max_pixels)
    centred = handle_grasp(runner, *parts["raw"][:2], GraspOptions(maps="none", roi="centre", **parts["raw"][2]),
                           Settings().max_pixels)
    assert centred.roi == [208, 128, 224, 224] and answer.roi != centred.roi  # the objects' square, not the centre
