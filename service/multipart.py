"""The file parts of a multipart/form-data body, parsed as it arrives, each kept in memory.

Starlette's form parser copies every file part through a SpooledTemporaryFile (an await per chunk,
and above 1 MB each chunk's write goes to disk through a worker thread), and the route then reads
it back: three copies of each byte. The service decodes each image from one buffer anyway (the
body is bounded by the body limit), so here python-multipart is fed each chunk as it comes, the
pieces of a file are views of those chunks, and each file is joined once: one copy. Fresh memory
is the cost that matters (page faults, about 0.3 ms a MB), not the parsing.
"""
from __future__ import annotations

from collections.abc import AsyncIterator

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header


class MultipartError(ValueError):
    """The body is not a well-formed multipart/form-data body (the message says why)."""


class _Part:
    def __init__(self) -> None:
        self.header_name = bytearray()
        self.header_value = bytearray()
        self.disposition = b""
        self.pieces: list[bytes | memoryview] = []


def boundary_of(content_type: str) -> bytes:
    _, options = parse_options_header(content_type)
    boundary = options.get(b"boundary")
    if not boundary:
        raise MultipartError("the Content-Type has no boundary")
    return boundary


async def file_parts(chunks: AsyncIterator[bytes], content_type: str, max_files: int,
                     max_fields: int) -> dict[str, bytes | None]:
    """Each part's name -> its content where the part is a file (it has a filename), None where it is
    a text field; of parts with the same name the last counts."""
    parts: dict[str, bytes | None] = {}
    counts = {"files": 0, "fields": 0}
    current = _Part()
    ended = False

    def on_part_begin() -> None:
        nonlocal current
        current = _Part()

    def on_header_field(data, start, end) -> None:
        current.header_name += data[start:end]

    def on_header_value(data, start, end) -> None:
        current.header_value += data[start:end]

    def on_header_end() -> None:
        if bytes(current.header_name).lower() == b"content-disposition":
            current.disposition = bytes(current.header_value)
        current.header_name.clear()
        current.header_value.clear()

    def on_part_data(data, start, end) -> None:
        # A view where the data cannot change under it (a chunk, or the boundary when the data held
        # something that started like it).
        current.pieces.append(memoryview(data)[start:end] if isinstance(data, bytes) else bytes(data[start:end]))

    def on_part_end() -> None:
        _, options = parse_options_header(current.disposition)
        if b"name" not in options:
            raise MultipartError("a part's Content-Disposition has no name")
        is_file = b"filename" in options
        kind, limit = ("files", max_files) if is_file else ("fields", max_fields)
        counts[kind] += 1
        if counts[kind] > limit:
            raise MultipartError(f"more than {limit} {kind}")
        parts[options[b"name"].decode("utf-8", "replace")] = b"".join(current.pieces) if is_file else None

    def on_end() -> None:
        nonlocal ended
        ended = True

    parser = MultipartParser(boundary_of(content_type), {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_part_data": on_part_data, "on_part_end": on_part_end,
        "on_end": on_end})
    try:
        async for chunk in chunks:
            parser.write(chunk)
    except FormParserError as error:
        raise MultipartError(str(error) or "malformed") from None
    if not ended:
        raise MultipartError("the body ends before the closing boundary")
    return parts
