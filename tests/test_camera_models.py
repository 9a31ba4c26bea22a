"""Camera models as drivers describe them: ROS CameraInfo (K, D, plumb_bob / rational_polynomial /
equidistant), RealSense rs.intrinsics, and the point in metres of a distorted pixel."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from grasp.camera import CameraModel, Intrinsics

K = Intrinsics(fx=615.0, fy=612.0, cx=322.5, cy=241.0)
MATRIX = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]])
POINTS = np.array([[0.12, -0.08, 0.75], [-0.2, 0.15, 0.9], [0.0, 0.0, 0.6], [0.25, 0.18, 0.8]])
PLUMB_BOB = (-0.28, 0.09, 0.0012, -0.0008, -0.015)
RATIONAL = (0.4, -0.2, 0.001, -0.0015, 0.05, 0.7, -0.1, 0.08)
FISHEYE = (0.12, -0.03, 0.004, -0.001)


def projected(points: np.ndarray, coefficients, fisheye: bool = False) -> np.ndarray:
    """OpenCV's own forward model: where the camera images each point (pixels)."""
    zero = np.zeros(3)
    if fisheye:
        out, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, MATRIX, np.array(coefficients))
    else:
        out, _ = cv2.projectPoints(points, zero, zero, MATRIX, np.array(coefficients))
    return out.reshape(-1, 2)


@pytest.mark.parametrize("model, coefficients", [("plumb_bob", PLUMB_BOB), ("rational_polynomial", RATIONAL),
                                                 ("equidistant", FISHEYE)])
def test_a_distorted_pixel_gives_back_the_point_the_camera_imaged(model, coefficients):
    camera = CameraModel(K, model, coefficients)
    pixels = projected(POINTS, coefficients, fisheye=model == "equidistant")
    for (u, v), point in zip(pixels, POINTS):
        assert np.allclose(camera.point(u, v, point[2]), point, atol=1e-6)
    # The pinhole formula alone misses the off-centre points by millimetres to centimetres.
    pinhole = CameraModel(K)
    misses = [np.linalg.norm(np.subtract(pinhole.point(u, v, p[2]), p)) for (u, v), p in zip(pixels, POINTS)]
    assert max(misses) > 0.003


def test_inverse_brown_conrady_applies_its_coefficients_to_the_distorted_pixel():
    # librealsense's model: undistorted = Brown-Conrady(distorted), i.e. OpenCV's forward formula
    # evaluated at the distorted normalised point.
    coefficients = (0.05, -0.02, 0.001, 0.002, 0.004)
    camera = CameraModel(K, "inverse_brown_conrady", coefficients)
    pixels = np.array([[100.0, 60.0], [500.0, 420.0], [322.5, 241.0]])
    distorted = np.column_stack(((pixels[:, 0] - K.cx) / K.fx, (pixels[:, 1] - K.cy) / K.fy, np.ones(3)))
    expected, _ = cv2.projectPoints(distorted, np.zeros(3), np.zeros(3), np.eye(3), np.array(coefficients))
    assert np.allclose(camera.normalised(pixels), expected.reshape(-1, 2), atol=1e-12)


def test_zero_coefficients_are_the_pinhole_model():
    camera = CameraModel(K, "plumb_bob", (0, 0, 0, 0, 0))
    assert not camera.distorted
    assert camera.point(422.5, 141.0, 2.0) == pytest.approx((100 * 2 / K.fx, -100 * 2 / K.fy, 2.0))


CALIBRATION_YAML = """\
image_width: 640
image_height: 480
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [615.0, 0.0, 322.5, 0.0, 612.0, 241.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28, 0.09, 0.0012, -0.0008, -0.015]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [600.0, 0.0, 320.0, 0.0, 0.0, 600.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def test_camera_info_files_in_the_forms_drivers_write(tmp_path):
    (tmp_path / "calibration.yaml").write_text(CALIBRATION_YAML)
    from_yaml = CameraModel.from_file(tmp_path / "calibration.yaml")
    assert (from_yaml.intrinsics, from_yaml.distortion_model, from_yaml.coefficients) == (K, "plumb_bob", PLUMB_BOB)
    assert (from_yaml.width, from_yaml.height, from_yaml.frame_id) == (640, 480, "")  # camera_name is no frame

    message = {"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "camera_color_optical_frame"},
               "height": 480, "width": 640, "distortion_model": "rational_polynomial", "d": list(RATIONAL),
               "k": [615.0, 0, 322.5, 0, 612.0, 241.0, 0, 0, 1], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
               "p": [615.0, 0, 322.5, 0, 0, 612.0, 241.0, 0, 0, 0, 1, 0]}
    (tmp_path / "camera_info.json").write_text(json.dumps(message))
    from_json = CameraModel.from_file(tmp_path / "camera_info.json")
    assert (from_json.intrinsics, from_json.coefficients, from_json.frame_id) == (K, RATIONAL,
                                                                                  "camera_color_optical_frame")

    realsense = {"width": 640, "height": 480, "ppx": 322.5, "ppy": 241.0, "fx": 615.0, "fy": 612.0,
                 "model": "distortion.kannala_brandt4", "coeffs": [*FISHEYE, 0.0]}
    (tmp_path / "realsense.json").write_text(json.dumps(realsense))
    from_realsense = CameraModel.from_file(tmp_path / "realsense.json")
    assert (from_realsense.distortion_model, from_realsense.coefficients) == ("equidistant", FISHEYE)

    (tmp_path / "plain.json").write_text(json.dumps({"fx": 615.0, "fy": 612.0, "cx": 322.5, "cy": 241.0}))
    assert CameraModel.from_file(tmp_path / "plain.json") == CameraModel(K)


class RealSenseIntrinsics:
    """The attributes of pyrealsense2's rs.intrinsics (whose model prints as distortion.<name>)."""

    width, height, ppx, ppy, fx, fy = 640, 480, 322.5, 241.0, 615.0, 612.0
    model = "distortion.inverse_brown_conrady"
    coeffs = [0.0, 0.0, 0.0, 0.0, 0.0]


def test_realsense_intrinsics_object():
    camera = CameraModel.from_realsense(RealSenseIntrinsics())
    assert camera == CameraModel(K, width=640, height=480)  # its usual colour stream: no distortion


@pytest.mark.parametrize("text, message", [
    ("camera_matrix: {data: [1, 2, 3]}", "camera matrix K must have 9 numbers"),
    ("camera_matrix: {data: [600, 0, 320, 0, 600, 240, 0, 0, 2]}", "must be [fx 0 cx; 0 fy cy; 0 0 1]"),
    ("k: [600, 0, 320, 0, 600, 240, 0, 0, 1]\ndistortion_model: plumb_bob\nd: [0.1, 0.2]",
     "plumb_bob takes 4 or 5 coefficients, got 2"),
    ("k: [600, 0, 320, 0, 600, 240, 0, 0, 1]\ndistortion_model: fov\nd: [0.9]", "unsupported distortion model 'fov'"),
    ("k: [-600, 0, 320, 0, 600, 240, 0, 0, 1]", "focal lengths must be > 0"),
    ("k: [600, 0, 320, 0, 600, 240, 0, 0, 1]\nd: [0.1, .nan, 0, 0, 0]", "distortion coefficients must be finite"),
    ("k: [600, 0, x, 0, 600, 240, 0, 0, 1]", "camera matrix K must be numbers"),
    ("k: [600, 0, 320, 0, 600, 240, 0, 0, 1]\nwidth: 640.5", "camera width must be a whole number"),
    ("ppx: 320\nppy: 240\nfx: 600\nfy: 600\nmodel: distortion.modified_brown_conrady\ncoeffs: [0.1, 0, 0, 0, 0]",
     "'distortion.modified_brown_conrady' cannot be undone per pixel"),
    ("ppx: 320\nfx: 600", "RealSense intrinsics need fx, fy, ppx, ppy; missing fy, ppy"),
    ("focal: 600", "camera description not recognised"),
    ("- 1\n- 2", "must be a mapping of fields, got list"),
    ("camera_matrix: [unclosed", "is not valid YAML"),
])
def test_bad_camera_files_say_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "camera_info.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        CameraModel.from_file(path)
    assert message in str(error.value)
    assert str(path) in str(error.value)


def test_unreadable_or_malformed_json_camera_files(tmp_path):
    with pytest.raises(ValueError, match="cannot read camera file"):
        CameraModel.from_file(tmp_path / "missing.yaml")
    (tmp_path / "camera.json").write_text("{\"k\": [1, 2,")
    with pytest.raises(ValueError, match="is not valid JSON"):
        CameraModel.from_file(tmp_path / "camera.json")


def test_a_camera_for_another_image_size_is_refused():
    camera = CameraModel(K, width=1280, height=720)
    camera.check_image_size(1280, 720)
    with pytest.raises(ValueError, match="for 1280 x 720 images but the image is 640 x 480"):
        camera.check_image_size(640, 480)
    CameraModel(K).check_image_size(640, 480)  # no size given: nothing to check


def test_realsense_models_without_coefficients_are_pinholes_whatever_their_name():
    fields = {"fx": 615.0, "fy": 612.0, "ppx": 322.5, "ppy": 241.0, "coeffs": [0, 0, 0, 0, 0]}
    for model in ("distortion.modified_brown_conrady", "distortion.ftheta", "brown_conrady", None):
        assert CameraModel.from_realsense({**fields, "model": model}) == CameraModel(K)
