"""The coordinator process: configuration, the HTTP server and its request plumbing.

``ThreadingHTTPServer`` from the stdlib, HTTP/1.1 with keep-alive. Every request goes through
:meth:`Handler._serve`: match a route (404, or 405 with ``Allow``), check the bearer token of
state-changing routes (401), read a body of at most ``MAX_BODY`` bytes (411, 413, 415), call
the route's handler, and answer errors in the one shape (:mod:`service.errors`). Even what
``http.server`` itself refuses (a malformed request line, an unknown method) answers JSON.
An unexpected exception is logged here and answered as a bare 500 in the same shape, without
its traceback.
"""

from __future__ import annotations

import contextlib
import hmac
import json
import logging
import math
import os
import re
import socket
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

from service import wire
from service.dispatch import Dispatcher
from service.errors import ApiError, storage_error
from service.events import depth, finite
from service.executor import LocalExecutor
from service.metrics import Metrics
from service.routes import find
from service.schedules import Scheduler
from service.store import Store

log = logging.getLogger("c3dm.service")
MAX_BODY = 1 << 20
DEFAULT_PORT = 8321
DEFAULT_TIME_LIMIT_S = 24 * 3600
LOOPBACK = ("127.0.0.1", "::1", "localhost")
BODY_TIMEOUT_S = 10.0       # a body that has not arrived in full by then: 408
HEARTBEAT_TIMEOUT_S = 300.0  # a worker silent this long is killed and retried as a crash
MAX_DEPTH = 32


@dataclass
class Config:
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    data_dir: Path = Path("var")
    workers: int = field(default_factory=lambda: len(os.sched_getaffinity(0)))
    token: str | None = None
    time_limit_s: float = DEFAULT_TIME_LIMIT_S
    max_body: int = MAX_BODY
    # schedules: SweepSpec files they may name, and the clock they fire by (tests inject one)
    sweeps_dir: Path = field(default_factory=lambda: default_sweeps_dir())
    clock: Callable[[], float] = time.time
    schedules: bool = True  # run the scheduler (off: schedules are stored but never fire)
    schedule_tick_s: float = 1.0  # how often it looks for due schedules and finished firings
    executor: str = "local"  # local | ray (service.ray_executor; pip install .[ray])
    ray_address: str | None = None  # None: a private local Ray of workers x cpus_per_run
    ray_cpus_per_run: float = 1.0
    auth_reads: bool | None = None   # None: on when a token is set and the bind is not loopback
    body_timeout_s: float = BODY_TIMEOUT_S
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S

    @property
    def guard_reads(self) -> bool:
        """Whether reads need the token too (``--auth-reads``)."""
        if not self.token:
            return False
        return self.auth_reads if self.auth_reads is not None else self.host not in LOOPBACK



def default_sweeps_dir() -> Path:
    """``$C3DM_SWEEPS_DIR``, else the repository's ``sweeps/``, else ``./sweeps``."""
    env = os.environ.get("C3DM_SWEEPS_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parent.parent / "sweeps"
    return repo if repo.is_dir() else Path("sweeps")


def make_executor(config: Config, data_dir: Path):
    if config.executor == "ray":
        from service.ray_executor import RayExecutor

        return RayExecutor(data_dir / "cache", config.workers, config.ray_address,
                           config.ray_cpus_per_run, heartbeat_s=config.heartbeat_timeout_s / 5)
    return LocalExecutor(data_dir / "cache", config.workers,
                         heartbeat_s=config.heartbeat_timeout_s / 5)


@dataclass
class Request:
    app: App
    method: str
    path: str
    params: dict
    query: dict[str, list[str]]
    headers: object
    body: bytes

    def arg(self, name: str) -> str | None:
        values = self.query.get(name)
        return values[-1] if values else None

    def json(self):
        if not self.body.strip():
            return None
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise ApiError(415, "unsupported_media_type", "send the body as application/json",
                           [{"path": "headers.Content-Type", "message": f"got {ctype!r}"}])
        try:
            text = self.body.decode("utf-8")
            value = json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
        except UnicodeDecodeError as exc:
            raise ApiError(400, "invalid_json", "the body is not UTF-8",
                           [{"path": "(body)", "message": str(exc)}]) from None
        except RecursionError:
            raise ApiError(400, "invalid_json", f"the body nests deeper than {MAX_DEPTH} "
                           "levels", [{"path": "(body)", "message": "too deep"}]) from None
        except ValueError as exc:
            raise ApiError(400, "invalid_json", "the body is not valid JSON",
                           [{"path": "(body)", "message": str(exc)[:200]}]) from None
        # (no deeper than its count of brackets, those in strings too: a small body skips
        # the walk)
        brackets = text.count("[") + text.count("{")
        if brackets > MAX_DEPTH and depth(value, MAX_DEPTH) > MAX_DEPTH:
            raise ApiError(400, "invalid_json", f"the body nests deeper than {MAX_DEPTH} "
                           "levels", [{"path": "(body)", "message": "too deep"}])
        if "\\ud" in text.lower():  # an escaped surrogate: only pairs make text
            try:
                json.dumps(value, ensure_ascii=False).encode("utf-8")
            except UnicodeEncodeError:
                raise ApiError(400, "invalid_json", "the body holds a lone surrogate "
                               "(\\ud800-\\udfff without its pair): not text",
                               [{"path": "(body)", "message": "lone surrogate"}]) from None
        return value


def _wants_html(accept: str) -> bool:
    """True when the client prefers text/html to JSON (a browser); JSON is the default."""
    best: dict[str, float] = {}
    for part in accept.split(","):
        media, _, params = part.strip().partition(";")
        q = 1.0
        for p in params.split(";"):
            k, _, v = p.strip().partition("=")
            if k == "q":
                try:
                    q = float(v)
                except ValueError:
                    q = 0.0
        best[media.strip().lower()] = max(q, best.get(media.strip().lower(), 0.0))
    html = best.get("text/html", 0.0)
    return html > 0 and html > max(best.get("application/json", 0.0), best.get("*/*", 0.0)
                                   if "text/html" not in best else 0.0)


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{text[:40]} is out of range (numbers must be finite)")
    return x


@dataclass
class Response:
    status: int
    body: object = None
    content_type: str = "application/json"
    headers: dict[str, str] = field(default_factory=dict)
    file: object = None  # an open binary file streamed instead of ``body`` (artifacts)
    span: tuple[int, int] = (0, 0)  # (offset, length) of ``file`` to send

    def payload(self) -> bytes:
        if isinstance(self.body, bytes):
            return self.body
        if isinstance(self.body, str):
            return self.body.encode()
        try:
            text = json.dumps(self.body, separators=(",", ":"), allow_nan=False)
        except ValueError:  # a non-finite number from somewhere: null, never invalid JSON
            log.warning("a response held a non-finite number; sent as null")
            text = json.dumps(finite(self.body), separators=(",", ":"), allow_nan=False)
        return (text + "\n").encode()

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


class DataDirError(Exception):
    """The data folder cannot be used: one line naming it and the problem."""


def open_data_dir(path: str | Path) -> Path:
    """The data folder, resolved, with ``runs/`` and ``cache/`` in it and proven writable."""
    folder = Path(path).expanduser().resolve()
    if folder.exists() and not folder.is_dir():
        raise DataDirError(f"data folder {folder}: exists and is not a folder")
    probe = folder / f".c3dm-write-test-{os.getpid()}"
    try:
        for sub in ("runs", "cache"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as exc:
        where = exc.filename if exc.filename else folder
        raise DataDirError(f"data folder {folder}: cannot write {where}: "
                           f"{exc.strerror or exc}") from None
    return folder


class App:
    """The store, the dispatcher and the HTTP server of one data folder."""

    def __init__(self, config: Config, executor=None):
        self.config = config
        self.data_dir = open_data_dir(config.data_dir)
        try:
            self.store = Store(self.data_dir / "coordinator.db")
        except sqlite3.Error as exc:
            raise DataDirError(f"data folder {self.data_dir}: cannot open coordinator.db: "
                               f"{exc}") from None
        self._owns_executor = executor is None
        self.executor = executor or make_executor(config, self.data_dir)
        self.dispatcher = Dispatcher(self.store, self.executor, self.data_dir, config.workers,
                                     config.time_limit_s, config.heartbeat_timeout_s)
        self.metrics = Metrics()
        self.scheduler = Scheduler(self.store, config.sweeps_dir, self.dispatcher.wake,
                                   config.clock, config.schedule_tick_s, config.time_limit_s)
        self.server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._closed = False

    def start(self, dispatch: bool = True) -> tuple[str, int]:
        """Recover, start dispatching and listen; returns the bound (host, port)."""
        if dispatch:
            self.dispatcher.start()
        if dispatch and self.config.schedules:
            self.scheduler.start()
        self.server = Server((self.config.host, self.config.port), Handler)
        self.server.app = self
        self._thread = threading.Thread(target=self.server.serve_forever, name="http",
                                        daemon=True)
        self._thread.start()
        return self.server.server_address[:2]

    def close(self, kill_workers: bool = True) -> None:
        """Stop serving, scheduling and dispatching (killing the workers unless told not to);
        a second call does nothing."""
        if self._closed:
            return
        self._closed = True
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()
        self.scheduler.stop()
        self.dispatcher.stop(kill_workers=kill_workers)
        if self._owns_executor and hasattr(self.executor, "close"):
            self.executor.close()
        self.store.close()

    def check_token(self, headers, run_id: str | None = None) -> None:
        """401 unless the bearer token is the API token or, with ``run_id``, the secret of
        that run's live attempt (how a remote worker reports without the API token)."""
        token = self.config.token
        if not token:
            return
        given = headers.get("Authorization") or ""
        scheme, _, value = given.partition(" ")
        value = value.strip().encode()
        ok = scheme.lower() == "bearer" and hmac.compare_digest(value, token.encode())
        if not ok and run_id is not None and scheme.lower() == "bearer" and value:
            row = self.store.read().execute(
                "SELECT token FROM attempts WHERE run_id = ? AND status IN ('starting', "
                "'running') ORDER BY id DESC LIMIT 1", (run_id,)).fetchone()
            ok = row is not None and hmac.compare_digest(value, row[0].encode())
        if not ok:
            raise ApiError(401, "unauthorized", "this route needs Authorization: Bearer <token>"
                           " (the server's C3DM_API_TOKEN)",
                           [{"path": "headers.Authorization",
                             "message": "missing" if not given else "wrong token"}],
                           headers={"WWW-Authenticate": 'Bearer realm="c3dm"'})


class Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 128
    app: App

    def __init__(self, address, handler):
        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        super().__init__(address, handler)


def _allow(methods: list[str]) -> str:
    """The ``Allow`` header of a path: its methods, HEAD beside GET."""
    out = set(methods) | ({"HEAD"} if "GET" in methods else set())
    order = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")
    return ", ".join(sorted(out, key=lambda m: (order.index(m) if m in order else 99, m)))


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = "c3dm-coordinator/0.1"
    timeout = 60  # an idle keep-alive connection is closed after this
    server: Server

    def setup(self):
        super().setup()
        with contextlib.suppress(OSError):
            self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def log_message(self, format, *args):  # noqa: A002 - http.server's signature
        if log.isEnabledFor(logging.DEBUG):
            log.debug("%s %s", self.address_string(), format % args)

    def parse_request(self):
        """The request line and headers, read by :mod:`service.wire` (http.server's own
        parse_request reads headers with the ``email`` package: ~56 us of a one-event
        POST's ~345 us, against ~20 us here). HTTP/0.9 is answered 400 at once, with a
        status line. False when an error was answered (or the line was blank: the
        connection closes, as http.server's)."""
        self.command, self.request_version = None, self.default_request_version
        self.close_connection = True
        self.requestline = line = str(self.raw_requestline, "iso-8859-1").rstrip("\r\n")
        if not line.split():
            return False
        try:
            self.command, self.path, self.request_version, keep_alive = \
                wire.parse_request_line(line)
            self.close_connection = not keep_alive
            self.headers = wire.read_headers(self.rfile)
        except wire.WireError as exc:
            self.send_error(exc.status, exc.message, exc.explain)
            return False
        connection = self.headers.get("Connection", "").lower()
        if connection == "close":
            self.close_connection = True
        elif connection == "keep-alive":
            self.close_connection = False
        if self.headers.get("Expect", "").lower() == "100-continue" and \
                self.request_version >= "HTTP/1.1":
            return self.handle_expect_100()
        return True

    def do_GET(self):
        self._serve()

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_HEAD = do_GET

    def send_error(self, code, message=None, explain=None):
        """What http.server refuses by itself (bad request line, unknown method, ...)."""
        if self.request_version == "HTTP/0.9":
            self.request_version = "HTTP/1.0"  # answer with a status line and headers
        headers = {"Connection": "close"}
        if code == 501:  # a method http.server has no do_ for (TRACE, BREW, ...)
            allowed = self._allowed_methods()
            code, err = 405, ApiError(405, "method_not_allowed", f"method {self.command!r} is "
                                      "not supported", [{"path": "(method)", "message":
                                                         "allowed: " + (_allow(allowed)
                                                                        or "none")}])
            if allowed:
                headers["Allow"] = _allow(allowed)
        else:
            err = ApiError(code, "bad_request", message or "malformed request",
                           [{"path": "(request)", "message": explain or message or ""}])
        self.close_connection = True
        self._send(Response(code, err.body(), headers=headers))

    def _allowed_methods(self) -> list[str]:
        try:
            _, segments = _segments(self.path)
        except (ApiError, UnicodeDecodeError):
            return []
        return find("", segments)[2]

    def _serve(self) -> None:
        app: App = self.server.app
        t0 = time.perf_counter()
        route_name = "(none)"
        self._consumed = False
        resp: Response | None = None
        try:
            split = urlsplit(self.path)
            raw, segments = _segments(self.path)
            method = "GET" if self.command == "HEAD" else self.command
            route, params, allowed = find(method, segments)
            if route is None:
                self._discard_body()
                if allowed:
                    raise ApiError(405, "method_not_allowed", f"{self.command} is not allowed "
                                   f"on {raw}", [{"path": "(method)", "message": "allowed: "
                                                  + _allow(allowed)}],
                                   headers={"Allow": _allow(allowed)})
                raise ApiError(404, "not_found", f"no route {raw}",
                               [{"path": "(url)", "message": "see GET /openapi.json"}])
            route_name = route.pattern
            if route.auth == "run":  # the API token or this run's attempt secret
                app.check_token(self.headers, run_id=params.get("id"))
            elif route.auth or (app.config.guard_reads and route.pattern != "/healthz"):
                app.check_token(self.headers)
            body = self._read_body() if self.command in ("POST", "PATCH") \
                else self._discard_body()
            try:
                query = parse_qs(split.query, keep_blank_values=True, max_num_fields=50,
                                 strict_parsing=False, errors="strict") if split.query else {}
            except (ValueError, UnicodeDecodeError):
                raise ApiError(400, "invalid_query", "the query string cannot be parsed",
                               [{"path": "(query)", "message": "too many fields or not UTF-8"}]
                               ) from None
            known = {q.name for q in route.query}
            if unknown := sorted(set(query) - known):
                raise ApiError(400, "invalid_query", f"unknown query parameter "
                               f"{unknown[0][:40]!r}",
                               [{"path": f"query.{k[:40]}", "message": "allowed: " + (
                                   ", ".join(sorted(known)) or "none")} for k in unknown])
            if long := [k for k, v in query.items() if any(len(x) > MAX_QUERY_VALUE for x in v)]:
                raise ApiError(400, "invalid_query", "a query value is too long",
                               [{"path": f"query.{k}", "message": f"at most {MAX_QUERY_VALUE} "
                                                                  "characters"} for k in long])
            req = Request(app, self.command, raw, params, query, self.headers, body)
            handler = route.handler
            if route.html is not None and _wants_html(self.headers.get("Accept", "")):
                handler = route.html  # a page beside the JSON (report pages, later)
            resp = handler(req)
        except ApiError as exc:
            resp = self._error_response(exc)
        except UnicodeDecodeError:
            resp = Response(400, ApiError(400, "bad_request", "the path is not UTF-8",
                                          [{"path": "(url)", "message": "not UTF-8"}]).body())
        except Exception as exc:
            err = storage_error(exc)
            if err is not None:
                log.warning("%s %s: %s (%s)", self.command, self.path[:200], err.message, exc)
                resp = self._error_response(err)
            else:
                log.exception("unexpected error on %s %s", self.command, self.path[:200])
                resp = Response(500, ApiError(500, "internal", "internal error (logged on the "
                                              "server)").body())
        try:
            self._send(resp)
        finally:
            resp.close()
        app.metrics.observe(self.command, route_name, resp.status, time.perf_counter() - t0)

    def _error_response(self, exc: ApiError) -> Response:
        if not self._consumed and (self.headers.get("Content-Length", "0") != "0"
                                   or self.headers.get("Transfer-Encoding")):
            self.close_connection = True  # an unread body must not become the next request
        return Response(exc.status, exc.body(), headers=exc.headers)

    def _length(self) -> int | None:
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            raise ApiError(411, "length_required", "send a Content-Length (no chunked bodies)",
                           [{"path": "headers.Transfer-Encoding", "message": "not supported"}])
        values = self.headers.get_all("Content-Length") or []
        if not values:
            return None
        if len(set(values)) > 1 or not all(LENGTH_RE.fullmatch(v) for v in values):
            self.close_connection = True
            shown = ", ".join(repr(v[:30]) for v in values[:3])
            raise ApiError(400, "bad_request", "bad Content-Length",
                           [{"path": "headers.Content-Length", "message":
                             f"one decimal number of at most 18 digits, got {shown}"}])
        n = int(values[0])
        limit = self.server.app.config.max_body
        if n > limit:
            self.close_connection = True
            if n <= 8 * limit:  # read it away, so the client gets to read our answer
                with contextlib.suppress(ApiError):
                    self._read_exactly(n)
                self._consumed = True
            raise ApiError(413, "body_too_large", f"the body is {n} bytes; the limit is {limit}",
                           [{"path": "(body)", "message": f"at most {limit} bytes"}],
                           headers={"Connection": "close"})
        return n

    def _read_exactly(self, n: int) -> bytes:
        """``n`` bytes of body, all of them within ``body_timeout_s`` (else 408: a body that
        stalls, or trickles, ties up a thread no longer than that)."""
        deadline = time.monotonic() + self.server.app.config.body_timeout_s
        parts, got = [], 0
        try:
            while got < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                self.connection.settimeout(left)
                chunk = self.rfile.read1(min(1 << 16, n - got))
                if not chunk:
                    break  # the client closed early
                parts.append(chunk)
                got += len(chunk)
        except TimeoutError:
            self.close_connection = True
            raise ApiError(408, "request_timeout", "the body did not arrive in time",
                           [{"path": "(body)", "message": f"{got} of {n} bytes in "
                             f"{self.server.app.config.body_timeout_s:g} s"}],
                           headers={"Connection": "close"}) from None
        finally:
            with contextlib.suppress(OSError):
                self.connection.settimeout(self.timeout)
        if got < n:
            self.close_connection = True
            raise ApiError(400, "bad_request", "the body is shorter than its Content-Length",
                           [{"path": "(body)", "message": f"{got} of {n} bytes"}])
        return b"".join(parts)

    def _read_body(self) -> bytes:
        n = self._length()
        body = self._read_exactly(n) if n else b""
        self._consumed = True
        return body

    def _discard_body(self) -> bytes:
        with contextlib.suppress(ApiError):  # the connection closes after this answer
            self._read_body()
        return b""

    def _send(self, resp: Response) -> None:
        """The status line, headers and body in one write (two small writes meet Nagle and
        the client's delayed ACK: ~40 ms a response on keep-alive connections)."""
        payload = b"" if resp.file is not None else resp.payload()
        length = resp.span[1] if resp.file is not None else len(payload)
        self.log_request(resp.status)
        ctype = resp.content_type
        if ctype.startswith(("text/", "application/json")) and "charset" not in ctype:
            ctype += "; charset=utf-8"
        phrase = self.responses[resp.status][0] if resp.status in self.responses else ""
        head = [f"{self.protocol_version} {resp.status} {phrase}",
                f"Server: {self.version_string()}", f"Date: {wire.http_date()}",
                f"Content-Type: {ctype}", f"Content-Length: {length}",
                "X-Content-Type-Options: nosniff"]
        for k, v in resp.headers.items():
            head.append(f"{k}: {v}")
            if k.lower() == "connection" and v.lower() in ("close", "keep-alive"):
                self.close_connection = v.lower() == "close"  # as http.server's send_header
        if self.close_connection and "Connection" not in resp.headers:
            head.append("Connection: close")
        data = ("\r\n".join(head) + "\r\n\r\n").encode("latin-1", "strict")
        try:
            self.wfile.write(data + payload if self.command != "HEAD" else data)
            if resp.file is not None and self.command != "HEAD" and length:
                self.connection.sendfile(resp.file, resp.span[0], length)
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            self.close_connection = True


MAX_QUERY_VALUE = 200
LENGTH_RE = re.compile(r"[0-9]{1,18}")


def _segments(target: str) -> tuple[str, list[str]]:
    """The request target's path and its decoded segments (400 when not a path)."""
    raw = urlsplit(target).path
    if not raw.startswith("/"):
        raise ApiError(400, "bad_request", "the request target must be a path",
                       [{"path": "(url)", "message": f"got {target[:100]!r}"}])
    segments = [unquote(s, errors="strict") for s in raw[1:].split("/")] if raw != "/" else []
    return raw, segments
