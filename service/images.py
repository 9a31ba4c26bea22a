"""Decoding and validation of uploaded images.

The declared size is read from each file's header and checked against the pixel limit BEFORE
anything is decoded, so a small file that claims huge dimensions costs nothing. Accepted:
RGB = PNG or JPEG, 8-bit, 3 channels; depth = 16-bit PNG (x depth_scale), float32 TIFF in metres
(uint16 TIFF x depth_scale), or .npy (float32 metres, or uint16 x depth_scale). Raw frames (the
bare pixels of a declared width and height: rgb8 / bgr8, 16UC1 x depth_scale / 32FC1 metres) are
checked against the pixel limit and their byte count before they are looked at.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import cv2
import numpy as np

from grasp.constants import DEFAULT_DEPTH_SCALE
from service.errors import bad_request, too_large, unprocessable, unsupported

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"
JPEG_SIGNATURE = b"\xff\xd8\xff"
TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*")
NPY_SIGNATURE = b"\x93NUMPY"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); they carry the size.
JPEG_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
PNG_COLOUR_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # colour type -> channels once decoded


@dataclass(frozen=True)
class Header:
    """What a file declares about itself, read without decoding it."""

    format: str  # "png", "jpeg", "tiff", "npy" or "raw" (bare pixels)
    width: int
    height: int
    channels: int | None = None
    bit_depth: int | None = None


def sniff(data: bytes) -> str | None:
    """The file format from its magic bytes (the file name is not trusted)."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    if data[:4] in TIFF_SIGNATURES:
        return "tiff"
    if data.startswith(NPY_SIGNATURE):
        return "npy"
    return None


def _png_header(data: bytes, part: str) -> Header:
    # The IHDR chunk must come first: length (4), b"IHDR", width, height, bit depth, colour type.
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise bad_request("undecodable_image", f"{part}: PNG without a valid IHDR header")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", data[16:26])
    if colour_type not in PNG_COLOUR_CHANNELS:
        raise bad_request("undecodable_image", f"{part}: PNG with an invalid colour type {colour_type}")
    return Header("png", width, height, PNG_COLOUR_CHANNELS[colour_type], bit_depth)


def _jpeg_header(data: bytes, part: str) -> Header:
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            break
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker in (0x01,) or 0xD0 <= marker <= 0xD7:  # markers without a length
            position += 2
            continue
        (length,) = struct.unpack(">H", data[position + 2:position + 4])
        if marker in JPEG_SOF_MARKERS:
            if position + 10 > len(data):
                break
            precision, height, width, components = struct.unpack(">BHHB", data[position + 4:position + 10])
            return Header("jpeg", width, height, components, precision)
        if marker == 0xDA or length < 2:  # scan data before any frame header: malformed
            break
        position += 2 + length
    raise bad_request("undecodable_image", f"{part}: JPEG without a readable frame header (truncated?)")


def _tiff_header(data: bytes, part: str) -> Header:
    order = "<" if data[:2] == b"II" else ">"
    try:
        (offset,) = struct.unpack(order + "I", data[4:8])
        (count,) = struct.unpack(order + "H", data[offset:offset + 2])
        tags = {}
        for index in range(count):
            entry = data[offset + 2 + 12 * index: offset + 14 + 12 * index]
            tag, kind, _, value = struct.unpack(order + "HHI4s", entry)
            if kind == 3:  # SHORT, stored in the first two bytes of the value field
                tags[tag] = struct.unpack(order + "H", value[:2])[0]
            elif kind == 4:  # LONG
                tags[tag] = struct.unpack(order + "I", value)[0]
        return Header("tiff", int(tags[256]), int(tags[257]), int(tags.get(277, 1)))
    except (struct.error, KeyError):
        raise bad_request("undecodable_image", f"{part}: TIFF without a readable image header (truncated?)") from None


def _npy_header(data: bytes, part: str) -> tuple[Header, tuple[int, ...], np.dtype]:
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = reader(stream)
    except (ValueError, SyntaxError, OverflowError, TypeError) as error:
        raise bad_request("undecodable_image", f"{part}: unreadable .npy header ({error})") from None
    if len(shape) != 2:
        raise unprocessable("wrong_channels", f"{part}: .npy depth must be a 2-D H x W array, got shape {shape}")
    return Header("npy", int(shape[1]), int(shape[0]), 1), shape, dtype


def read_header(data: bytes, part: str) -> Header:
    """The declared format and size of an upload; 400 for empty/undecodable, 415 for unknown formats."""
    if not data:
        raise bad_request("empty_file", f"{part}: the file is empty")
    kind = sniff(data)
    if kind == "png":
        return _png_header(data, part)
    if kind == "jpeg":
        return _jpeg_header(data, part)
    if kind == "tiff":
        return _tiff_header(data, part)
    if kind == "npy":
        return _npy_header(data, part)[0]
    raise unsupported("unsupported_format", f"{part}: not a PNG, JPEG, TIFF or .npy file")


def _check_size(header: Header, part: str, max_pixels: int) -> None:
    if header.width <= 0 or header.height <= 0:
        raise bad_request("undecodable_image", f"{part}: declares an empty image ({header.width} x {header.height})")
    if header.width * header.height > max_pixels:
        raise too_large(
            "too_many_pixels",
            f"{part}: {header.width} x {header.height} pixels is over the limit of {max_pixels} pixels",
        )


def _check_complete(data: bytes, kind: str, part: str) -> None:
    # A truncated file would otherwise decode into a partly grey image without complaint.
    if kind == "png" and PNG_END not in data[-32:]:
        raise bad_request("truncated_image", f"{part}: PNG ends before its IEND chunk (truncated)")
    if kind == "jpeg" and not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise bad_request("truncated_image", f"{part}: JPEG ends before its end-of-image marker (truncated)")


def _imdecode(data: bytes, part: str) -> np.ndarray:
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        image = None
    if image is None:
        raise bad_request("undecodable_image", f"{part}: the image data cannot be decoded (corrupt or truncated)")
    return image


def decode_rgb(data: bytes, max_pixels: int, part: str = "rgb") -> np.ndarray:
    """An uploaded colour image as uint8 H x W x 3 in RGB order."""
    header = read_header(data, part)
    if header.format not in ("png", "jpeg"):
        raise unsupported("unsupported_format", f"{part}: must be PNG or JPEG, got {header.format.upper()}")
    _check_size(header, part, max_pixels)
    if header.bit_depth != 8:
        raise unprocessable("wrong_bit_depth", f"{part}: must be 8-bit, the file is {header.bit_depth}-bit")
    if header.channels != 3:
        raise unprocessable("wrong_channels", f"{part}: must have 3 colour channels, the file has {header.channels}")
    _check_complete(data, header.format, part)
    image = _imdecode(data, part)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise unprocessable("wrong_channels", f"{part}: decodes to {image.shape} {image.dtype}, not H x W x 3 uint8")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def metres_from_units(values: np.ndarray, depth_scale: float) -> np.ndarray:
    """Integer depth (uint16 units of ``depth_scale`` metres) as float32 metres."""
    return values.astype(np.float32) * np.float32(depth_scale)


def decode_depth(data: bytes, max_pixels: int, depth_scale: float = DEFAULT_DEPTH_SCALE, part: str = "depth") -> np.ndarray:
    """An uploaded depth image as float32 H x W metres (holes kept as 0 / NaN for the inpainting)."""
    header = read_header(data, part)
    _check_size(header, part, max_pixels)
    if header.format == "jpeg":
        raise unsupported("unsupported_format", f"{part}: JPEG cannot hold depth; send a 16-bit PNG, TIFF or .npy")
    if header.format == "png":
        if header.channels != 1 or header.bit_depth != 16:
            raise unprocessable(
                "wrong_bit_depth",
                f"{part}: a depth PNG must be 16-bit single-channel, the file is {header.bit_depth}-bit "
                f"with {header.channels} channel(s)",
            )
        _check_complete(data, "png", part)
        image = _imdecode(data, part)
        if image.dtype != np.uint16 or image.ndim != 2:
            raise unprocessable("wrong_bit_depth", f"{part}: decodes to {image.shape} {image.dtype}, not H x W uint16")
        return metres_from_units(image, depth_scale)
    if header.format == "tiff":
        image = _imdecode(data, part)
        if image.ndim != 2:
            raise unprocessable("wrong_channels", f"{part}: a depth TIFF must have one channel, got shape {image.shape}")
        if image.dtype == np.float32:
            return image
        if image.dtype == np.uint16:
            return metres_from_units(image, depth_scale)
        raise unprocessable("wrong_bit_depth", f"{part}: a depth TIFF must be float32 metres (or uint16), got {image.dtype}")
    _, shape, dtype = _npy_header(data, part)
    if dtype not in (np.dtype("<f4"), np.dtype(">f4"), np.dtype("<u2"), np.dtype(">u2")):
        raise unprocessable("wrong_bit_depth", f"{part}: .npy depth must be float32 metres or uint16, got {dtype}")
    try:
        array = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise bad_request("truncated_image", f"{part}: the .npy data cannot be read ({error})") from None
    if array.dtype.kind == "f":
        return np.ascontiguousarray(array, dtype=np.float32)
    return metres_from_units(array, depth_scale)


# Raw frames: the bare pixel bytes, row-major and little-endian, as in a ROS sensor_msgs/Image.
# Encoding -> (channels, dtype); the names are ROS's.
RAW_RGB_ENCODINGS = {"rgb8": (3, np.dtype(np.uint8)), "bgr8": (3, np.dtype(np.uint8))}
RAW_DEPTH_ENCODINGS = {"16UC1": (1, np.dtype("<u2")), "32FC1": (1, np.dtype("<f4"))}


def _raw_pixels(data: bytes, layout: tuple[int, np.dtype], encoding: str, width: int, height: int,
                max_pixels: int, part: str) -> np.ndarray:
    """A read-only view of ``data`` as ``height x width (x channels)``; the sizes are checked first,
    so a wrong or huge declaration costs nothing."""
    _check_size(Header("raw", width, height), part, max_pixels)
    channels, dtype = layout
    expected = width * height * channels * dtype.itemsize
    if len(data) != expected:
        raise bad_request(
            "raw_size_mismatch",
            f"{part}: {encoding} at {width} x {height} is {expected} bytes (width x height x {channels} channel(s) "
            f"x {dtype.itemsize} byte(s)), the part has {len(data)}",
        )
    shape = (height, width, channels) if channels > 1 else (height, width)
    return np.frombuffer(data, dtype).reshape(shape)


def decode_raw_rgb(data: bytes, encoding: str, width: int, height: int, max_pixels: int,
                   part: str = "rgb") -> np.ndarray:
    """Raw ``rgb8`` / ``bgr8`` bytes as uint8 H x W x 3 in RGB order (a view of the bytes, not a copy)."""
    pixels = _raw_pixels(data, RAW_RGB_ENCODINGS[encoding], encoding, width, height, max_pixels, part)
    return pixels if encoding == "rgb8" else pixels[:, :, ::-1]


def decode_raw_depth(data: bytes, encoding: str, width: int, height: int, max_pixels: int,
                     depth_scale: float = DEFAULT_DEPTH_SCALE, part: str = "depth") -> np.ndarray:
    """Raw ``32FC1`` (metres; a view of the bytes) or ``16UC1`` (units of ``depth_scale``) depth as float32 metres."""
    pixels = _raw_pixels(data, RAW_DEPTH_ENCODINGS[encoding], encoding, width, height, max_pixels, part)
    return pixels if encoding == "32FC1" else metres_from_units(pixels, depth_scale)
