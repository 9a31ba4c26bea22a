"""Request and response models of the HTTP API (they also write the OpenAPI spec)."""
from __future__ import annotations

import re
from dataclasses import replace
from typing import Annotated, Literal, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from grasp.camera import check_rigid_transform
from grasp.checks import APPROACHES, Gripper
from grasp.constants import CROP_SIZE, DEFAULT_DEPTH_SCALE
from grasp.imageio import RAW_DEPTH_ENCODINGS, RAW_RGB_ENCODINGS
from grasp.rotations import ROTATION_CHOICES
from service.settings import gripper_field

MapsChoice = Literal["none", "float16-base64"]  # the maps parameter: left out, or this encoding
MAPS_CHOICES = get_args(MapsChoice)
MAPS_ENCODING = MAPS_CHOICES[1]
ROI_AUTO = "auto"  # the roi value that has the service find the objects in the depth (grasp.region)
ROI_CENTRE = "centre"  # the centred 224 x 224 square
ROI_PEAK = "peak"  # the 224 x 224 square around a first look's top grasp (the default without intrinsics)
# roi=peak's first look: one pass over the centred square of this side, wider than the 224 window, to
# find the object to centre the window on (fixed before it was measured: docs/experiments.md).
PEAK_LOOK_SIDE = 320
ROI_PATTERN = r"^\s*(auto|centre|peak|\d{1,6}\s*,\s*\d{1,6}\s*,\s*\d{1,6}\s*,\s*\d{1,6})\s*$"
# The pattern is for the spec's readers; parse_roi checks it and says in words what it accepts.
RoiString = Annotated[str, Field(json_schema_extra={"pattern": ROI_PATTERN})]
SizeChoice = Literal["auto", "native"]
MAX_SIZE = 2048
# Focal lengths in pixels: below this a pose (pixels * metres / fx) can overflow to infinity.
MIN_FOCAL = 1e-6


def _numbers(value, count: int, name: str) -> list[float]:
    """A list of ``count`` finite numbers from a JSON list or a comma-separated string."""
    if isinstance(value, str):
        parts = [p for p in value.replace(";", ",").split(",") if p.strip()]
        try:
            numbers = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{name} must be {count} comma-separated numbers, got {value!r}") from None
    else:
        try:
            numbers = [float(v) for v in value]
        except OverflowError:  # an integer like 10**400 has no float
            raise ValueError(f"{name} must contain finite numbers only") from None
    if len(numbers) != count:
        raise ValueError(f"{name} must have {count} numbers, got {len(numbers)}")
    if not all(np.isfinite(numbers)):
        raise ValueError(f"{name} must contain finite numbers only")
    return numbers


def is_auto_roi(value) -> bool:
    return isinstance(value, str) and value.strip() == ROI_AUTO


def is_peak_roi(value) -> bool:
    return isinstance(value, str) and value.strip() == ROI_PEAK


def is_named_roi(value) -> bool:
    return isinstance(value, str) and value.strip() in (ROI_AUTO, ROI_CENTRE, ROI_PEAK)


def parse_roi(value) -> tuple[int, int, int, int] | None:
    """The box of an ``x,y,w,h`` roi; None for no roi, ``auto``, ``centre`` and ``peak`` (chosen per image)."""
    if value is None or is_named_roi(value):
        return None
    if isinstance(value, str) and not re.fullmatch(ROI_PATTERN, value):  # say what is accepted, not the regex
        raise ValueError(f"roi must be x,y,w,h in pixels, {ROI_AUTO}, {ROI_CENTRE} or {ROI_PEAK}, got {value!r}")
    numbers = _numbers(value, 4, "roi")
    if any(n != int(n) or n < 0 for n in numbers):
        raise ValueError(f"roi must be 4 non-negative integers x,y,w,h, got {numbers}")
    x, y, w, h = (int(n) for n in numbers)
    if w == 0 or h == 0:
        raise ValueError("roi width and height must be positive")
    return x, y, w, h


def parse_transform(value) -> np.ndarray | None:
    """A 4 x 4 rigid camera-to-base transform from 16 row-major numbers."""
    if value is None:
        return None
    matrix = np.array(_numbers(value, 16, "camera_to_base"), dtype=np.float64).reshape(4, 4)
    return check_rigid_transform(matrix)


class GraspParameters(BaseModel):
    """The parameters of POST /grasp, each checked on its own: what the query string must be by itself
    (a JSON body's fields may complete it, so the rules between parameters wait for GraspOptions)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    roi: RoiString | None = Field(
        None, examples=["208,128,224,224", ROI_AUTO, ROI_PEAK, ROI_CENTRE],
        description="x,y,w,h in pixels of the image as sent. 'auto': the square around the objects standing on "
                    "the support plane, found in the depth (objects touching the image's border are left out), or "
                    "the whole image where none is found. 'peak': the 224 x 224 square centred on the top grasp of "
                    f"a first, one-pass look at the centred {PEAK_LOOK_SIDE} x {PEAK_LOOK_SIDE} square (the centred "
                    "square where that finds none; both sides are for images up to 640 pixels wide, scaled by the "
                    "width over 640 for wider ones, and with the intrinsics set by the depth at the training's "
                    "~700 pixels per metre). 'centre': the centred 224 x 224 square. Default: 'auto' with "
                    "the intrinsics (fx, fy, cx, cy), 'peak' without. The response's roi says which square was used.",
    )
    size: Annotated[int, Field(ge=32, le=MAX_SIZE, multiple_of=32)] | SizeChoice | None = Field(
        None, examples=[CROP_SIZE, "native", "auto"],
        description="The ROI's longer side is scaled to this many pixels (aspect kept). 'native': the ROI at the "
                    "image's own resolution, not resized (scaled down only where its longer side exceeds the "
                    "largest size). 'auto' (needs the intrinsics): the size at which the ROI's median depth has "
                    "the ~700 pixels per metre the network was trained at, a multiple of 32 within the limits. "
                    "Default: with roi=auto, 'auto' given the intrinsics and 'native' without; else 224.")
    top_k: int = Field(1, ge=1, le=50, description="How many grasps to return at most, best first.")
    maps: MapsChoice = Field(
        MAPS_ENCODING, description="'none' to leave the maps out of the response.")
    depth_scale: float = Field(DEFAULT_DEPTH_SCALE, gt=0, le=1000,
                               description="Metres per unit of integer depth (16-bit PNG, uint16 .npy/TIFF).")
    fx: float | None = Field(None, ge=MIN_FOCAL, description="Focal length in pixels (x), of the image as sent.")
    fy: float | None = Field(None, ge=MIN_FOCAL, description="Focal length in pixels (y).")
    cx: float | None = Field(None, ge=-1e6, le=1e6, description="Principal point, pixels (x).")
    cy: float | None = Field(None, ge=-1e6, le=1e6, description="Principal point, pixels (y).")
    camera_to_base: str | None = Field(
        None, examples=["1,0,0,0.5,0,1,0,0,0,0,1,0.8,0,0,0,1"],
        description="16 comma-separated numbers, the row-major 4 x 4 camera-to-robot-base transform "
                    "(needs the intrinsics).",
    )
    rgb_encoding: Literal[tuple(RAW_RGB_ENCODINGS)] | None = Field(
        None, description="Send the colour part as raw pixels, row-major, as in a ROS sensor_msgs/Image: rgb8 or "
                          "bgr8 (3 bytes a pixel); needs width and height. Unset: a PNG or JPEG file.")
    depth_encoding: Literal[tuple(RAW_DEPTH_ENCODINGS)] | None = Field(
        None, description="Send the depth part as raw pixels, row-major, little-endian: 16UC1 (uint16 times "
                          "depth_scale) or 32FC1 (float32 metres); needs width and height. Unset: a depth file.")
    width: int | None = Field(None, ge=1, le=1_000_000, description="Columns of the raw frame(s).")
    height: int | None = Field(None, ge=1, le=1_000_000, description="Rows of the raw frame(s).")
    rotations: int | Literal["auto"] = Field(
        "auto", examples=["auto", 1, 4],
        description="4: run the network on the ROI turned by 0, 90, 180 and 270 degrees and average its maps "
                    "(four network passes, about 4x the time; more correct top grasps on ROIs around the "
                    "objects, fewer on whole frames: see the model card); a grasp's quality is then the mean Q "
                    "times how well the four views agree on its angle (1: all the same). "
                    "1: the ROI as it is, the fastest. 'auto': 4 where the network input is at most "
                    "256 x 256 pixels (the default ROI, windows around objects), else 1. The response's "
                    "rotations says which ran.")
    checks: bool = Field(
        True, description="Check candidate grasps against the depth and the gripper and return those that pass "
                          "first (see GraspResult.checks); false: the network's ranking alone.")
    approach: Literal[tuple(APPROACHES)] = Field(
        "camera", description="The pose the checks judge (needs the intrinsics): 'camera', turned about the "
                              "optical axis (camera.opening, length * z / fx; heights along the optical axis); "
                              "'table', coming down along the fitted table's normal (table.opening, measured in "
                              "the table's plane: longer for an opening along a tilted camera's tilt; heights "
                              "above the table). A grasp wider than the gripper is narrowed in that pose's "
                              "metres. With checks=false, 'table' still fits the table for the grasps' table "
                              "poses.")
    gripper_max_opening: float | None = gripper_field(
        "max_opening", None, description="The gripper's largest opening, metres (default from the service's "
                                         "CFFGN_GRIPPER_MAX_OPENING; checked only with the intrinsics).")
    gripper_finger_width: float | None = gripper_field(
        "finger_width", None, description="Finger extent across the opening axis, metres (default "
                                          "CFFGN_GRIPPER_FINGER_WIDTH; without intrinsics the jaw size is used).")
    gripper_finger_depth: float | None = gripper_field(
        "finger_depth", None, description="How far below the object's top the fingertips must reach, metres "
                                          "(default CFFGN_GRIPPER_FINGER_DEPTH).")

    @model_validator(mode="before")
    @classmethod
    def _no_booleans_for_numbers(cls, data):
        # JSON true would pass as 1 (pydantic's lax bool -> int): top_k=true is a mistake, not 1.
        if isinstance(data, dict):
            for name, value in data.items():
                field = cls.model_fields.get(name)
                if isinstance(value, bool) and field is not None and field.annotation is not bool:
                    raise ValueError(f"{name} must be a number or a string, not {str(value).lower()}")
        return data

    @field_validator("roi")
    @classmethod
    def _roi(cls, value):
        parse_roi(value)
        return value

    @field_validator("rotations")
    @classmethod
    def _rotations(cls, value):
        if value != "auto" and value not in ROTATION_CHOICES:
            raise ValueError(f"rotations must be one of {', '.join(map(str, ROTATION_CHOICES))} or auto, got {value!r}")
        return value

    @field_validator("camera_to_base")
    @classmethod
    def _transform(cls, value):
        parse_transform(value)
        return value


class GraspOptions(GraspParameters):
    """The parameters of POST /grasp, complete: the query string (multipart uploads) or the query
    string and the JSON body's fields merged, the body's winning."""

    @model_validator(mode="after")
    def _camera(self):
        given = [name for name in ("fx", "fy", "cx", "cy") if getattr(self, name) is not None]
        if given and len(given) != 4:
            raise ValueError(f"camera intrinsics need all of fx, fy, cx, cy; got only {', '.join(given)}")
        if self.camera_to_base is not None and not given:
            raise ValueError("camera_to_base needs the camera intrinsics fx, fy, cx, cy")
        if self.size == "auto" and not given:
            raise ValueError("size=auto needs the camera intrinsics fx, fy, cx, cy (it scales by metres)")
        raw = self.rgb_encoding is not None or self.depth_encoding is not None
        if raw and (self.width is None or self.height is None):
            raise ValueError("raw frames (rgb_encoding or depth_encoding) need both width and height")
        if not raw and (self.width is not None or self.height is not None):
            raise ValueError("width and height describe raw frames: set rgb_encoding and/or depth_encoding too")
        return self

    @property
    def roi_box(self) -> tuple[int, int, int, int] | None:
        return parse_roi(self.roi)

    @property
    def roi_is_auto(self) -> bool:
        """roi=auto, asked for or the default with the intrinsics (which give the objects' scale too)."""
        return is_auto_roi(self.roi) if self.roi is not None else self.has_intrinsics

    @property
    def roi_is_peak(self) -> bool:
        """roi=peak, asked for or the default without the intrinsics."""
        return is_peak_roi(self.roi) if self.roi is not None else not self.has_intrinsics

    @property
    def size_choice(self) -> int | str:
        """size, its default resolved: with roi=auto (the default one or asked for) auto given the
        intrinsics, else native (the box keeps the camera's scale: resized to 224, measured worse on
        real frames and Cornell alike), and 224 for every other roi."""
        if self.size is not None:
            return self.size
        if self.roi_is_auto:
            return "auto" if self.has_intrinsics else "native"
        return CROP_SIZE

    @property
    def transform(self) -> np.ndarray | None:
        return parse_transform(self.camera_to_base)

    @property
    def has_intrinsics(self) -> bool:
        return self.fx is not None

    def gripper(self, default: Gripper) -> Gripper:
        """``default`` (the service's) with this request's overrides."""
        overrides = {name: getattr(self, f"gripper_{name}") for name in ("max_opening", "finger_width", "finger_depth")}
        return replace(default, **{name: value for name, value in overrides.items() if value is not None})


class GraspJSONRequest(GraspOptions):
    """POST /grasp with a JSON body: both images base64-encoded, the parameters as fields."""

    rgb: str = Field(description="Base64 of the PNG or JPEG colour image (8-bit, 3 channels), or of the raw "
                                 "pixels with rgb_encoding.")
    depth: str = Field(description="Base64 of the depth: 16-bit PNG, float32 TIFF (metres) or .npy, or of the raw "
                                   "pixels with depth_encoding.")
    roi: RoiString | Annotated[list[Annotated[int, Field(ge=0)]],
                                                          Field(min_length=4, max_length=4)] | None = Field(
        None, examples=[[208, 128, 224, 224], ROI_AUTO],
        description="[x, y, w, h] (or 'x,y,w,h') in pixels of the image as sent, 'auto', 'peak' or 'centre' (see the "
                    "query parameter).")
    camera_to_base: str | Annotated[list[float], Field(min_length=16, max_length=16)] | None = Field(
        None, description="16 numbers, the row-major 4 x 4 camera-to-robot-base transform.")


class CameraPose(BaseModel):
    position: list[float] = Field(description="x, y, z in metres in the camera's optical frame (x right, y down, z forward).")
    yaw: float = Field(description="Rotation about the optical z axis that turns +x onto the opening axis, "
                                   "radians (= -angle: the image angle is counter-clockwise as seen).")
    quaternion: list[float] = Field(description="That rotation as x, y, z, w.")
    opening: float = Field(description="Gripper opening in metres.")
    jaw: float = Field(description="Jaw size in metres.")
    depth: float = Field(description="The robust depth (metres) the position was computed from.")


class TablePose(BaseModel):
    """The grasp taken from above the table (the fitted support plane), optical frame."""

    quaternion: list[float] = Field(description="Orientation x, y, z, w: z along -normal (the approach, down onto "
                                                "the table), x the opening direction in the table's plane. "
                                                "camera.quaternion turns about the optical axis instead, which is "
                                                "the approach only for a camera looking straight down.")
    opening: float = Field(description="Gripper opening in metres, measured where the rays through the opening "
                                       "line's ends meet the plane through the grasp's centre parallel to the "
                                       "table (camera.opening, length * z / fx, is about cos(tilt) of it for an "
                                       "opening along the tilt, less where the rays graze the table).")
    jaw: float = Field(description="Jaw size in metres, on the same plane: the jaw line's extent along the "
                                   "pose's y axis (square to the opening on the table).")
    normal: list[float] = Field(description="The table's unit normal, pointing at the camera.")
    tilt: float = Field(description="Degrees between the optical axis and the normal (0: looking straight down).")


class BasePose(BaseModel):
    position: list[float] = Field(description="x, y, z in metres in the robot's base frame.")
    quaternion: list[float] = Field(description="Orientation x, y, z, w in the robot's base frame.")
    table_quaternion: list[float] | None = Field(None, description="table.quaternion in the robot's base frame.")


class GraspCheckResults(BaseModel):
    """true: passed; false: failed; null: not checked. Heights are along the optical axis (metres), or
    above the table with approach=table."""

    support: bool | None = Field(description="A support plane (the table) was fitted to the depth in the ROI.")
    on_object: bool | None = Field(description="The centre stands at least 5 mm above the support, and no finger "
                                               "hangs beyond the support's edge (more than 3 cm below it: the "
                                               "centre is then the table's rim); null without a support plane.")
    opening: bool | None = Field(description="The opening in metres (length * z / fx; table.opening with "
                                             "approach=table) is within (0, "
                                             "gripper_max_opening]; a prediction wider than that is narrowed to "
                                             "it first (length and width in proportion), and fingers_clear says "
                                             "whether the object fits; null without the intrinsics.")
    fingers_clear: bool | None = Field(
        description="At both finger positions the surface is low enough for the fingertips to reach "
                    "gripper_finger_depth below the object's top (or just above the support): no finger lands "
                    "on the object or on another one. With approach=table each finger is followed down "
                    "along the table's normal. Without intrinsics the finger footprint is in pixels "
                    "(the jaw size).")
    in_image: bool | None = Field(description="The rectangle, fingers included, lies inside the ROI.")


class GraspResult(BaseModel):
    x: float = Field(description="Centre column, pixels of the image as sent.")
    y: float = Field(description="Centre row, pixels of the image as sent.")
    angle: float = Field(description="Opening axis, radians in [-pi/2, pi/2), counter-clockwise as seen.")
    length: float = Field(description="Gripper opening, pixels.")
    width: float = Field(description="Jaw size, pixels.")
    quality: float = Field(description="Grasp quality in [0, 1].")
    corners: list[list[float]] = Field(description="The rectangle's 4 corners [x, y]; corner 0 -> 1 is the opening axis.")
    camera: CameraPose | None = Field(None, description="With intrinsics: the grasp in the camera frame.")
    table: TablePose | None = Field(None, description="With intrinsics and a support plane (fitted with the checks on, "
                                                      "or with approach=table): the grasp from above the table; "
                                                      "null where a ray through its ends misses the table.")
    base: BasePose | None = Field(None, description="With camera_to_base: the grasp in the robot's base frame.")
    checks: GraspCheckResults | None = Field(None, description="The depth checks (null with checks=false).")
    checked_ok: bool | None = Field(
        None, description="No check failed (null with checks=false). Grasps that pass come first, each group "
                          "best quality first.")


class MapsResult(BaseModel):
    encoding: str = Field(MAPS_ENCODING, description="Base64 of little-endian float16 values, row-major.")
    dtype: str = "<f2"
    shape: list[int] = Field(description="[rows, columns] of each map (the ROI at network resolution).")
    roi: list[int] = Field(description="[x, y, w, h] the maps cover, in pixels of the image as sent.")
    scale: list[float] = Field(description="Map pixels per image pixel, [x, y].")
    q: str = Field(description="Smoothed grasp quality in [0, 1].")
    angle: str = Field(description="Grasp angle, radians.")
    width: str = Field(description="Gripper opening in pixels of the image as sent.")


class Timing(BaseModel):
    """Milliseconds of each stage of one request (the stages the metrics and the bench report)."""

    decode: float
    preprocess: float
    inference: float
    postprocess: float
    total: float


STAGES = tuple(Timing.model_fields)


class ModelSummary(BaseModel):
    name: str
    version: str
    sha256: str = Field(description="sha256 of the ONNX file the service loaded.")


class GraspResponse(BaseModel):
    grasps: list[GraspResult] = Field(description="Best first; empty when no grasp is above the quality threshold.")
    roi: list[int] = Field(description="[x, y, w, h] the network saw, in pixels of the image as sent (the chosen "
                                       "one with roi=auto and roi=peak).")
    size: int = Field(description="The network size the ROI was scaled to (the chosen one with size=auto or native).")
    rotations: int = Field(description="The quarter turns the maps were averaged over, 1 or 4 (the chosen one "
                                       "with rotations=auto).")
    maps: MapsResult | None
    timing_ms: Timing
    model: ModelSummary


class TensorDescription(BaseModel):
    name: str
    shape: list[str]
    type: str


class ModelDetails(ModelSummary):
    metadata: dict[str, str] = Field(description="The ONNX model's metadata properties.")
    inputs: list[TensorDescription]
    outputs: list[TensorDescription]


class ErrorResponse(BaseModel):
    error: str = Field(description="A stable machine-readable code, e.g. 'size_mismatch'.")
    detail: str = Field(description="What is wrong, for a person.")


# Every error of the service's own routes, for the OpenAPI spec.
ERROR_RESPONSES = {
    status: {"model": ErrorResponse, "description": description}
    for status, description in [
        (400, "Malformed request: missing part, undecodable or truncated image, bad base64 or JSON."),
        (401, "Missing or wrong API key (only when the service has one)."),
        (408, "The request body stopped arriving for longer than the read timeout."),
        (413, "Body over the size limit, or an image over the pixel limit."),
        (415, "Unsupported content type or image format."),
        (422, "Invalid parameter, wrong channels or bit depth, size mismatch, ROI outside the image, no valid depth."),
        (503, "The model is not loaded yet, or the service is busy (see Retry-After)."),
    ]
}


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Readiness(BaseModel):
    ready: bool
    model: str | None = None
