"""The image header parsers of grasp.imageio under hostile input, in-process (seconds).

Hypothesis builds valid PNG, JPEG, TIFF and .npy files, then mutates the fields the parsers read
(sizes, channels, bits, sample formats, TIFF tags, JPEG scans, .npy shapes and types) and cuts or
flips bytes: every input is either decoded within the limits or refused with an ``ImageError``
(a 4xx in the service), never another exception and never an array over the limits. The hostile
files of the hardening review are checked one by one, with the time each takes.
"""
from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grasp.imageio import JPEG_MAX_SCANS, MAX_SIDE, REASONS, ImageError, decode_depth, decode_rgb
from tests.support.reliability import (jpeg_file, npy_file, npy_with_header, png_file, repeated_scans,
                                            tiff_declaring, tiff_entry_offsets, tiff_file, tiff_with_a_second_size,
                                            with_tiff_tag)

MAX_PIXELS = 64 * 64  # small, so that an array over the limit would show
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
QUICK_SECONDS = 0.5  # what refusing a hostile file may take, on a busy 2-core machine


# ----------------------------------------------------------------- what every input must do
def assert_decoded_within_limits_or_refused(decode, data: bytes, channels: int) -> None:
    try:
        array = decode(data)
    except ImageError as error:
        assert error.reason in REASONS and error.code and len(error.detail) > 10, error
        return
    assert array.size <= MAX_PIXELS * channels, array.shape
    assert array.ndim == (3 if channels == 3 else 2)
    assert array.dtype == (np.uint8 if channels == 3 else np.float32)


def rgb(data: bytes) -> np.ndarray:
    return decode_rgb(data, MAX_PIXELS)


def depth(data: bytes) -> np.ndarray:
    return decode_depth(data, MAX_PIXELS, 0.001)


def mutated(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    buffer = bytearray(data)
    for position, value in flips:
        buffer[position % len(buffer)] = value
    return bytes(buffer[:cut] if cut else buffer)


SIDES = st.one_of(st.integers(0, 80), st.sampled_from([2**16 - 1, 2**20, 2**20 + 1, 2**31 - 1, 2**32 - 1]))
FLIPS = st.lists(st.tuples(st.integers(0, 200), st.integers(0, 255)), max_size=4)
CUTS = st.one_of(st.none(), st.integers(1, 400))


# ----------------------------------------------------------------- the fuzzers
@FUZZ
@given(width=SIDES, height=SIDES, bit_depth=st.sampled_from([1, 2, 4, 8, 16, 3, 0, 255]),
       colour_type=st.sampled_from([0, 2, 3, 4, 6, 1, 7]), flips=FLIPS, cut=CUTS, as_depth=st.booleans())
def test_png_headers(width, height, bit_depth, colour_type, flips, cut, as_depth):
    data = png_file(width, height, bit_depth, colour_type, rows=b"\x00" * 64)
    data = mutated(data, [(33 + p, v) for p, v in flips], cut)  # flips after the IHDR keep the header
    assert_decoded_within_limits_or_refused(depth if as_depth else rgb, data, 1 if as_depth else 3)


@FUZZ
@given(width=SIDES, height=SIDES, components=st.integers(0, 5), precision=st.sampled_from([8, 12, 16, 0]),
       progressive=st.booleans(), extra_scans=st.integers(0, 2 * JPEG_MAX_SCANS), flips=FLIPS, cut=CUTS)
def test_jpeg_headers(width, height, components, precision, progressive, extra_scans, flips, cut):
    data = jpeg_file(progressive=progressive)
    if progressive and extra_scans:
        data = repeated_scans(data, extra_scans)
    sof = max(data.find(b"\xff\xc0"), data.find(b"\xff\xc2"))
    header = bytearray(data)
    header[sof + 4:sof + 10] = struct.pack(">BHHB", precision, height & 0xFFFF, width & 0xFFFF, components)
    assert_decoded_within_limits_or_refused(rgb, mutated(bytes(header), flips, cut), 3)


TIFF_TAGS = st.sampled_from([256, 257, 258, 259, 262, 273, 277, 278, 279, 284, 317, 322, 323, 339])
TIFF_VALUES = st.one_of(st.integers(0, 70), st.sampled_from([5, 8, 32946, 32773, 7, 34712, 2**16, 2**31, 2**32 - 1]))


@FUZZ
@given(base=st.sampled_from(["float32", "uint16", "float64", "rgb"]),
       edits=st.lists(st.tuples(TIFF_TAGS, TIFF_VALUES, st.one_of(st.none(), TIFF_TAGS)), max_size=4),
       flips=FLIPS, cut=CUTS)
def test_tiff_headers(base, edits, flips, cut):
    shapes = {"float32": ((6, 8), np.float32), "uint16": ((6, 8), np.uint16), "float64": ((6, 8), np.float64),
              "rgb": ((6, 8, 3), np.uint8)}
    shape, dtype = shapes[base]
    data = tiff_file(np.arange(np.prod(shape)).reshape(shape).astype(dtype))
    for tag, value, as_tag in edits:
        if tag in tiff_entry_offsets(data):
            data = with_tiff_tag(data, tag, value, as_tag)
    assert_decoded_within_limits_or_refused(depth, mutated(data, flips, cut), 1)


NPY_DTYPES = st.sampled_from(["<f4", ">f4", "<u2", ">u2", "<f8", "|u1", "|O", "<i4", "V4", "<U3", "nonsense"])
NPY_DIMS = st.lists(st.one_of(st.integers(-2, 70), st.just(2**40)), min_size=0, max_size=3)


@FUZZ
@given(descr=NPY_DTYPES, shape=NPY_DIMS, fortran=st.booleans(), payload=st.integers(0, 64 * 64 * 4 + 8),
       flips=FLIPS)
def test_npy_headers(descr, shape, fortran, payload, flips):
    header = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': ({', '.join(map(str, shape))}{',' if len(shape) == 1 else ''}), }}"
    data = npy_with_header(header, bytes(payload))
    assert_decoded_within_limits_or_refused(depth, mutated(data, [(10 + p, v) for p, v in flips], None), 1)


def test_valid_files_of_each_kind_decode():
    # The fuzzers' starting points are real files: they decode (so mutations start from something real).
    assert rgb(png_file(5, 4)).shape == (4, 5, 3)
    assert rgb(jpeg_file(40, 30, progressive=True)).shape == (30, 40, 3)
    assert depth(tiff_file(np.full((6, 8), 0.7, np.float32))).shape == (6, 8)
    np.testing.assert_allclose(depth(tiff_file(np.full((6, 8), 700, np.uint16))), 0.7)
    np.testing.assert_array_equal(depth(npy_file(np.eye(3, dtype=">f4"))), np.eye(3))


# ----------------------------------------------------------------- the hostile files, one by one
def refused(decode, data: bytes, max_pixels: int = 4096 * 4096) -> ImageError:
    start = time.perf_counter()
    with pytest.raises(ImageError) as caught:
        decode(data, max_pixels)
    assert time.perf_counter() - start < QUICK_SECONDS
    return caught.value


def test_tiff_with_a_second_size_tag_is_refused_before_decoding():
    # libtiff took the first size, a header check that keeps the last one the second.
    error = refused(decode_depth, tiff_with_a_second_size())
    assert (error.reason, error.code) == ("malformed", "undecodable_image") and "twice" in error.detail


def test_tiff_samples_bits_and_format_are_checked_before_decoding():
    # 4096 x 4096 x 4 float64 (512 MB decoded) from a few bytes: refused on its header.
    error = refused(decode_depth, tiff_declaring(4096, 4096, np.zeros((4, 4, 4), np.float64)))
    assert (error.reason, error.code) == ("invalid", "wrong_channels") and "4" in error.detail
    error = refused(decode_depth, tiff_declaring(4096, 4096, np.zeros((4, 4), np.float64)))
    assert (error.reason, error.code) == ("invalid", "wrong_bit_depth") and "64-bit" in error.detail


def test_tiff_tiles_larger_than_the_limit_are_refused():
    data = tiff_file(np.zeros((4, 4), np.float32))
    data = with_tiff_tag(with_tiff_tag(data, 278, 60000, as_tag=322), 279, 60000, as_tag=323)
    assert refused(decode_depth, data).reason in ("too_large", "malformed")


def test_progressive_jpeg_with_repeated_scans_is_refused_on_its_scan_count():
    data = repeated_scans(jpeg_file(320, 240, progressive=True), 300)
    error = refused(decode_rgb, data)
    assert (error.reason, error.code) == ("invalid", "too_many_scans")
    assert rgb(repeated_scans(jpeg_file(40, 30, progressive=True), JPEG_MAX_SCANS - 10)).shape == (30, 40, 3)


def test_truncated_jpeg_is_refused():
    data = jpeg_file(320, 240)
    for cut in (data[:len(data) // 2], data[:len(data) // 2] + b"\xff\xd9"):  # with an end marker put back
        error = refused(decode_rgb, cut)
        assert (error.reason, error.code) == ("malformed", "truncated_image")


def test_progressive_jpeg_cut_before_its_last_scan_is_refused_with_the_end_marker_put_back():
    data = jpeg_file(320, 240, progressive=True)
    scans = [i for i in range(len(data) - 1) if data[i:i + 2] == b"\xff\xda"]
    assert len(scans) >= 5
    # Cut in each scan but the last (header or data), then an end marker: libjpeg would decode
    # each without error, the missing refinements as zeros.
    for start, end in zip(scans, scans[1:]):
        for cut in (start + 4, (start + end) // 2):
            error = refused(decode_rgb, data[:cut] + b"\xff\xd9")
            assert (error.reason, error.code) == ("malformed", "truncated_image"), cut
    assert decode_rgb(data).shape == (240, 320, 3)


def test_png_wider_than_the_decoder_says_why():
    error = refused(decode_rgb, png_file(MAX_SIDE + 1, 1))
    assert error.code == "too_many_pixels" and f"decoder's limit of {MAX_SIDE}" in error.detail
