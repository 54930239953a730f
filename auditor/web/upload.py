"""Streaming multipart upload of one log file to a temporary file, with limits.

The body is parsed chunk by chunk (python-multipart's ``MultipartParser``) as it arrives and the
``file`` part is written straight to disk: nothing is held whole in memory. The upload is refused

* with 413 as soon as the declared ``Content-Length`` or the bytes received exceed the limit
  (the file is not kept), and
* with 415 as soon as the first bytes show no known log format (``parsers.detect_format`` on the
  bytes received so far).

After a refusal mid-body the rest of the body is read and discarded up to ``DRAIN_BYTES`` so the
client, still sending, receives the answer instead of a reset connection.
"""

from __future__ import annotations

import os
import re
import tempfile
import unicodedata

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header

from parsers import LogError, detect_format

DRAIN_BYTES = 16 << 20
MAGIC_BYTES = 16
MULTIPART_SLACK = 64 << 10     # boundary lines and part headers around the file


class UploadError(Exception):
    """An upload refused with an HTTP status and a one-line message."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def display_name(raw: str | None) -> str:
    """The client's file name for display only: its last path component, without control
    characters, at most 200 characters. It is never used as a path."""
    name = re.split(r"[\\/]", raw or "")[-1]
    name = "".join(ch for ch in name if unicodedata.category(ch)[0] != "C").strip()
    return (name or "upload")[:200]


class _Sink:
    """Receives the multipart parser's callbacks; writes the ``file`` part to ``path``."""

    def __init__(self, path: str, limit: int):
        self.path, self.limit = path, limit
        self.fh = None
        self.size = 0
        self.filename: str | None = None
        self.found = False
        self.checked = False
        self._field = b""
        self._value = b""
        self._headers: dict[bytes, bytes] = {}
        self._in_file = False
        self.done_file = False

    def callbacks(self) -> dict:
        return {"on_part_begin": self.part_begin, "on_header_field": self.header_field,
                "on_header_value": self.header_value, "on_header_end": self.header_end,
                "on_headers_finished": self.headers_finished, "on_part_data": self.part_data,
                "on_part_end": self.part_end}

    def part_begin(self):
        self._headers, self._field, self._value = {}, b"", b""

    def header_field(self, data, start, end):
        self._field += data[start:end]

    def header_value(self, data, start, end):
        self._value += data[start:end]

    def header_end(self):
        self._headers[self._field.lower()] = self._value
        self._field, self._value = b"", b""

    def headers_finished(self):
        _, options = parse_options_header(self._headers.get(b"content-disposition", b""))
        name = options.get(b"name", b"").decode("utf-8", "replace")
        self._in_file = name == "file" and not self.found
        if self._in_file:
            self.found = True
            self.filename = display_name(options.get(b"filename", b"").decode("utf-8", "replace"))
            self.fh = open(self.path, "wb")

    def part_data(self, data, start, end):
        if not self._in_file:
            return
        chunk = data[start:end]
        self.size += len(chunk)
        if self.size > self.limit:
            raise UploadError(413, f"{self.filename}: upload larger than the server's limit of "
                                   f"{self.limit / 2**20:g} MB (--max-upload-mb)")
        self.fh.write(chunk)
        if not self.checked and self.size >= MAGIC_BYTES:
            self.check_magic()

    def check_magic(self):
        self.checked = True
        self.fh.flush()
        try:
            detect_format(self.path)
        except LogError as exc:
            raise UploadError(415, f"{self.filename}: {exc.problem}")

    def part_end(self):
        if self._in_file:
            self._in_file = False
            self.done_file = True
            if not self.checked:
                self.check_magic()
            self.fh.close()

    def close(self):
        if self.fh is not None and not self.fh.closed:
            self.fh.close()


async def receive_upload(request, directory: str, limit_bytes: int) -> tuple[str, str, int]:
    """Stream the request's multipart ``file`` part into a new file in ``directory``.

    Returns ``(path, display filename, size)``. Raises :class:`UploadError` (400, 413, 415);
    the partial file is removed on any error, including a client that disconnects.
    """
    ctype, options = parse_options_header(request.headers.get("content-type", ""))
    if ctype != b"multipart/form-data" or not options.get(b"boundary"):
        raise UploadError(400, "expected a multipart/form-data upload with the log in the field 'file'")
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit_bytes + MULTIPART_SLACK:
        raise UploadError(413, f"upload of {int(declared) / 2**20:.1f} MB is larger than the server's limit of "
                               f"{limit_bytes / 2**20:g} MB (--max-upload-mb)")
    fd, path = tempfile.mkstemp(prefix="upload-", suffix=".log", dir=directory)
    os.close(fd)
    sink = _Sink(path, limit_bytes)
    parser = MultipartParser(options[b"boundary"], sink.callbacks())
    stream = request.stream()
    try:
        async for chunk in stream:
            parser.write(chunk)
        parser.finalize()
        if not sink.done_file:
            raise UploadError(400, "no complete 'file' field in the upload")
        return path, sink.filename or "upload", sink.size
    except (UploadError, FormParserError) as exc:
        sink.close()
        _remove(path)
        await _drain(stream)
        if isinstance(exc, UploadError):
            raise
        raise UploadError(400, f"malformed multipart upload ({exc})") from None
    except BaseException:   # client disconnect, cancelled request, malformed body
        sink.close()
        _remove(path)
        raise
    finally:
        sink.close()


async def _drain(stream) -> None:
    seen = 0
    try:
        async for chunk in stream:
            seen += len(chunk)
            if seen > DRAIN_BYTES:
                return
    except Exception:   # the client went away: nothing left to answer
        return


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
