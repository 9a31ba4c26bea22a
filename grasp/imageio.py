"""Reading and writing images: RGB as uint8 ``H x W x 3`` in RGB order, depth as float32 metres.

One decoder for the service's uploads and the training/evaluation files. Each file's header is
parsed here first and everything the decoder will allocate (size, channels, bits, TIFF tiles,
JPEG scans) is checked against the limits BEFORE OpenCV decodes it, so a small file that claims a
huge or costly image costs nothing. Accepted: RGB = PNG or JPEG, 8-bit, 3 channels; depth = 16-bit
PNG (x depth_scale), float32 TIFF in metres (uint16 TIFF x depth_scale), or .npy (float32 metres,
or uint16 x depth_scale).

Errors: a missing file raises ``FileNotFoundError``; data that is not a usable image raises
``ImageError`` (a ``ValueError``) with a stable ``code``, a ``reason`` (see ``REASONS``) and a
message saying what is wrong.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from grasp.constants import DEFAULT_DEPTH_SCALE

DEFAULT_MAX_PIXELS = 4096 * 4096
# OpenCV's own limits (CV_IO_MAX_IMAGE_WIDTH / _HEIGHT): it refuses a wider or taller image.
MAX_SIDE = 1 << 20
# libjpeg's work grows with scans x pixels (16 at 4096 x 4096: about 1 s); progressive encoders write about 10.
JPEG_MAX_SCANS = 16
REASONS = ("malformed", "unsupported", "too_large", "invalid")  # 400, 415, 413, 422 in the service

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"
JPEG_SIGNATURE = b"\xff\xd8\xff"
TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*")
NPY_SIGNATURE = b"\x93NUMPY"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); they carry the size.
JPEG_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
JPEG_PROGRESSIVE_SOF_MARKERS = {0xC2, 0xC6, 0xCA, 0xCE}
JPEG_SOS, JPEG_EOI = 0xDA, 0xD9
JPEG_COEFFICIENTS = 64  # per 8 x 8 block; a progressive file's scans refine ranges of them
JPEG_BLOCK, JPEG_FILL = 8, 128  # libjpeg decodes the blocks a cut scan lacks as flat 128 grey
PNG_COLOUR_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # colour type -> channels once decoded
# TIFF tags the checks read, and the values libtiff (through OpenCV) decodes for depth.
TIFF_WIDTH, TIFF_HEIGHT, TIFF_BITS, TIFF_COMPRESSION, TIFF_PHOTOMETRIC = 256, 257, 258, 259, 262
TIFF_SAMPLES, TIFF_TILE_WIDTH, TIFF_TILE_HEIGHT, TIFF_SAMPLE_FORMAT = 277, 322, 323, 339
TIFF_COMPRESSIONS = {1: "none", 5: "LZW", 8: "deflate", 32946: "deflate", 32773: "PackBits"}
TIFF_DEPTH_KINDS = {(16, 1): np.uint16, (32, 3): np.float32}  # (bits, sample format) -> dtype
TIFF_TYPE_FORMATS = {3: "H", 4: "I"}  # SHORT, LONG
_TIFF_LZW = 5


class ImageError(ValueError):
    """An image that cannot be used: ``reason`` (one of ``REASONS``), a stable ``code``, a message."""

    def __init__(self, reason: str, code: str, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.code = code
        self.detail = detail


def _malformed(code: str, detail: str) -> ImageError:
    return ImageError("malformed", code, detail)


def _unsupported(detail: str) -> ImageError:
    return ImageError("unsupported", "unsupported_format", detail)


def _invalid(code: str, detail: str) -> ImageError:
    return ImageError("invalid", code, detail)


@dataclass(frozen=True)
class Header:
    """What a file declares about itself, read without decoding it."""

    format: str  # "png", "jpeg", "tiff", "npy" or "raw" (bare pixels)
    width: int
    height: int
    channels: int | None = None
    bit_depth: int | None = None
    tile: tuple[int, int] | None = None  # TIFF tile width, height (tiled files only)
    dtype: np.dtype | None = None  # what a depth TIFF or .npy decodes to
    complete: bool = True  # False: the data ends before the image does (checked after the size)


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


def _png_header(data: bytes, what: str) -> Header:
    # The IHDR chunk must come first: length (4), b"IHDR", width, height, bit depth, colour type.
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise _malformed("undecodable_image", f"{what}: PNG without a valid IHDR header")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", data[16:26])
    if colour_type not in PNG_COLOUR_CHANNELS:
        raise _malformed("undecodable_image", f"{what}: PNG with an invalid colour type {colour_type}")
    return Header("png", width, height, PNG_COLOUR_CHANNELS[colour_type], bit_depth)


def _jpeg_scan_end(data: bytes, position: int) -> int:
    """Where the entropy-coded data starting at ``position`` ends: the next marker that is not a
    stuffed 0xFF00 or a restart marker (those can appear inside a scan)."""
    while True:
        position = data.find(b"\xff", position)
        if position < 0 or position + 1 >= len(data):
            return len(data)
        following = data[position + 1]
        if following == 0x00 or 0xD0 <= following <= 0xD7 or following == 0xFF:
            position += 1
            continue
        return position


class _Progression:
    """What a progressive JPEG's scans have coded so far: for each component and coefficient, the
    lowest bit reached (successive approximation), so a file cut before its last scans is found
    even when an end-of-image marker is put back (it decodes without error, at lower quality)."""

    NOT_CODED = 255

    def __init__(self, component_ids: bytes):
        self.low_bit = {c: bytearray([self.NOT_CODED]) * JPEG_COEFFICIENTS for c in component_ids}

    def add_scan(self, header: bytes) -> None:
        """``header``: the SOS segment after its length (Ns, Ns x (id, tables), Ss, Se, Ah/Al)."""
        if not header:
            return
        count = header[0]
        if len(header) < 1 + 2 * count + 3:
            return  # a short header: libjpeg refuses the file itself
        first, last, approximation = header[1 + 2 * count:4 + 2 * count]
        low = approximation & 0x0F
        for component in header[1:1 + 2 * count:2]:
            bits = self.low_bit.get(component)
            if bits is None:
                continue
            for k in range(first, min(last, JPEG_COEFFICIENTS - 1) + 1):
                bits[k] = min(bits[k], low)

    @property
    def complete(self) -> bool:
        return all(not any(bits) for bits in self.low_bit.values())


def _jpeg_header(data: bytes, what: str) -> Header:
    """The frame header, after walking every marker to the end of the image: the scans are counted
    and whether the file reaches its end-of-image marker (and, progressive, codes every coefficient
    to its last bit) is noted."""
    frame, progression, scans, position = None, None, 0, 2
    while position + 2 <= len(data):
        if data[position] != 0xFF:  # stray bytes between segments: libjpeg skips them, and so does this
            found = data.find(b"\xff", position)
            position = len(data) if found < 0 else found
            continue
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker == JPEG_EOI:
            break
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            position += 2
            continue
        if position + 4 > len(data):
            break
        (length,) = struct.unpack(">H", data[position + 2:position + 4])
        if length < 2:
            raise _malformed("undecodable_image", f"{what}: JPEG with a malformed marker segment")
        if marker in JPEG_SOF_MARKERS:
            if frame is not None:
                raise _malformed("undecodable_image", f"{what}: JPEG with two frame headers")
            segment = data[position + 4:position + 2 + length]  # only the few segments read are copied
            if len(segment) < 6:
                break
            precision, height, width, components = struct.unpack(">BHHB", segment[:6])
            frame = Header("jpeg", width, height, components, precision)
            if marker in JPEG_PROGRESSIVE_SOF_MARKERS:
                progression = _Progression(segment[6:6 + 3 * components:3])
        if marker == JPEG_SOS:
            if frame is None:
                raise _malformed("undecodable_image", f"{what}: JPEG scan data before any frame header")
            scans += 1
            if scans > JPEG_MAX_SCANS:
                raise _invalid("too_many_scans", f"{what}: JPEG with more than {JPEG_MAX_SCANS} scans (a normal "
                                                 "progressive file has about 10)")
            if progression is not None:
                progression.add_scan(data[position + 4:position + 2 + length])
            position = _jpeg_scan_end(data, position + 2 + length)
            continue
        position += 2 + length
    else:
        position = len(data)
    if frame is None:
        raise _malformed("undecodable_image", f"{what}: JPEG without a readable frame header (truncated?)")
    complete = (scans > 0 and position + 2 <= len(data) and data[position + 1] == JPEG_EOI
                and (progression is None or progression.complete))
    return Header("jpeg", frame.width, frame.height, frame.channels, frame.bit_depth, complete=complete)


def _tiff_entries(data: bytes, what: str) -> dict[int, tuple[int, int]]:
    """The first IFD's tags -> (count, value) for inline SHORT/LONG values (value None otherwise)."""
    order = "<" if data[:2] == b"II" else ">"
    (offset,) = struct.unpack(order + "I", data[4:8])
    (count,) = struct.unpack(order + "H", data[offset:offset + 2])
    entries: dict[int, tuple[int, int | None]] = {}
    for index in range(count):
        start = offset + 2 + 12 * index
        tag, kind, values, raw = struct.unpack(order + "HHI4s", data[start:start + 12])
        if tag in entries:
            # libtiff and a header check could take different copies: 10 x 10 here, 8000 x 8000 decoded.
            raise _malformed("undecodable_image", f"{what}: TIFF with tag {tag} given twice")
        form = TIFF_TYPE_FORMATS.get(kind)
        value = struct.unpack(order + form, raw[:struct.calcsize(form)])[0] if form and values == 1 else None
        entries[tag] = (values, value)
    return entries


def _tiff_header(data: bytes, what: str) -> Header:
    try:
        entries = _tiff_entries(data, what)
    except struct.error:
        raise _malformed("undecodable_image", f"{what}: TIFF without a readable image header (truncated?)") from None

    def tag(number: int, name: str, default: int | None = None) -> int:
        count, value = entries.get(number, (1, default))
        if value is None or count != 1:
            raise _malformed("undecodable_image", f"{what}: TIFF without a single readable {name} (tag {number})")
        return value

    width, height = tag(TIFF_WIDTH, "ImageWidth"), tag(TIFF_HEIGHT, "ImageLength")
    samples = entries.get(TIFF_SAMPLES, (1, 1))[1]
    if samples != 1:
        return Header("tiff", width, height, samples)  # refused as wrong channels, never decoded
    bits, sample_format = tag(TIFF_BITS, "BitsPerSample", 1), tag(TIFF_SAMPLE_FORMAT, "SampleFormat", 1)
    compression = tag(TIFF_COMPRESSION, "Compression", 1)
    if compression not in TIFF_COMPRESSIONS:
        raise _unsupported(f"{what}: TIFF compression {compression} is not supported "
                           f"({', '.join(sorted(set(TIFF_COMPRESSIONS.values())))} are)")
    if tag(TIFF_PHOTOMETRIC, "PhotometricInterpretation", 1) not in (0, 1):
        raise _invalid("wrong_channels", f"{what}: a depth TIFF must be single-channel grey (photometric 0 or 1)")
    tile = None
    if TIFF_TILE_WIDTH in entries or TIFF_TILE_HEIGHT in entries:
        tile = (tag(TIFF_TILE_WIDTH, "TileWidth"), tag(TIFF_TILE_HEIGHT, "TileLength"))
    dtype = TIFF_DEPTH_KINDS.get((bits, sample_format))
    return Header("tiff", width, height, 1, bits, tile, None if dtype is None else np.dtype(dtype))


def _npy_header(data: bytes, what: str) -> tuple[Header, tuple[int, ...], bool, int]:
    """Header, shape, Fortran order and the offset of the array data."""
    stream = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(stream)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran_order, dtype = reader(stream)
    except Exception as error:  # numpy's header parser raises many kinds (tokenize's, ast's, its own)
        raise _malformed("undecodable_image", f"{what}: unreadable .npy header ({error})") from None
    if len(shape) != 2:
        raise _invalid("wrong_channels", f"{what}: .npy depth must be a 2-D H x W array, got shape {shape}")
    return Header("npy", int(shape[1]), int(shape[0]), 1, dtype=dtype), shape, fortran_order, stream.tell()


def read_header(data: bytes, what: str = "image") -> Header:
    """The declared format and size of an image file's bytes, without decoding it."""
    if not data:
        raise _malformed("empty_file", f"{what}: the file is empty")
    kind = sniff(data)
    if kind == "png":
        return _png_header(data, what)
    if kind == "jpeg":
        return _jpeg_header(data, what)
    if kind == "tiff":
        return _tiff_header(data, what)
    if kind == "npy":
        return _npy_header(data, what)[0]
    raise _unsupported(f"{what}: not a PNG, JPEG, TIFF or .npy file (not a readable image)")


def _check_size(header: Header, what: str, max_pixels: int) -> None:
    if header.width <= 0 or header.height <= 0:
        raise _malformed("undecodable_image", f"{what}: declares an empty image ({header.width} x {header.height})")
    if header.width * header.height > max_pixels:
        raise ImageError("too_large", "too_many_pixels",
                         f"{what}: {header.width} x {header.height} pixels is over the limit of {max_pixels} pixels")
    if max(header.width, header.height) > MAX_SIDE:
        raise ImageError("too_large", "too_many_pixels",
                         f"{what}: {header.width} x {header.height} pixels has a side over the decoder's limit of "
                         f"{MAX_SIDE} pixels")
    if header.tile is not None and (header.tile[0] * header.tile[1] > max_pixels or min(header.tile) <= 0):
        raise ImageError("too_large", "too_many_pixels",
                         f"{what}: TIFF tiles of {header.tile[0]} x {header.tile[1]} pixels are over the limit of "
                         f"{max_pixels} pixels")


def _check_complete(data: bytes, header: Header, what: str) -> None:
    # A truncated file would otherwise decode into a partly grey image without complaint.
    if header.format == "png" and PNG_END not in data[-32:]:
        raise _malformed("truncated_image", f"{what}: PNG ends before its IEND chunk (truncated)")
    if not header.complete:
        raise _malformed("truncated_image", f"{what}: JPEG ends before the image does (no end-of-image marker, or "
                                            "progressive scans missing): truncated")


def _imdecode(data: bytes, what: str) -> np.ndarray:
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error:
        image = None
    if image is None:
        raise _malformed("undecodable_image", f"{what}: the image data cannot be decoded (corrupt or truncated)")
    return image


def decode_rgb(data: bytes, max_pixels: int = DEFAULT_MAX_PIXELS, what: str = "rgb") -> np.ndarray:
    """A colour image's bytes as uint8 H x W x 3 in RGB order."""
    header = read_header(data, what)
    if header.format not in ("png", "jpeg"):
        raise _unsupported(f"{what}: must be PNG or JPEG, got {header.format.upper()}")
    _check_size(header, what, max_pixels)
    if header.bit_depth != 8:
        raise _invalid("wrong_bit_depth", f"{what}: must be 8-bit, the file is {header.bit_depth}-bit")
    if header.channels != 3:
        raise _invalid("wrong_channels", f"{what}: must have 3 colour channels, the file has {header.channels}")
    _check_complete(data, header, what)
    image = _imdecode(data, what)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise _invalid("wrong_channels", f"{what}: decodes to {image.shape} {image.dtype}, not H x W x 3 uint8")
    if header.format == "jpeg" and (image[-JPEG_BLOCK:, -JPEG_BLOCK:] == JPEG_FILL).all():
        # Scan data cut short (then an end marker) is filled with empty blocks: exactly mid-grey.
        raise _malformed("truncated_image", f"{what}: JPEG data ends before the image does (truncated)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB, dst=image)  # in place: no second full-size copy


def _scaled(values: np.ndarray, depth_scale: float | None, what: str) -> np.ndarray:
    if depth_scale is None:
        raise _invalid("wrong_bit_depth", f"{what}: integer depth ({values.dtype}) needs a depth_scale in metres per unit")
    if not depth_scale > 0:
        raise ValueError(f"depth_scale must be > 0, got {depth_scale}")
    metres = values.astype(np.float32)
    metres *= np.float32(depth_scale)  # in place: no second full-size array
    return metres


def decode_depth(data: bytes, max_pixels: int = DEFAULT_MAX_PIXELS, depth_scale: float | None = None,
                 what: str = "depth") -> np.ndarray:
    """A depth image's bytes as float32 H x W metres (holes kept as 0 / NaN for the inpainting).

    Float data (TIFF, .npy) is metres; integer data (16-bit PNG, uint16 TIFF/.npy, e.g. a
    RealSense z16 frame) needs ``depth_scale`` in metres per unit (0.001 for millimetres).
    """
    header = read_header(data, what)
    _check_size(header, what, max_pixels)
    if header.format == "jpeg":
        raise _unsupported(f"{what}: JPEG cannot hold depth; send a 16-bit PNG, TIFF or .npy")
    if header.format == "png":
        if header.channels != 1 or header.bit_depth != 16:
            raise _invalid("wrong_bit_depth", f"{what}: a depth PNG must be 16-bit single-channel (one channel), the "
                                              f"file is {header.bit_depth}-bit with {header.channels} channel(s)")
        _check_complete(data, header, what)
        image = _imdecode(data, what)
        if image.dtype != np.uint16 or image.ndim != 2:
            raise _invalid("wrong_bit_depth", f"{what}: decodes to {image.shape} {image.dtype}, not H x W uint16")
        return _scaled(image, depth_scale, what)
    if header.format == "tiff":
        if header.channels != 1:
            raise _invalid("wrong_channels", f"{what}: a depth TIFF must have one channel, the file has "
                                             f"{header.channels}")
        if header.dtype is None:
            raise _invalid("wrong_bit_depth", f"{what}: a depth TIFF must be float32 metres (or uint16), the file is "
                                              f"{header.bit_depth}-bit")
        image = _imdecode(data, what)
        if image.ndim != 2 or image.dtype != header.dtype:
            raise _invalid("wrong_channels", f"{what}: decodes to {image.shape} {image.dtype}, not H x W "
                                             f"{header.dtype}")
        return image if image.dtype == np.float32 else _scaled(image, depth_scale, what)
    header, shape, fortran_order, offset = _npy_header(data, what)
    dtype = header.dtype
    if dtype not in (np.dtype("<f4"), np.dtype(">f4"), np.dtype("<u2"), np.dtype(">u2")):
        raise _invalid("wrong_bit_depth", f"{what}: .npy depth must be float32 metres or uint16, got {dtype}")
    count = shape[0] * shape[1]
    if len(data) - offset < count * dtype.itemsize:
        raise _malformed("truncated_image", f"{what}: the .npy data ends before its {shape[0]} x {shape[1]} values")
    array = np.frombuffer(data, dtype, count, offset).reshape(shape, order="F" if fortran_order else "C")
    if dtype.kind == "f":
        return np.ascontiguousarray(array, dtype=np.float32)
    return _scaled(array, depth_scale, what)


# ----------------------------------------------------------------- raw frames
# The bare pixel bytes, row-major and little-endian, as in a ROS sensor_msgs/Image.
# Encoding -> (channels, dtype); the names are ROS's.
RAW_RGB_ENCODINGS = {"rgb8": (3, np.dtype(np.uint8)), "bgr8": (3, np.dtype(np.uint8))}
RAW_DEPTH_ENCODINGS = {"16UC1": (1, np.dtype("<u2")), "32FC1": (1, np.dtype("<f4"))}


def _raw_pixels(data: bytes, layout: tuple[int, np.dtype], encoding: str, width: int, height: int,
                max_pixels: int, what: str) -> np.ndarray:
    """A read-only view of ``data`` as ``height x width (x channels)``; the sizes are checked first,
    so a wrong or huge declaration costs nothing."""
    _check_size(Header("raw", width, height), what, max_pixels)
    channels, dtype = layout
    expected = width * height * channels * dtype.itemsize
    if len(data) != expected:
        raise _malformed("raw_size_mismatch",
                         f"{what}: {encoding} at {width} x {height} is {expected} bytes (width x height x {channels} "
                         f"channel(s) x {dtype.itemsize} byte(s)), the part has {len(data)}")
    shape = (height, width, channels) if channels > 1 else (height, width)
    return np.frombuffer(data, dtype).reshape(shape)


def decode_raw_rgb(data: bytes, encoding: str, width: int, height: int, max_pixels: int = DEFAULT_MAX_PIXELS,
                   what: str = "rgb") -> np.ndarray:
    """Raw ``rgb8`` / ``bgr8`` bytes as uint8 H x W x 3 in RGB order (a view of the bytes, not a copy)."""
    pixels = _raw_pixels(data, RAW_RGB_ENCODINGS[encoding], encoding, width, height, max_pixels, what)
    return pixels if encoding == "rgb8" else pixels[:, :, ::-1]


def decode_raw_depth(data: bytes, encoding: str, width: int, height: int, max_pixels: int = DEFAULT_MAX_PIXELS,
                     depth_scale: float = DEFAULT_DEPTH_SCALE, what: str = "depth") -> np.ndarray:
    """Raw ``32FC1`` (metres; a view of the bytes) or ``16UC1`` (units of ``depth_scale``) depth as float32 metres."""
    pixels = _raw_pixels(data, RAW_DEPTH_ENCODINGS[encoding], encoding, width, height, max_pixels, what)
    return pixels if encoding == "32FC1" else metres_from_units(pixels, depth_scale)


def metres_from_units(values: np.ndarray, depth_scale: float) -> np.ndarray:
    """Integer depth (units of ``depth_scale`` metres) as float32 metres."""
    return _scaled(values, depth_scale, "depth")


# ----------------------------------------------------------------- files
def _read_bytes(path) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no such image file: {p}")
    return p.read_bytes()


def read_rgb(path) -> np.ndarray:
    """uint8 ``H x W x 3`` in RGB order from a PNG or JPEG file."""
    return decode_rgb(_read_bytes(path), what=str(path))


def read_mask(path) -> np.ndarray:
    """uint8 ``H x W`` from an 8-bit single-channel PNG (an object mask, 0 = background)."""
    data, what = _read_bytes(path), str(path)
    header = read_header(data, what)
    if header.format != "png" or header.channels != 1 or header.bit_depth != 8:
        raise _invalid("wrong_channels", f"{what}: a mask must be an 8-bit single-channel PNG")
    _check_size(header, what, DEFAULT_MAX_PIXELS)
    _check_complete(data, header, what)
    return _imdecode(data, what)


def read_depth(path, depth_scale: float | None = None) -> np.ndarray:
    """float32 ``H x W`` depth in metres from a float TIFF (or an integer image with ``depth_scale``)."""
    return decode_depth(_read_bytes(path), depth_scale=depth_scale, what=str(path))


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
