"""The HTTP/1.1 wire, for :mod:`service.app`'s handler: the request line, the header block,
the response head. A leaf module (stdlib only).

``http.server`` parses headers with the ``email`` package (``http.client.parse_headers``: a
feed parser built for MIME messages: ~56 us of the ~345 us of handler CPU a one-event
``POST /runs/{id}/events`` cost, ~20 us here); :func:`read_headers` reads the same block with
the same limits (at most :data:`MAX_HEADERS` lines, its blank line included, of at most
:data:`MAX_LINE` bytes, else 431) into a small case-insensitive :class:`Headers`. Where the two
differ, this one is the stricter: a line that is not ``name: value`` (no colon, a space in or
before the name, a folded continuation line, a bare CR or a NUL) is a 400, where the feed
parser silently ended the headers there and read the rest as body.
"""

from __future__ import annotations

import re
import time
from email.utils import formatdate

MAX_LINE = 65536     # bytes in one header line (http.client's _MAXLINE)
MAX_HEADERS = 100    # header lines in one request (http.client's _MAXHEADERS)
TOKEN_RE = re.compile(r"[!#$%&'*+.^_`|~0-9A-Za-z-]+")  # a field name (RFC 9110 token)
BAD_VALUE_RE = re.compile(r"[\r\0]")


class WireError(Exception):
    """A request the handler answers with ``status`` and closes: ``message`` and ``explain``
    as ``BaseHTTPRequestHandler.send_error`` takes them."""

    def __init__(self, status: int, message: str, explain: str | None = None):
        super().__init__(message)
        self.status, self.message, self.explain = status, message, explain


class Headers:
    """A request's headers: names case-insensitive, ``get`` the first of a repeated name and
    ``get_all`` every one of them (as ``email.message.Message``, which it replaces)."""

    __slots__ = ("_items", "_first")

    def __init__(self, items: list[tuple[str, str]]):
        self._items = items
        self._first: dict[str, str] = {}
        for name, value in items:
            self._first.setdefault(name.lower(), value)

    def get(self, name: str, default=None):
        return self._first.get(name.lower(), default)

    def __getitem__(self, name: str):
        return self._first.get(name.lower())

    def get_all(self, name: str, default=None) -> list[str] | None:
        key = name.lower()
        values = [v for k, v in self._items if k.lower() == key]
        return values or default

    def __contains__(self, name: str) -> bool:
        return name.lower() in self._first

    def items(self) -> list[tuple[str, str]]:
        return list(self._items)

    def keys(self) -> list[str]:
        return [k for k, _ in self._items]

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self):
        return iter(self.keys())

    def __repr__(self) -> str:
        return f"Headers({self._items!r})"


def read_headers(rfile) -> Headers:
    """The header block from ``rfile`` (a buffered binary reader), through its blank line.

    431 for a line over :data:`MAX_LINE` bytes or over :data:`MAX_HEADERS` lines, the blank one
    counted (as http.client counts: 99 headers pass, 100 do not); 400 for a line that is not
    ``name: value``. Bytes are read as ISO-8859-1 (as ``http.client``); a
    value keeps its trailing spaces and tabs (so ``Content-Length: 2 `` is not a number)."""
    items: list[tuple[str, str]] = []
    while True:
        line = rfile.readline(MAX_LINE + 1)
        if len(line) > MAX_LINE:
            raise WireError(431, "Line too long",
                            f"got more than {MAX_LINE} bytes when reading header line")
        if len(items) >= MAX_HEADERS:  # this line, blank or not, is one too many
            raise WireError(431, "Too many headers", f"got more than {MAX_HEADERS} headers")
        if line in (b"\r\n", b"\n", b""):
            return Headers(items)
        text = line.decode("iso-8859-1")
        text = text[:-2] if text.endswith("\r\n") else text.rstrip("\n")
        name, colon, value = text.partition(":")
        if not colon or not TOKEN_RE.fullmatch(name) or BAD_VALUE_RE.search(value):
            raise WireError(400, "Bad header line", f"not 'name: value': {text[:80]!r}"
                            + (" (a folded line)" if text[:1] in (" ", "\t") else ""))
        items.append((name, value.lstrip(" \t")))


def parse_request_line(line: str) -> tuple[str, str, str, bool]:
    """``(command, path, version, keep_alive)`` of an HTTP/1.0 or 1.1 request line (as
    ``BaseHTTPRequestHandler.parse_request`` reads it: ``keep_alive`` is the version's
    default, before any ``Connection`` header). HTTP/0.9 (two words) is refused with a 400,
    HTTP/2 and later with a 505. A path starting ``//`` is reduced to one ``/`` (gh-87389)."""
    words = line.split()
    if len(words) == 2:
        raise WireError(400, "HTTP/0.9 is not supported: send HTTP/1.0 or HTTP/1.1")
    if len(words) < 3:
        raise WireError(400, f"Bad request syntax ({line!r})")
    version = words[-1]
    numbers = version[5:].split(".") if version.startswith("HTTP/") else []
    if len(numbers) != 2 or not all(n.isascii() and n.isdigit() and len(n) <= 10
                                    for n in numbers):
        raise WireError(400, f"Bad request version ({version!r})")
    major, minor = int(numbers[0]), int(numbers[1])
    if major >= 2:
        raise WireError(505, f"Invalid HTTP version ({version[5:]})")
    if len(words) > 3:
        raise WireError(400, f"Bad request syntax ({line!r})")
    command, path = words[0], words[1]
    if path.startswith("//"):
        path = "/" + path.lstrip("/")
    return command, path, version, (major, minor) >= (1, 1)


_date: tuple[int, str] = (0, "")


def http_date() -> str:
    """The ``Date`` header's value, formatted once a second."""
    global _date
    now = int(time.time())
    if _date[0] != now:
        _date = (now, formatdate(now, usegmt=True))
    return _date[1]
