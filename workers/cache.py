"""The content-addressed stage cache: ``ROOT/<kind>/<key>/`` folders, written atomically.

An entry is built in a private temporary folder beside its final place and renamed into it in
one ``rename(2)``: a reader sees either no entry or a complete one, never a half-written one.
When two processes race for one key, :meth:`Cache.build` serialises them with an advisory lock
(``flock`` on ``ROOT/<kind>/<key>.lock``, released by the kernel if its holder dies), so the
second one waits and then reuses the first one's entry instead of doing the work again; and
even writers that skip the lock leave exactly one intact entry, because the loser's rename
fails on the existing folder and its copy is discarded.

Scratch state that must survive a crash (training checkpoints) lives in
``ROOT/<kind>/<key>.partial/`` and is written file by file with :func:`atomic_write`.

**Fresh builds** (``Cache(root, fresh_after=T)``, what a forced run gets, ``T`` its creation
time): an entry (or a checkpoint) built before ``T`` counts as missing, so the stage runs again
and its result *replaces* the old entry (the old folder is renamed aside and deleted; run
folders keep their hard links to its files). What was built at or after ``T`` (by another run
of the same forced sweep, or by this run's own earlier attempt) is reused: a forced sweep
computes each shared stage once, afresh. An entry's build time is its folder's mtime, set
when it is published.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

KINDS = ("demos", "models", "evals")


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            os.fchmod(f.fileno(), 0o644)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_json(path: Path, obj) -> None:
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


class Cache:
    def __init__(self, root: str | Path, fresh_after: float | None = None):
        self.root, self.fresh_after = Path(root), fresh_after

    def fresh(self, path: Path) -> bool:
        """Whether ``path`` (an entry or a checkpoint) may be reused: built at or after
        ``fresh_after`` (always, without one)."""
        return self.fresh_after is None or path.stat().st_mtime >= self.fresh_after

    def _dir(self, kind: str) -> Path:
        if kind not in KINDS:
            raise ValueError(f"unknown cache kind {kind!r}; valid: {', '.join(KINDS)}")
        d = self.root / kind
        d.mkdir(parents=True, exist_ok=True)
        return d

    def path(self, kind: str, key: str) -> Path:
        if not key or not all(c in "0123456789abcdef" for c in key):
            raise ValueError(f"cache keys are lowercase hex, got {key!r}")
        return self._dir(kind) / key

    def get(self, kind: str, key: str) -> Path | None:
        """The complete entry for ``key`` (built after ``fresh_after``), or None."""
        p = self.path(kind, key)
        return p if p.is_dir() and self.fresh(p) else None

    def partial(self, kind: str, key: str) -> Path:
        """``<key>.partial/``: crash-surviving scratch space for building ``key``."""
        p = self.path(kind, key).with_name(f"{key}.partial")
        p.mkdir(parents=True, exist_ok=True)
        return p

    @contextlib.contextmanager
    def lock(self, kind: str, key: str) -> Iterator[None]:
        """Hold the exclusive build lock of ``key`` (blocks while another process holds it)."""
        lock_path = self.path(kind, key).with_name(f"{key}.lock")
        with open(lock_path, "a+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def put(self, kind: str, key: str, fill: Callable[[Path], None]) -> Path:
        """Build an entry with ``fill(tmp_dir)`` and publish it atomically.

        If the entry appeared meanwhile (another writer won), ours is discarded and theirs is
        returned: one intact entry either way. A stale entry (built before ``fresh_after``) is
        replaced by ours.
        """
        final = self.path(kind, key)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=final.parent))
        tmp.chmod(0o755)
        try:
            fill(tmp)
            os.utime(tmp)  # the entry's build time (Cache.fresh)
            old = None
            if final.is_dir() and not self.fresh(final):  # a forced run's fresh result
                old = Path(tempfile.mkdtemp(prefix=f".{key}.stale.", dir=final.parent))
                os.rename(final, old / "entry")
            try:
                os.rename(tmp, final)
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST) or not final.is_dir():
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        partial = final.with_name(f"{key}.partial")
        shutil.rmtree(partial, ignore_errors=True)
        return final

    def build(self, kind: str, key: str, fill: Callable[[Path], None]) -> tuple[Path, bool]:
        """The entry for ``key``, built under its lock if missing; ``(path, reused)``."""
        hit = self.get(kind, key)
        if hit is not None:
            return hit, True
        with self.lock(kind, key):
            hit = self.get(kind, key)
            if hit is not None:
                return hit, True
            for stale in self.path(kind, key).parent.glob(f".{key}.*"):
                if stale.is_dir():  # left by a builder that died holding this lock
                    shutil.rmtree(stale, ignore_errors=True)
            return self.put(kind, key, fill), False


def link_or_copy(src: Path, dst: Path) -> None:
    """Place ``src`` at ``dst`` (a hard link where possible: cache entries are immutable)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
