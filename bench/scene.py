"""A synthetic RGB-D scene to measure with (as each kind of upload and as the network input), and
the page's bundled example made from it.

``python -m bench.scene`` rewrites service/static/examples/ (scene-rgb.png + scene-depth.png):
scene 2 of seed 7 from ``training.synthetic`` (2-3 objects, Cornell-like 640 x 480), cropped to its
centre 320 x 240 to stay small, depth as 16-bit PNG in millimetres (holes = 0).
"""
from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from grasp.camera import Intrinsics
from grasp.imageio import depth_units, encode_depth_png, encode_rgb
from grasp.inputs import make_input
from service.runner import Roi
from service.settings import REPO_ROOT

EXAMPLE_DIR = REPO_ROOT / "service" / "static" / "examples"
EXAMPLE_RGB = "scene-rgb.png"
EXAMPLE_DEPTH = "scene-depth.png"
SCENE_SEED, SCENE_INDEX = 7, 2
JPEG_QUALITY = 95


def _scene(seed: int, index: int):
    from training.synthetic import SceneConfig, generate_scene, scene_seed

    return generate_scene(SceneConfig(style="cornell", objects_min=2, objects_max=3), scene_seed(seed, index))


def synthetic_scene(seed: int = SCENE_SEED, index: int = SCENE_INDEX) -> tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 480 x 640 x 3, depth float32 metres with NaN holes) of one synthetic scene, as
    Cornell's files hold it (this one's depth is the distance from the camera)."""
    scene = _scene(seed, index)
    return scene.rgb, scene.depth


def camera_frame(seed: int = SCENE_SEED, index: int = SCENE_INDEX) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """The same scene as a robot's z-depth camera sends it: (rgb, z-depth in metres, the intrinsics)."""
    scene = _scene(seed, index)
    camera = scene.camera
    z = scene.depth / camera.range_factor() if scene.depth_kind == "range" else scene.depth
    return scene.rgb, z.astype(np.float32), Intrinsics(camera.fx, camera.fy, camera.cx, camera.cy)


def raw_parts(rgb: np.ndarray, depth: np.ndarray) -> tuple[bytes, bytes, dict]:
    """``rgb`` (uint8) and ``depth`` (metres) as POST /grasp's raw rgb8 + 16UC1 parts, and the
    parameters that describe them."""
    height, width = depth.shape
    return (np.ascontiguousarray(rgb).tobytes(), depth_units(depth).astype("<u2").tobytes(),
            {"rgb_encoding": "rgb8", "depth_encoding": "16UC1", "width": width, "height": height})


def request_parts(rgb: np.ndarray, depth: np.ndarray, frame=None) -> dict[str, tuple[bytes, bytes, dict]]:
    """The scene as each kind of POST /grasp upload the bench measures: (rgb part, depth part, the
    parameters that describe them); with ``frame`` (``camera_frame()``) also "raw+camera", that frame's
    raw pixels with its intrinsics, which POST /grasp answers with roi=auto&size=auto by default."""
    parts = {
        "png+png16": (encode_rgb(rgb), encode_depth_png(depth), {}),
        "jpeg+png16": (encode_rgb(rgb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY)), encode_depth_png(depth), {}),
        "raw": raw_parts(rgb, depth),
    }
    if frame is not None:
        frame_rgb, z, k = frame
        rgb_part, depth_part, params = raw_parts(frame_rgb, z)
        parts["raw+camera"] = (rgb_part, depth_part, {**params, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
    return parts


def network_input(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The 1 x 4 x 224 x 224 network input of the scene's default ROI (the centred square), as
    /grasp builds it: what a client of /v2/models/cffgn/infer sends."""
    roi = Roi.default(depth.shape[1], depth.shape[0])
    crop = (slice(roi.y, roi.y + roi.h), slice(roi.x, roi.x + roi.w))
    return make_input(rgb[crop], depth[crop])[None]


def centre_crop(image: np.ndarray, width: int, height: int) -> np.ndarray:
    top, left = (image.shape[0] - height) // 2, (image.shape[1] - width) // 2
    return image[top:top + height, left:left + width]


def write_example(out_dir: Path = EXAMPLE_DIR, width: int = 320, height: int = 240) -> list[Path]:
    rgb, depth = synthetic_scene()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / EXAMPLE_RGB, out_dir / EXAMPLE_DEPTH]
    paths[0].write_bytes(encode_rgb(centre_crop(rgb, width, height)))
    paths[1].write_bytes(encode_depth_png(centre_crop(depth, width, height)))
    return paths


def main() -> int:
    for path in write_example():
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
