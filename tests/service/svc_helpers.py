"""Test helpers: a coordinator in a subprocess, on a free loopback port; raw HTTP; polling."""

from __future__ import annotations

import http.client
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from service.bench import TINY as BENCH_TINY
from service.reliability import kill_recorded as kill_recorded_workers  # noqa: F401

# the synthetic task with one noise draw (not C3DM's 8) and one denoising step (an
# action costs a tenth of the default 10, and the synthetic task also scores its training
# episodes): the coordinator is under test here
TINY = {**BENCH_TINY, "epochs": 5, "eval_episodes": 2, "timesteps": 1}


def wait_for(fn, timeout: float = 60.0, every: float = 0.1, what: str = "condition"):
    """Poll ``fn`` until it returns something truthy; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = fn()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(every)


def call(base: str, method: str, path: str, body=None, headers: dict | None = None,
         raw: bytes | None = None, timeout: float = 30):
    """One request on a fresh connection: ``(status, headers, json-or-bytes)``."""
    host, port = base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=timeout)
    hdrs = dict(headers or {})
    data = raw
    if body is not None:
        data = json.dumps(body).encode()
        hdrs.setdefault("Content-Type", "application/json")
    try:
        conn.request(method, path, body=data, headers=hdrs)
        resp = conn.getresponse()
        payload = resp.read()
        ctype = resp.getheader("Content-Type", "")
        parsed = json.loads(payload) if ctype.startswith("application/json") else payload
        return resp.status, dict(resp.getheaders()), parsed
    finally:
        conn.close()


class ServerProcess:
    """``c3dm serve`` in a subprocess (its own process group), as a user starts it."""

    def __init__(self, data_dir: Path, workers: int = 2, env: dict | None = None,
                 args: tuple[str, ...] = (), prefix: tuple[str, ...] = ()):
        self.data_dir = Path(data_dir)
        self.workers, self.env = workers, env or {}
        self.args, self.prefix = tuple(args), tuple(prefix)
        self.proc: subprocess.Popen | None = None
        self.base = ""
        token = self.env.get("C3DM_API_TOKEN")
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}

    def start(self) -> ServerProcess:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        log = self.data_dir / f"serve-{time.monotonic_ns()}.log"
        self.log = log
        env = {**os.environ, **self.env}
        with open(log, "wb") as err:
            self.proc = subprocess.Popen(
                [*self.prefix, sys.executable, "-m", "c3dm_cli", "serve", "--port", "0",
                 "--data-dir", str(self.data_dir), "--workers", str(self.workers), *self.args],
                stdout=subprocess.DEVNULL, stderr=err, env=env, start_new_session=True)

        def bound():
            if self.proc.poll() is not None:
                raise AssertionError(f"c3dm serve exited: {log.read_text()}")
            m = re.search(r"on http://([\d.]+):(\d+)", log.read_text())
            return m and f"http://{m.group(1)}:{m.group(2)}"

        self.base = wait_for(bound, 30, 0.05, "the coordinator to listen")
        return self

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        kill_recorded_workers(self.data_dir)

    def get(self, path: str):
        status, _, body = call(self.base, "GET", path, headers=self.headers)
        assert status == 200, (path, status, body)
        return body

    def post(self, path: str, body=None, headers=None, expect: int | None = None):
        status, hdrs, data = call(self.base, "POST", path, {} if body is None else body,
                                  {**self.headers, **(headers or {})})
        if expect is not None:
            assert status == expect, (path, status, data)
        return status, hdrs, data

    def wait_sweep(self, sweep_id: str, timeout: float = 120, status=None) -> dict:
        done = status or ("succeeded", "failed", "cancelled")

        def finished():
            s = self.get(f"/sweeps/{sweep_id}")
            return s if s["status"] in done else None

        return wait_for(finished, timeout, 0.2, f"sweep {sweep_id} to finish")

    def runs(self, sweep_id: str) -> list[dict]:
        return self.get(f"/sweeps/{sweep_id}/runs?limit=1000")["items"]
