"""Executors: where a run's process lives. The dispatcher sees only :class:`Executor`.

:class:`LocalExecutor` starts ``python -m workers.cli - --out RUN_DIR --cache CACHE --json``
in its own session (so its own process group: a cancel or a time limit kills the whole group)
with ``C3DM_THREADS`` set to the cores its slot owns. The spec goes in on stdin; the worker's
stdout (JSON-line events only) goes to ``RUN_DIR/events.jsonl`` and stderr to
``RUN_DIR/stderr.txt``, files rather than pipes so that a worker outlives a coordinator
killed with ``kill -9`` and the next coordinator adopts it, reading on from the offset it had
recorded. A process is identified by PID *and* start time (``/proc/PID/stat`` field 22), so a
recycled PID is never mistaken for a worker, and never signalled.

:class:`service.ray_executor.RayExecutor` implements the same four methods over Ray tasks;
both are held to one contract suite (``tests/service/test_executors.py``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol


def proc_start_time(pid: int) -> int | None:
    """The process's start time in clock ticks since boot; None if gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as f:
            stat = f.read()
    except OSError:
        return None
    rest = stat[stat.rfind(")") + 2:].split()
    if rest[0] in ("Z", "X"):
        return None
    return int(rest[19])


def same_process(pid: int | None, start: int | None) -> bool:
    return bool(pid) and start is not None and proc_start_time(pid) == start


def find_by_token(token: str) -> tuple[int, int] | None:
    """A live process of ours whose environment holds ``C3DM_ATTEMPT=token`` (the worker of an
    attempt whose PID the dead coordinator had no time to record)."""
    needle = f"C3DM_ATTEMPT={token}".encode()
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/environ", "rb") as f:
                env = f.read().split(b"\0")
        except OSError:
            continue
        if needle in env:
            start = proc_start_time(int(name))
            if start is not None:
                return int(name), start
    return None


WITHHELD_ENV = ("C3DM_API_TOKEN",)
MAX_EVENTS_READ = 4 << 20  # bytes of events.jsonl read a pass


def read_regular(path: Path, offset: int = 0, limit: int = -1) -> bytes:
    """Bytes of a regular file, never blocking: a FIFO or device planted in a run folder
    (or a symlink) raises ``OSError`` instead of hanging the reader."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        with os.fdopen(os.dup(fd), "rb") as f:
            f.seek(offset)
            return f.read(limit)
    finally:
        os.close(fd)


@dataclass
class Handle:
    """One worker process, started by us (``popen``) or adopted after a restart."""

    run_id: str
    attempt_id: int
    pid: int
    proc_start: int
    run_dir: Path
    started_at: float
    offset: int = 0
    popen: subprocess.Popen | None = None
    exit_code: int | None = None
    exited_at: float | None = None
    killed_for: str | None = None  # "cancelled" | "timeout" | "shutdown" | "silent"
    heard_at: float = field(default_factory=time.time)  # the last event or heartbeat
    heard_any: bool = False  # whether it has reported at all (else it is still starting)
    key: str = ""
    model_key: str | None = None  # the model stage it trains or reuses (c3dm.spec.stage_keys)
    _partial: bytes = field(default=b"", repr=False)

    def read_events(self) -> tuple[list[dict], int]:
        """Complete new JSON lines from ``events.jsonl`` and the offset after them."""
        try:
            data = read_regular(self.run_dir / "events.jsonl", self.offset, MAX_EVENTS_READ)
        except OSError:
            return [], self.offset
        end = data.rfind(b"\n") + 1
        if not end and len(data) >= MAX_EVENTS_READ:  # one line longer than the window
            return [{"event": "garbled", "line": "(a line over 4 MiB, skipped)"}], \
                self.offset + len(data)
        events = []
        for line in data[:end].splitlines():
            try:
                ev = json.loads(line)
            except (ValueError, RecursionError):
                ev = {"event": "garbled", "line": line[:500].decode(errors="replace")}
            if isinstance(ev, dict):
                events.append(ev)
        return events, self.offset + end


def has_model(cache_dir: Path, model_key: str) -> bool:
    """Whether the stage cache at ``cache_dir`` holds a finished model of ``model_key``
    (``workers.cache``'s layout, ``ROOT/models/<key>/``, published in one rename; spelled
    here because the service does not import the workers)."""
    return (Path(cache_dir) / "models" / model_key).is_dir()


class Executor(Protocol):
    cache_dir: Path  # the stage cache its workers build and read

    def start(self, run_id: str, attempt_id: int, token: str, spec: dict, run_dir: Path,
              slot: int, on_exit, fresh_after: float | None = None) -> Handle:
        """Start the attempt; ``fresh_after`` (a forced run's creation time): the worker
        reuses no stage cache entry built before it (:class:`workers.cache.Cache`)."""
        ...

    def adopt(self, run_id: str, attempt_id: int, pid: int | None, proc_start: int | None,
              run_dir: Path, started_at: float, offset: int, token: str = "") -> Handle | None:
        """The attempt a previous coordinator started, if its worker still runs (else None:
        the dispatcher finishes it from its run folder)."""
        ...

    def poll(self, handle: Handle) -> bool:
        """True once the process has exited (sets ``exit_code`` where it can be known)."""
        ...

    def kill(self, handle: Handle) -> None: ...


class LocalExecutor:
    """Worker processes on this machine, ``workers`` of them, each on its share of the cores."""

    def __init__(self, cache_dir: Path, workers: int, python: str = sys.executable,
                 heartbeat_s: float = 60.0):
        self.cache_dir, self.python = Path(cache_dir), python
        self.heartbeat_s = heartbeat_s
        cores = sorted(os.sched_getaffinity(0))
        self.threads = max(1, len(cores) // max(1, workers))
        # pin slots to disjoint cores only when they fit; otherwise let the kernel share
        self.cores = ({i: cores[i * self.threads:(i + 1) * self.threads] for i in range(workers)}
                      if workers * self.threads <= len(cores) else {})

    def start(self, run_id, attempt_id, token, spec, run_dir, slot, on_exit,
              fresh_after=None) -> Handle:
        run_dir.mkdir(parents=True, exist_ok=True)
        # never the API token (or anything secret of the coordinator's): a worker's
        # environment is readable in /proc/PID/environ by its user
        env = {k: v for k, v in os.environ.items() if k not in WITHHELD_ENV}
        env.update({"C3DM_THREADS": str(self.threads), "C3DM_ATTEMPT": token,
                    "C3DM_HEARTBEAT_S": f"{self.heartbeat_s:g}", "PYTHONUNBUFFERED": "1"})
        root = Path(__file__).resolve().parent.parent
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(root), env.get("PYTHONPATH")]))
        offset = (run_dir / "events.jsonl").stat().st_size if (run_dir / "events.jsonl")\
            .exists() else 0
        with open(run_dir / "events.jsonl", "ab") as out, \
                open(run_dir / "stderr.txt", "ab") as err:
            popen = subprocess.Popen(
                [self.python, "-m", "workers.cli", "-", "--out", str(run_dir),
                 "--cache", str(self.cache_dir), "--json",
                 *(["--fresh-after", repr(fresh_after)] if fresh_after is not None else [])],
                stdin=subprocess.PIPE, stdout=out, stderr=err, env=env, cwd=run_dir,
                start_new_session=True, close_fds=True)
        started = time.time()
        if slot in self.cores:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(popen.pid, self.cores[slot])
        try:
            popen.stdin.write(json.dumps(spec).encode())
            popen.stdin.close()
        except OSError:
            pass  # died at once: its exit is reported like any other
        start = proc_start_time(popen.pid) or 0
        handle = Handle(run_id, attempt_id, popen.pid, start, run_dir, started, offset, popen)

        def wait() -> None:
            handle.exit_code = popen.wait()
            handle.exited_at = time.time()
            on_exit()

        threading.Thread(target=wait, name=f"wait-{run_id}", daemon=True).start()
        return handle

    def adopt(self, run_id, attempt_id, pid, proc_start, run_dir, started_at, offset,
              token=""):
        if pid is None and token:  # died between spawning and recording the PID
            pid, proc_start = find_by_token(token) or (None, None)
        if not pid or not same_process(pid, proc_start):
            return None
        return Handle(run_id, attempt_id, pid, proc_start, Path(run_dir), started_at, offset)

    def poll(self, handle: Handle) -> bool:
        if handle.popen is not None:
            return handle.exited_at is not None
        if same_process(handle.pid, handle.proc_start):
            return False
        if handle.exited_at is None:
            handle.exited_at = time.time()  # not our child: its exit code is not ours to read
        return True

    def kill(self, handle: Handle) -> None:
        """SIGKILL the worker's process group (only while the PID is still that worker)."""
        if handle.popen is not None and handle.exited_at is not None:
            return
        if handle.popen is None and not same_process(handle.pid, handle.proc_start):
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(handle.pid, signal.SIGKILL)  # its own session: pgid == pid
