"""The model runner: one onnxruntime session (CPU), the ROI/size handling around it, decoding.

A request's region of interest (ROI, in pixels of the image as sent) is cropped at native
resolution, resized so that its longer side is ``size`` (aspect kept), turned into the network
input by ``grasp.inputs.make_input`` (the function training uses), zero-padded to multiples of 32
(zero is the mean of every normalised channel) and run. The maps are cropped back to the unpadded
region, decoded by ``grasp.maps.decode``, and the grasps mapped back through the resize and the
crop into the image's own pixels.

Where the network's input ends (the image's border, where the ROI touches it, and the zero
padding) its convolutions see a step that real scenes do not have, and Q can peak there off every
object. Q is therefore suppressed in a band of ``EDGE_MARGIN`` pixels (at the 224 training size;
proportional at other sizes) along those edges, and no returned grasp has its centre in the band.
ROI edges inside the image keep their grasps: the scene goes on beyond them.

``auto_size`` picks the network size from the intrinsics and the depth so that the objects have
the pixels per metre the network was trained at (``TRAINING_PIXELS_PER_METRE``).
"""
from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

from grasp.constants import CROP_SIZE, DECODE_MIN_DISTANCE, DECODE_THRESHOLD, SIZE_MULTIPLE, WIDTH_SCALE
from grasp.inputs import hole_mask, make_input
from grasp.maps import MAP_NAMES, GraspMaps, SmoothedMaps, decode, smooth
from grasp.rectangle import Grasp
from grasp.rotations import auto_rotations, average, turned, turns_for, unturned

EDGE_MARGIN = 8  # network pixels at CROP_SIZE where no grasp centre may lie (see the module docstring)
# The shipped model's training views: synthetic Cornell-style cameras (fx 540-620 px, the objects
# 0.7-1.25 m away: about 595 px/m, the median) zoomed by the augmentation's 85 % crop (1 / 0.85):
# about 700 px/m at the objects (tests/test_synthetic.py recomputes it from the generator).
TRAINING_PIXELS_PER_METRE = 700.0
# The width of the frames the shipped model was trained on (Cornell's, and the generator's cameras,
# whose fx scales with the width). Without intrinsics a frame is taken to have their field of view.
TRAINING_FRAME_WIDTH = 640


class PredictionError(ValueError):
    """A request the model cannot run as asked (the ROI, the size, the depth): the client's to fix.
    ``code`` is stable and machine-readable; the app answers it as a 422."""

    def __init__(self, code: str, detail: str):
        super().__init__(detail)
        self.code = code
        self.detail = detail


def no_valid_depth(roi: "Roi") -> PredictionError:
    return PredictionError("no_valid_depth", f"depth has no valid pixel (> 0 and finite) inside roi {roi.as_list()}")


# Metres at which a camera over a table sees its scene (the median of a frame's valid depth); outside
# them the depth is in other units: millimetres sent as floats, or integers with a wrong depth_scale.
# The network, the ROI, the size and the checks would all run on it without a sign of trouble.
PLAUSIBLE_DEPTH_M = (0.02, 20.0)
DEPTH_SAMPLE_STEP = 16  # every 16th pixel of every 16th row is enough for a median (1200 of a VGA frame)


def check_depth_units(depth: np.ndarray, depth_scale: float) -> None:
    """PredictionError ``implausible_depth`` where the median valid depth is outside ``PLAUSIBLE_DEPTH_M``
    (a depth without valid pixels is left to the ROI's own error)."""
    sample = depth[::DEPTH_SAMPLE_STEP, ::DEPTH_SAMPLE_STEP]
    valid = sample[~hole_mask(sample)]
    if valid.size < 16:  # sparse depth: the sample may miss it
        valid = depth[~hole_mask(depth)]
    if valid.size == 0:
        return
    median, (low, high) = float(np.median(valid)), PLAUSIBLE_DEPTH_M
    if not low <= median <= high:
        raise PredictionError(
            "implausible_depth",
            f"the depth's valid pixels have a median of {median:.4g} m, outside the {low}-{high} m at which a "
            f"camera over a table sees its scene: float depth must be in metres, and integer depth is multiplied "
            f"by depth_scale (this request's: {depth_scale:g} m per unit); millimetres sent as floats, or the "
            "wrong depth_scale?")


@dataclass(frozen=True)
class Roi:
    """A rectangle of the image as sent: top-left corner (x, y), width w and height h, in pixels."""

    x: int
    y: int
    w: int
    h: int

    @classmethod
    def default(cls, width: int, height: int, side: int = CROP_SIZE) -> "Roi":
        """The centred ``side`` x ``side`` square (clipped to the image where it is smaller)."""
        w, h = min(side, width), min(side, height)
        return cls((width - w) // 2, (height - h) // 2, w, h)

    @classmethod
    def around(cls, x: float, y: float, width: int, height: int, side: int = CROP_SIZE) -> "Roi":
        """The ``side`` x ``side`` square centred on (x, y), shifted to lie inside the image (and clipped
        to it where it is smaller)."""
        w, h = min(side, width), min(side, height)
        return cls(int(round(min(max(x - w / 2, 0), width - w))), int(round(min(max(y - h / 2, 0), height - h))), w, h)

    def check_inside(self, width: int, height: int) -> None:
        if self.w <= 0 or self.h <= 0:
            raise PredictionError("invalid_roi", f"roi {self.as_list()} must have a positive width and height")
        if self.x < 0 or self.y < 0 or self.x + self.w > width or self.y + self.h > height:
            raise PredictionError(
                "invalid_roi",
                f"roi {self.as_list()} (x, y, w, h) does not lie inside the {width} x {height} image",
            )

    def as_list(self) -> list[int]:
        return [self.x, self.y, self.w, self.h]


@dataclass(frozen=True)
class ModelInfo:
    name: str
    version: str
    sha256: str
    metadata: dict[str, str]
    inputs: list[dict]
    outputs: list[dict]


@dataclass
class Prediction:
    """Grasps in the image's own pixels, the smoothed maps over the ROI (network resolution) and timings."""

    grasps: list[Grasp]
    maps: SmoothedMaps | None  # None unless asked for
    roi: Roi
    scale: tuple[float, float]  # network pixels per image pixel, (x, y)
    timing_ms: dict[str, float] = field(default_factory=dict)
    rotations: int = 1  # the quarter turns the maps were averaged over (1 or 4)


def network_shape(roi: Roi, size: int) -> tuple[int, int]:
    """(height, width) the ROI is resized to: longer side ``size``, aspect kept (at least 1 pixel)."""
    factor = size / max(roi.w, roi.h)
    return max(1, round(roi.h * factor)), max(1, round(roi.w * factor))


def padded(length: int) -> int:
    return int(math.ceil(length / SIZE_MULTIPLE) * SIZE_MULTIPLE)


def back_to_image(roi: Roi, scale: tuple[float, float]) -> np.ndarray:
    """2 x 3 affine from network pixels to image pixels (cv2.resize's pixel-centre convention)."""
    sx, sy = scale
    return np.array([[1 / sx, 0.0, roi.x + 0.5 / sx - 0.5], [0.0, 1 / sy, roi.y + 0.5 / sy - 0.5]])


def median_depth(depth: np.ndarray, roi: Roi) -> float | None:
    """The median of ``roi``'s valid depth (metres); None where it has none."""
    crop = depth[roi.y:roi.y + roi.h, roi.x:roi.x + roi.w]
    valid = crop[~hole_mask(crop)]
    return float(np.median(valid)) if valid.size else None


def auto_size(roi: Roi, depth: np.ndarray, fx: float, largest: int) -> int:
    """The network size giving the ROI's median depth ``TRAINING_PIXELS_PER_METRE``, a multiple of
    ``SIZE_MULTIPLE`` in ``[SIZE_MULTIPLE, largest]``."""
    z = median_depth(depth, roi)
    if z is None:
        raise no_valid_depth(roi)
    metres_per_pixel = z / fx
    wanted = max(roi.w, roi.h) * metres_per_pixel * TRAINING_PIXELS_PER_METRE
    # Clamped before rounding: an absurd fx makes ``wanted`` 0 or infinite.
    steps = min(max(wanted / SIZE_MULTIPLE, 1.0), largest // SIZE_MULTIPLE)
    return int(round(steps)) * SIZE_MULTIPLE


def training_scale(depth: np.ndarray, roi: Roi, fx: float | None) -> float:
    """Image pixels per network pixel at which the network sees the scale it was trained at.

    With the focal length ``fx``: ``TRAINING_PIXELS_PER_METRE`` at ``roi``'s median depth (the whole
    image's where ``roi`` holds none). Without it the distance cannot be turned into pixels, so only
    a higher resolution is undone: the training frames' field of view over the image's width instead
    of ``TRAINING_FRAME_WIDTH`` (a 1280-wide frame: 2). A narrower image keeps 1: it may as well be
    a crop (a 224 x 224 one is the whole window), which zooming in would cut."""
    height, width = depth.shape
    if fx is None:
        return max(width / TRAINING_FRAME_WIDTH, 1.0)
    whole = Roi(0, 0, width, height)
    z = median_depth(depth, roi) or median_depth(depth, whole)  # a square of holes: the frame's depth
    if z is None:
        raise no_valid_depth(whole)
    return fx / (z * TRAINING_PIXELS_PER_METRE)


def window_side(scale: float, network_side: int, image_shape: tuple[int, int]) -> int:
    """The side in image pixels of the square resized to ``network_side`` at ``scale`` (image pixels
    per network pixel), at least SIZE_MULTIPLE and at most the image's longer side (``Roi`` clips
    it to the image)."""
    return int(round(min(max(network_side * scale, SIZE_MULTIPLE), max(image_shape))))


def edge_band(roi: Roi, image_shape: tuple[int, int], shape: tuple[int, int], padded_shape: tuple[int, int],
              margin: int) -> tuple[int, int, int, int]:
    """How many network pixels to keep free of grasps at the top, bottom, left and right of the
    ``shape`` maps: ``margin`` where the ROI meets the image's border or the padding, else 0."""
    height, width = image_shape
    return (margin if roi.y == 0 else 0,
            margin if roi.y + roi.h == height or padded_shape[0] > shape[0] else 0,
            margin if roi.x == 0 else 0,
            margin if roi.x + roi.w == width or padded_shape[1] > shape[1] else 0)


def _suppressed(q: np.ndarray, band: tuple[int, int, int, int]) -> np.ndarray:
    top, bottom, left, right = band
    out = q.copy()
    out[:top] = 0.0
    out[out.shape[0] - bottom:] = 0.0
    out[:, :left] = 0.0
    out[:, out.shape[1] - right:] = 0.0
    return out


def _off_band(grasp: Grasp, band: tuple[int, int, int, int], shape: tuple[int, int]) -> bool:
    """The grasp's centre (network pixels) lies outside the band."""
    top, bottom, left, right = band
    return top <= grasp.y < shape[0] - bottom and left <= grasp.x < shape[1] - right


def _resized(image: np.ndarray, shape: tuple[int, int], interpolation: int) -> np.ndarray:
    if image.shape[:2] == shape:
        return image
    return cv2.resize(image, (shape[1], shape[0]), interpolation=interpolation)


class GraspRunner:
    """Owns the onnxruntime session; ``predict`` is safe to call from many threads at once."""

    def __init__(self, model_path: Path | str, threads: int = 0, memory_arena: bool = False):
        path = Path(model_path)
        if not path.is_file():
            raise FileNotFoundError(f"model file not found: {path} (set CFFGN_MODEL to an exported .onnx file)")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # No memory arena: it keeps the largest inference's buffers (about 450 MB at size 2048) for
        # good, per thread; without it they are freed after each run, which costs this small network
        # nothing measurable at 224 x 224 (6.49 ms either way; GG-CNN's large maps: 59 against 33 ms).
        options.enable_cpu_mem_arena = memory_arena
        content = path.read_bytes()
        self.session = ort.InferenceSession(content, sess_options=options, providers=["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        # A model exported with a fixed height and width can only serve inputs of that size.
        dims = self.session.get_inputs()[0].shape
        self.fixed_size = tuple(dims[2:4]) if len(dims) == 4 and all(isinstance(d, int) for d in dims[2:4]) else None
        # A quarter turn keeps the input's shape only where the size is free or square.
        self.turnable = not self.fixed_size or self.fixed_size[0] == self.fixed_size[1]
        # One exported with a batch of exactly one runs the turns of rotations one after another.
        self.one_at_a_time = bool(dims) and dims[0] == 1
        names = [o.name for o in self.session.get_outputs()]
        self.output_names = list(MAP_NAMES) if set(MAP_NAMES) <= set(names) else names[:4]
        if len(self.output_names) != 4:
            raise ValueError(f"{path}: expected 4 outputs (q, cos2, sin2, width), the model has {names}")
        meta = self.session.get_modelmeta()
        metadata = dict(meta.custom_metadata_map)
        scale = float(metadata.get("width_scale", WIDTH_SCALE))
        if scale != WIDTH_SCALE:
            raise ValueError(f"{path}: width_scale {scale} differs from this service's {WIDTH_SCALE}")
        self.info = ModelInfo(
            name=metadata.get("name") or meta.graph_name or path.stem,
            version=metadata.get("version") or str(meta.version),
            sha256=hashlib.sha256(content).hexdigest(),
            metadata=metadata,
            inputs=[{"name": i.name, "shape": [str(d) for d in i.shape], "type": i.type} for i in self.session.get_inputs()],
            outputs=[{"name": o.name, "shape": [str(d) for d in o.shape], "type": o.type} for o in self.session.get_outputs()],
        )
        self.warm = False

    def warm_up(self, size: int = CROP_SIZE) -> None:
        """The default request's inference (the default size, with the turns ``rotations=auto`` runs
        there), so the first request does not pay for the session's set-up."""
        height, width = self.fixed_size or (size, size)
        self.infer(np.zeros((4, height, width), np.float32), self.turns("auto", (height, width)))
        self.warm = True

    def turns(self, rotations: int | str, input_shape: tuple[int, int]) -> int:
        """The quarter turns a request's ``rotations`` runs on a network input of ``input_shape``:
        ``auto`` resolved (``auto_rotations``; one pass where a fixed size is not square)."""
        if rotations != "auto":
            return rotations
        return auto_rotations(input_shape) if self.turnable else 1

    def run_batch(self, batch: np.ndarray) -> dict[str, np.ndarray]:
        """The raw outputs (``N x 1 x H x W`` each, by their names in ``MAP_NAMES``) for an ``N x 4 x H x W`` batch."""
        outputs = self.session.run(self.output_names, {self.input_name: batch})
        return dict(zip(MAP_NAMES, outputs))

    def infer(self, tensor: np.ndarray, rotations: int = 1) -> GraspMaps:
        """Maps for one ``4 x H x W`` input (H, W multiples of 32), averaged over ``rotations``
        quarter turns of it (grasp.rotations); the turns of one shape run as one batch."""
        by_shape: dict[tuple[int, ...], list[tuple[int, np.ndarray]]] = {}
        for k in turns_for(rotations):
            view = turned(tensor, k)
            by_shape.setdefault((k,) if self.one_at_a_time else view.shape, []).append((k, view))
        maps = []
        for group in by_shape.values():
            # One view alone goes in as it is (no copy): the plain request pays nothing for the turns.
            batch = group[0][1][None] if len(group) == 1 else np.stack([view for _, view in group])
            outputs = self.run_batch(batch)
            for i, (k, _) in enumerate(group):
                maps.append(unturned(GraspMaps(*(np.asarray(outputs[name][i, 0], np.float32)
                                                 for name in MAP_NAMES)), k))
        return average(maps)

    def predict(self, rgb: np.ndarray, depth: np.ndarray, roi: Roi, size: int, top_k: int = 1,
                with_maps: bool = True, rotations: int | str = 1) -> Prediction:
        """Grasps for ``rgb`` (uint8 H x W x 3) and ``depth`` (float32 metres) inside ``roi``, best first;
        ``rotations`` 4 averages the maps over the input's four quarter turns (grasp.rotations), "auto"
        does so for inputs the size of the training views (``auto_rotations``)."""
        timing: dict[str, float] = {}
        start = time.perf_counter()
        rgb_crop = rgb[roi.y:roi.y + roi.h, roi.x:roi.x + roi.w]
        depth_crop = depth[roi.y:roi.y + roi.h, roi.x:roi.x + roi.w]
        shape = network_shape(roi, size)
        scale = (shape[1] / roi.w, shape[0] / roi.h)
        shrinking = shape[0] < roi.h
        network_depth = _resized(depth_crop, shape, cv2.INTER_NEAREST)  # nearest: holes stay holes for the inpainting
        if hole_mask(network_depth).all():  # a sparse depth whose few valid pixels the resize skipped
            raise no_valid_depth(roi)
        tensor = make_input(_resized(rgb_crop, shape, cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR), network_depth)
        input_shape = (padded(shape[0]), padded(shape[1]))
        if self.fixed_size and input_shape != self.fixed_size:
            raise PredictionError(
                "unsupported_size",
                f"this model only takes {self.fixed_size[0]} x {self.fixed_size[1]} inputs; the roi at size {size} "
                f"gives {input_shape[0]} x {input_shape[1]} (choose roi and size to match)",
            )
        rotations = self.turns(rotations, input_shape)
        if rotations > 1 and not self.turnable:
            raise PredictionError(
                "unsupported_rotations",
                f"this model only takes {self.fixed_size[0]} x {self.fixed_size[1]} inputs, which a quarter turn "
                f"does not keep: use rotations=1",
            )
        full = np.zeros((4, *input_shape), np.float32)
        full[:, :shape[0], :shape[1]] = tensor
        timing["preprocess"] = (time.perf_counter() - start) * 1000

        start = time.perf_counter()
        raw = self.infer(full, rotations)
        timing["inference"] = (time.perf_counter() - start) * 1000

        start = time.perf_counter()
        crop = raw.cropped(*shape)
        min_distance = max(1, round(DECODE_MIN_DISTANCE * size / CROP_SIZE))
        band = edge_band(roi, depth.shape, shape, full.shape[1:], max(1, round(EDGE_MARGIN * size / CROP_SIZE)))
        # Peaks on the band's inner edge are dropped below: a few extra keep top_k filled.
        found = decode(replace(crop, q=_suppressed(crop.q, band)), top_k=top_k + 4, min_distance=min_distance,
                       threshold=DECODE_THRESHOLD)
        affine = back_to_image(roi, scale)
        kept = [g for g in found if _off_band(g, band, shape)][:top_k]
        grasps = [g.transformed(affine) for g in kept]  # only those returned: the transform is not free
        maps = smooth(crop) if with_maps else None
        timing["postprocess"] = (time.perf_counter() - start) * 1000
        return Prediction(grasps=grasps, maps=maps, roi=roi, scale=scale, timing_ms=timing, rotations=rotations)
