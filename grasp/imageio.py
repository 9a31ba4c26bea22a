"""Reading and writing images: RGB as uint8 ``H x W x 3`` in RGB order, depth as float32 metres.

Files are read as bytes and decoded with OpenCV, so the same functions serve files (training)
and uploaded bytes (the service). OpenCV's TIFF codec reads LZW-compressed float32 TIFFs
(Jacquard's depth files, the Cornell-derived ``pcdXXXXd.tiff``).

Errors: a missing file raises ``FileNotFoundError``; data that is not a decodable image of the
expected kind raises ``ValueError`` saying what is wrong.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from grasp.constants import DEFAULT_DEPTH_SCALE

_TIFF_LZW = 5  # libtiff's COMPRESSION_LZW


def _read_bytes(path) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such image file: {p}")
    return p.read_bytes()


def _decode(data: bytes, flags: int, what: str) -> np.ndarray:
    if not data:
        raise ValueError(f"{what}: empty data")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise ValueError(f"{what}: not a readable image (OpenCV could not decode it)")
    return image


def decode_rgb(data: bytes, what: str = "rgb image") -> np.ndarray:
    """Decode PNG/JPEG/... bytes into uint8 ``H x W x 3`` RGB (grey is replicated, alpha dropped)."""
    bgr = _decode(data, cv2.IMREAD_COLOR, what)
    if bgr.dtype != np.uint8:  # 16-bit colour PNGs: keep the high byte
        bgr = (bgr // 257).astype(np.uint8)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_depth(data: bytes, depth_scale: float | None = None, what: str = "depth image") -> np.ndarray:
    """Decode a single-channel depth image into float32 metres ``H x W``.

    Float images (TIFF) are taken as metres. Integer images (16-bit PNG, e.g. a RealSense z16
    frame) need ``depth_scale`` in metres per unit (0.001 for millimetres).
    """
    depth = _decode(data, cv2.IMREAD_UNCHANGED, what)
    if depth.ndim == 3:
        if depth.shape[2] != 1:
            raise ValueError(f"{what}: expected one channel, got {depth.shape[2]}")
        depth = depth[:, :, 0]
    if np.issubdtype(depth.dtype, np.floating):
        if depth_scale is not None:
            depth = depth * float(depth_scale)
        return depth.astype(np.float32, copy=False)
    if depth_scale is None:
        raise ValueError(f"{what}: integer depth ({depth.dtype}) needs a depth_scale in metres per unit")
    if not depth_scale > 0:
        raise ValueError(f"depth_scale must be > 0, got {depth_scale}")
    return (depth.astype(np.float32) * np.float32(depth_scale))


def read_rgb(path) -> np.ndarray:
    """uint8 ``H x W x 3`` in RGB order from an image file."""
    return decode_rgb(_read_bytes(path), what=str(path))


def read_depth(path, depth_scale: float | None = None) -> np.ndarray:
    """float32 ``H x W`` depth in metres from a float TIFF (or an integer image with ``depth_scale``)."""
    return decode_depth(_read_bytes(path), depth_scale, what=str(path))


def write_depth_tiff(path, depth) -> None:
    """Write float32 metres as an LZW-compressed single-channel TIFF (creating parent folders)."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth must be 2-D H x W, got shape {d.shape}")
    p = Path(path)
    if p.suffix.lower() not in (".tif", ".tiff"):
        raise ValueError(f"depth is written as TIFF: {p} should end in .tiff or .tif")
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), d.astype(np.float32), [cv2.IMWRITE_TIFF_COMPRESSION, _TIFF_LZW]):
        raise ValueError(f"could not write {p}")


def write_rgb(path, rgb) -> None:
    """Write uint8 ``H x W x 3`` RGB (PNG or any format OpenCV writes, by the suffix)."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 H x W x 3, got {img.dtype} {img.shape}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"could not write {p}")


def encode_image(image, extension: str = ".png", params: tuple[int, ...] = ()) -> bytes:
    """The bytes of ``image`` as OpenCV writes it (colour in BGR order) in the format of ``extension``."""
    ok, data = cv2.imencode(extension, np.asarray(image), list(params))
    if not ok:
        raise ValueError(f"OpenCV cannot encode a {np.asarray(image).dtype} {np.asarray(image).shape} image as {extension}")
    return data.tobytes()


def encode_rgb(rgb, extension: str = ".png", params: tuple[int, ...] = ()) -> bytes:
    """uint8 ``H x W x 3`` RGB as the bytes of a PNG (or JPEG, ... by ``extension``)."""
    return encode_image(cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR), extension, params)


def depth_units(depth, depth_scale: float = DEFAULT_DEPTH_SCALE) -> np.ndarray:
    """float metres as uint16 units of ``depth_scale`` metres (a 16-bit depth image, e.g. a z16
    frame); holes (NaN, inf, <= 0) become 0."""
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        units = np.where(np.isfinite(d) & (d > 0), d / depth_scale, 0.0)
    if units.max(initial=0.0) > np.iinfo(np.uint16).max:
        raise ValueError(f"depth up to {units.max() * depth_scale:.1f} m does not fit 16 bits at "
                         f"{depth_scale} m per unit")
    return np.round(units).astype(np.uint16)


def encode_depth_png(depth, depth_scale: float = DEFAULT_DEPTH_SCALE) -> bytes:
    """float metres as a 16-bit PNG in units of ``depth_scale`` metres; holes (NaN, inf, <= 0) become 0."""
    return encode_image(depth_units(depth, depth_scale))
