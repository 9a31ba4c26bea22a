"""POST /grasp in this process: the service's own pipeline on one onnxruntime session, no server.

The answer is the service's ``GraspResponse``, with the camera model's lens distortion applied to
the poses exactly as the SDK applies it (``service.client.with_camera_model``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import ValidationError

from grasp.camera import CameraModel
from service.client import as_camera, checked_frames, grasp_params, raw_frames, with_camera_model
from service.errors import unprocessable, validation_message
from service.images import read_header
from service.pipeline import handle_grasp
from service.runner import GraspRunner, PredictionError
from service.schemas import GraspOptions, GraspResponse
from service.settings import Settings


def grasp_options(camera: CameraModel | None, roi=None, top_k: int = 1, camera_to_base=None, **params) -> GraspOptions:
    """POST /grasp's options, or ValueError saying which parameter is wrong."""
    try:
        return GraspOptions(**grasp_params(camera, roi, top_k, camera_to_base, **params))
    except ValidationError as error:
        raise ValueError(validation_message(error.errors(), "parameters")) from None


class Detector:
    """The shipped model (or ``model_path``) with the service's settings from the environment."""

    def __init__(self, model_path: Path | str | None = None, settings: Settings | None = None):
        self.settings = settings or Settings.from_env()
        self.runner = GraspRunner(model_path or self.settings.model_path, self.settings.threads)

    def detect_files(self, rgb: bytes, depth: bytes, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
                     **params) -> GraspResponse:
        """Encoded files as POST /grasp takes them; ``service.errors.ServiceError`` for what it rejects."""
        camera = as_camera(camera)
        if camera is not None:
            header = read_header(rgb, "rgb")
            camera.check_image_size(header.width, header.height)
        return self._run(rgb, depth, camera, grasp_options(camera, roi, top_k, camera_to_base, **params), camera_to_base)

    def detect(self, rgb: np.ndarray, depth: np.ndarray, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
               **params) -> GraspResponse:
        """``rgb`` uint8 H x W x 3 (RGB order), ``depth`` float metres or uint16 (x depth_scale)."""
        rgb, depth = checked_frames(rgb, depth)
        camera = as_camera(camera)
        if camera is not None:
            camera.check_image_size(rgb.shape[1], rgb.shape[0])
        # The arrays go in as raw frames: encoding them as files only for the pipeline to decode costs
        # more than the network on every frame of a bag or a ROS topic.
        rgb_bytes, depth_bytes, raw_params = raw_frames(rgb, depth)
        options = grasp_options(camera, roi, top_k, camera_to_base, **{**params, **raw_params})
        return self._run(rgb_bytes, depth_bytes, camera, options, camera_to_base)

    def _run(self, rgb: bytes, depth: bytes, camera: CameraModel | None, options: GraspOptions,
             camera_to_base) -> GraspResponse:
        try:
            response = handle_grasp(self.runner, rgb, depth, options, self.settings.max_pixels, self.settings.gripper)
        except PredictionError as error:  # the frame's fault (no valid depth, ROI): the app's 422, not a bad argument
            raise unprocessable(error.code, error.detail) from None
        return with_camera_model(response, camera, camera_to_base)
