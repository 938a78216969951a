"""The files of a ``multipart/form-data`` body (``POST /v1/estimate``'s image sets), parsed with python-multipart as
the body streams in, each part's bytes joined once at its end. (Starlette's form spools every file through a
temporary file and copies its bytes three times: about 4 ms of the event loop per image set of 3 cameras at
640x480, against about 1 ms here.)"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header

from services.api.estimates import Files

if TYPE_CHECKING:
    from python_multipart.multipart import MultipartCallbacks

MAX_PARTS = 64


class FormError(ValueError):
    """A body that is not a form of files, one per field; the message names the problem."""


class _Parts:
    """python-multipart's callbacks: each part's headers and data, kept as the parser finds them."""

    def __init__(self) -> None:
        self.files: Files = {}
        self._field, self._value = b"", b""
        self._headers: dict[bytes, bytes] = {}
        self._name: str = ""
        self._content_type: str | None = None
        self._chunks: list[memoryview] = []

    def on_part_begin(self) -> None:
        self._headers, self._chunks = {}, []

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._value += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._field.lower()] = self._value
        self._field, self._value = b"", b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self._headers.get(b"content-disposition", b""))
        if b"name" not in options:
            raise FormError('a part without a name: its Content-Disposition must give name="..."')
        self._name = options[b"name"].decode("utf-8", "replace")
        if b"filename" not in options:
            raise FormError(f"field {self._name!r} must be a file")
        if self._name in self.files:
            raise FormError(f"field {self._name!r} is given twice: send one file per field")
        if len(self.files) >= MAX_PARTS:
            raise FormError(f"more than {MAX_PARTS} files")
        ctype = self._headers.get(b"content-type")
        self._content_type = None if ctype is None else ctype.decode("latin-1").strip()

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        self._chunks.append(memoryview(data)[start:end])  # the chunk itself, copied once at the part's end

    def on_part_end(self) -> None:
        self.files[self._name] = (b"".join(self._chunks), self._content_type)
        self._chunks = []


async def form_files(content_type: str, body: AsyncIterator[bytes]) -> Files:
    """The file parts of the ``multipart/form-data`` body ``body`` (its chunks as they stream in, of the
    ``content_type`` header that gives the boundary), by field name: their bytes and content type (None where a
    part gives none). Raises :class:`FormError` for no boundary, a malformed body, a part that is not a file (no
    filename) or has no name, a field given twice, or more than ``MAX_PARTS`` files."""
    _, params = parse_options_header(content_type)
    if b"boundary" not in params:
        raise FormError("the multipart body's Content-Type gives no boundary")
    parts = _Parts()
    callbacks: MultipartCallbacks = {
        "on_part_begin": parts.on_part_begin,
        "on_header_field": parts.on_header_field,
        "on_header_value": parts.on_header_value,
        "on_header_end": parts.on_header_end,
        "on_headers_finished": parts.on_headers_finished,
        "on_part_data": parts.on_part_data,
        "on_part_end": parts.on_part_end,
    }
    try:
        parser = MultipartParser(params[b"boundary"], callbacks)
        async for chunk in body:
            parser.write(bytes(chunk))
        parser.finalize()
    except MultipartParseError as exc:
        raise FormError(f"not a readable multipart body: {exc}") from exc
    return parts.files
