"""Helpers shared by the reliability, fuzz and page tests (no tests here): the model they serve and a
live server process on loopback, both from bench/ (one implementation for the bench and the tests),
and builders of hostile image files."""
from __future__ import annotations

import io
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from bench.models import ModelFile, cffgn_model
from grasp.imageio import encode_depth_png, encode_image, encode_rgb
from tests.support.paths import REPO_ROOT

MODEL_ENV = "CFFGN_RELIABILITY_MODEL"  # run these tests against another ONNX model (int8, a checkpoint's export)


def service_model(tmp_path_factory) -> ModelFile:
    """$CFFGN_RELIABILITY_MODEL, else the shipped model, else one fresh cffgn export per test session
    (shared by the modules)."""
    given = os.environ.get(MODEL_ENV)
    if given:
        return ModelFile("cffgn", Path(given), "given")
    return cffgn_model(tmp_path_factory.getbasetemp() / "service-model")


def small_scene(width: int = 320, height: int = 240) -> tuple[bytes, bytes]:
    """A PNG pair the service accepts: a grey box on a table, depth 0.8 m with the box 5 cm nearer."""
    rgb = np.full((height, width, 3), (170, 140, 120), np.uint8)
    depth = np.full((height, width), 0.8, np.float32)
    box = (slice(height // 2 - 20, height // 2 + 20), slice(width // 2 - 12, width // 2 + 12))
    rgb[box] = (90, 90, 100)
    depth[box] = 0.75
    return encode_rgb(rgb), encode_depth_png(depth)


def png_bytes(image: np.ndarray) -> bytes:
    """Any array cv2 can write as PNG (grey, BGR(A), 8 or 16 bit), written as it is."""
    return encode_image(image)


def artifacts_dir() -> Path:
    """tests/artifacts/ (ignored by git): screenshots and logs worth keeping after a run."""
    path = REPO_ROOT / "tests" / "artifacts"
    path.mkdir(exist_ok=True)
    return path


# ----------------------------------------------------------------- hostile and mutated image files
def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_file(width: int, height: int, bit_depth: int = 8, colour_type: int = 2, rows: bytes | None = None) -> bytes:
    """A PNG with a correct CRC whatever its header says (so libpng gets past the chunk checks)."""
    if rows is None:
        rows = b"".join(b"\x00" + bytes(width * 3) for _ in range(height))
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(rows)) + _chunk(b"IEND", b"")


def jpeg_file(width: int = 40, height: int = 30, progressive: bool = False) -> bytes:
    image = np.random.default_rng(width * height).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return encode_image(image, ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, int(progressive)))


def tiff_file(array: np.ndarray) -> bytes:
    return encode_image(array, ".tiff")


def tiff_entry_offsets(data: bytes) -> dict[int, int]:
    """Tag -> byte offset of its 12-byte entry in the first IFD (little-endian files, as OpenCV writes)."""
    (ifd,) = struct.unpack("<I", data[4:8])
    (count,) = struct.unpack("<H", data[ifd:ifd + 2])
    return {struct.unpack("<H", data[ifd + 2 + 12 * i:ifd + 4 + 12 * i])[0]: ifd + 2 + 12 * i for i in range(count)}


def with_tiff_tag(data: bytes, tag: int, value: int, as_tag: int | None = None) -> bytes:
    """``data`` with the entry of ``tag`` set to one LONG ``value`` (renamed ``as_tag``: a duplicate)."""
    at = tiff_entry_offsets(data)[tag]
    entry = struct.pack("<HHII", tag if as_tag is None else as_tag, 4, 1, value)
    return data[:at] + entry + data[at + 12:]


def npy_file(array: np.ndarray) -> bytes:
    stream = io.BytesIO()
    np.save(stream, array)
    return stream.getvalue()


def npy_with_header(header: str, payload: bytes) -> bytes:
    text = header.encode("latin1")
    padding = (-(len(text) + 11)) % 64
    text += b" " * padding + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + payload


def repeated_scans(data: bytes, copies: int) -> bytes:
    """A progressive JPEG with its last scan repeated ``copies`` more times (the scan-count bomb)."""
    last = data.rfind(b"\xff\xda")
    return data[:-2] + data[last:-2] * copies + b"\xff\xd9"


def tiff_with_a_second_size() -> bytes:
    """Declares 10 x 10, then 8000 x 8000 in a second ImageWidth/ImageLength pair."""
    data = tiff_file(np.zeros((10, 10), np.float32))
    return with_tiff_tag(with_tiff_tag(data, 262, 8000, as_tag=256), 277, 8000, as_tag=257)


def tiff_declaring(width: int, height: int, pixels: np.ndarray) -> bytes:
    """A small TIFF of ``pixels`` whose header claims ``width`` x ``height`` of the same kind."""
    return with_tiff_tag(with_tiff_tag(tiff_file(pixels), 256, width), 257, height)
