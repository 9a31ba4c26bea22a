"""service.multipart: the file parts of a multipart body come back byte for byte however the body
is cut into chunks, and every malformed body is a MultipartError that says what is wrong."""
from __future__ import annotations

import asyncio
import os

import httpx
import pytest

from service.multipart import MultipartError, file_parts

# Binary data holding what starts like a boundary ("\r\n--"), so the parser must look behind.
TRICKY = b"\r\n--\r\n-" + os.urandom(3000) + b"\r\n--notit\r\n" + os.urandom(2000) + b"\r\n"


def encoded(files: dict, data: dict | None = None) -> tuple[bytes, str]:
    """The body and Content-Type httpx (the project's client library) sends for these parts."""
    request = httpx.Request("POST", "http://service/grasp", files=files, data=data)
    return request.read(), request.headers["content-type"]


def parse(body: bytes, content_type: str, chunk: int = 65536, max_files: int = 2, max_fields: int = 16):
    async def chunks():
        for start in range(0, len(body), chunk):
            yield body[start:start + chunk]
    return asyncio.run(file_parts(chunks(), content_type, max_files, max_fields))


@pytest.mark.parametrize("chunk", [1, 7, 4096, 1 << 20])
def test_files_come_back_byte_for_byte_whatever_the_chunks(chunk):
    rgb, depth = TRICKY + os.urandom(10_000), os.urandom(5000) + TRICKY
    body, content_type = encoded({"rgb": ("rgb", rgb), "depth": ("depth", depth)}, {"note": "a text field"})
    parts = parse(body, content_type, chunk)
    assert parts == {"rgb": rgb, "depth": depth, "note": None}
    assert all(type(value) is bytes for value in (parts["rgb"], parts["depth"]))


def test_empty_file_and_text_field_are_told_apart():
    body, content_type = encoded({"rgb": ("rgb", b"")}, {"depth": "text"})
    assert parse(body, content_type) == {"rgb": b"", "depth": None}


def test_the_last_part_of_a_name_counts():
    body, content_type = encoded([("rgb", ("a", b"first")), ("rgb", ("b", b"second"))])
    assert parse(body, content_type) == {"rgb": b"second"}


@pytest.mark.parametrize("content_type, body, message", [
    ("multipart/form-data", b"--x\r\nbroken", "no boundary"),
    ("multipart/form-data; boundary=x", b"--x\r\nContent-Disposition: form-data; name=\"rgb\"; filename=\"r\"\r\n\r\n"
                                        b"data", "ends before the closing boundary"),
    ("multipart/form-data; boundary=x", b"--x\r\nContent-Disposition: form-data\r\n\r\ndata\r\n--x--\r\n", "no name"),
    ("multipart/form-data; boundary=x", b"not a multipart body at all", "boundary"),
])
def test_malformed_bodies_say_what_is_wrong(content_type, body, message):
    with pytest.raises(MultipartError, match=message):
        parse(body, content_type)


def test_part_counts_are_bounded():
    three_files, content_type = encoded([(name, (name, b"x")) for name in ("a", "b", "c")])
    with pytest.raises(MultipartError, match="more than 2 files"):
        parse(three_files, content_type)
    fields, content_type = encoded({"rgb": ("rgb", b"x")}, {f"f{i}": "v" for i in range(5)})
    with pytest.raises(MultipartError, match="more than 4 fields"):
        parse(fields, content_type, max_fields=4)
