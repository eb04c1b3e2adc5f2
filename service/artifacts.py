"""Reading files of a run folder, and nothing outside it.

A path is taken as its decoded segments; ``..``, ``.``, empty segments, a segment holding
``/``, ``\\`` or NUL (``%2F``, ``%5C``, ``%00`` decoded) and absolute paths are refused
before touching the disk. The file is then opened one segment at a time relative to the
folder's descriptor with ``O_NOFOLLOW`` (``openat``), so a symlink anywhere on the way —
even one planted after the check — is refused rather than followed.
"""

from __future__ import annotations

import contextlib
import errno
import mimetypes
import os
import stat
from pathlib import Path

from service.errors import ApiError

MAX_ARTIFACT = 512 << 20
TYPES = {".jsonl": "application/x-ndjson", ".rrd": "application/octet-stream",
         ".mcap": "application/octet-stream", ".txt": "text/plain; charset=utf-8",
         ".json": "application/json", ".png": "image/png"}


def _refuse(message: str, status: int = 400) -> ApiError:
    return ApiError(status, "bad_path" if status == 400 else "not_found", message,
                    [{"path": "path", "message": message}])


def check(segments: list[str]) -> list[str]:
    if not segments or segments == [""]:
        raise _refuse("name a file of the run folder")
    for seg in segments:
        if seg in ("", ".", ".."):
            raise _refuse("the path may not contain empty, '.' or '..' segments")
        if any(ch in seg for ch in "/\\\0"):
            raise _refuse("a path segment may not contain '/', '\\' or NUL")
    return segments


def _open(folder: Path, segments: list[str]) -> int:
    """A read descriptor of ``folder/segments...``, no symlink followed on the way."""
    flags = os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(folder, flags | os.O_DIRECTORY)
    except OSError:
        raise _refuse("no such file in the run folder", 404) from None
    seg = segments[0]
    try:
        for seg in segments[:-1]:
            nxt = os.open(seg, flags | os.O_DIRECTORY, dir_fd=fd)
            os.close(fd)
            fd = nxt
        seg = segments[-1]
        leaf = os.open(seg, flags, dir_fd=fd)
    except OSError as exc:
        link = exc.errno == errno.ELOOP or _is_link(seg, fd)
        os.close(fd)
        if link:
            raise _refuse("symbolic links are not served") from None
        raise _refuse("no such file in the run folder", 404) from None
    os.close(fd)
    return leaf


def _is_link(name: str, dir_fd: int) -> bool:
    try:
        return stat.S_ISLNK(os.lstat(name, dir_fd=dir_fd).st_mode)
    except OSError:
        return False


def read(folder: Path, segments: list[str], missing_ok: bool = False) -> bytes | None:
    try:
        fd = _open(folder, check(segments))
    except ApiError as exc:
        if missing_ok and exc.status == 404:
            return None
        raise
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise _refuse("not a regular file")
    with contextlib.closing(os.fdopen(fd, "rb")) as f:
        if st.st_size > MAX_ARTIFACT:
            raise ApiError(413, "too_large", "the file is too large to serve",
                           [{"path": "path", "message": f"{st.st_size} bytes"}])
        return f.read()


def read_typed(folder: Path, segments: list[str]) -> tuple[bytes, str]:
    data = read(folder, segments)
    ext = os.path.splitext(segments[-1])[1].lower()
    ctype = TYPES.get(ext) or mimetypes.guess_type(segments[-1])[0] or "application/octet-stream"
    return data, ctype
