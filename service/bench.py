"""``c3dm bench api``: the coordinator's throughput, latency and per-run overhead.

1. **API** (a coordinator subprocess without workers, on a free loopback port): one sweep of
   up to 10 000 runs is posted (demos x seeds, 100 x 100: its submit time is reported too), a
   tenth of them are marked running; past 10 000, the store is filled up to ``runs`` with
   finished copies of its runs, in sweeps of 1000 (written in SQL, ``seed_s``: a million
   takes minutes, not a million POSTs). Then ``clients`` threads, each on its own keep-alive
   connection, hammer ``GET /sweeps/{id}``, ``GET /sweeps?limit=50`` and ``POST
   /runs/{id}/events`` (one progress event per request, to random running runs, then 10 a
   request, as a worker that batches would send them) for ``seconds`` each: requests/s,
   p50/p99 latency, and the coordinator's own CPU time per request (from ``/proc``: on a busy
   machine the figure that does not depend on the load).
   The load average is printed beside them.
2. **Overhead** (a coordinator with as many workers as cores): tiny synthetic runs, a batch
   of ``workers`` at a time so each finds a free slot; from the coordinator's own timestamps,
   queued -> worker process started, and worker exit (``waitpid`` returned) -> result
   committed; also the worker's ``done`` event -> result (adds the worker's interpreter exit).
"""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import random
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

SWEEP_RUNS = 10_000  # runs in the posted sweep
FILLER_RUNS = 1000  # runs in each sweep that fills the store past it
EVENT_BATCH = 10  # events a request in the batched ingestion measurement
# the smallest run through every stage (the synthetic task, 32 px, one noise draw a view):
# the benchmarks' and the service tests' runs, where the coordinator is what is measured
TINY = {"task": "synthetic", "epochs": 3, "demos": 4, "batch_size": 8, "eval_episodes": 1,
        "image_size": 32, "encoder_width": 8, "policy": {"noise_draws": 1}}


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))] if s else float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        rest = f.read().rsplit(")", 1)[1].split()
    return (int(rest[11]) + int(rest[12])) / os.sysconf("SC_CLK_TCK")


def _seed(db_path: Path, sweep_id: str, total: int) -> int:
    """Fill the store up to ``total`` runs with succeeded copies of ``sweep_id``'s runs, in
    filler sweeps of at most ``FILLER_RUNS`` runs; returns how many runs were written."""
    db = sqlite3.connect(db_path, timeout=30, isolation_level=None)
    have = db.execute("SELECT count(*) FROM runs").fetchone()[0]
    n, k = 0, 0
    while have + n < total:
        size = min(FILLER_RUNS, total - have - n)
        new = f"sw_f{k:011x}"
        db.execute("BEGIN IMMEDIATE")
        db.execute("INSERT INTO sweeps (id, name, status, spec, report, runs_total, runs_new, "
                   "runs_reused, counts, mean_run_s, created_at, updated_at, finished_at) "
                   "SELECT ?, 'filler', 'succeeded', spec, report, ?, ?, 0, ?, 60.0, "
                   "created_at, updated_at, updated_at FROM sweeps WHERE id = ?",
                   (new, size, size, json.dumps({"succeeded": size}), sweep_id))
        db.execute("INSERT INTO runs (id, sweep_id, key, spec, status, dir, attempts, "
                   "max_attempts, time_limit_s, progress, metrics, created_at, queued_at, "
                   "started_at, finished_at) SELECT printf('run_f%011x', ? + seq), ?, key, "
                   "spec, 'succeeded', dir, 1, max_attempts, time_limit_s, "
                   "'{\"fraction\":1.0}', '{\"success_rate\":0.5,\"wall_seconds\":60.0}', "
                   "created_at, queued_at, created_at, created_at + 60 FROM runs WHERE "
                   "sweep_id = ? ORDER BY seq LIMIT ?", (n, new, sweep_id, size))
        db.execute("COMMIT")
        n, k = n + size, k + 1
    db.close()
    return n


class _Server:
    def __init__(self, data_dir: Path, workers: int):
        self.data_dir, self.workers = data_dir, workers

    def __enter__(self):
        log = self.data_dir / "serve.log"
        self.data_dir.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if k != "C3DM_API_TOKEN"}
        with open(log, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "c3dm_cli", "serve", "--port", "0", "--data-dir",
                 str(self.data_dir), "--workers", str(self.workers), "--log-level", "WARNING"],
                stdout=subprocess.DEVNULL, stderr=err, env=env, start_new_session=True)
        deadline = time.time() + 30
        while time.time() < deadline:
            m = re.search(r"on http://([\d.]+):(\d+)", log.read_text())
            if m:
                self.host, self.port = m.group(1), int(m.group(2))
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise RuntimeError(f"the coordinator did not start: {log.read_text()[-2000:]}")

    def __exit__(self, *exc):
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def call_text(self, path: str) -> str:
        c = self.conn()
        try:
            c.request("GET", path)
            return c.getresponse().read().decode()
        finally:
            c.close()

    def server_errors(self) -> int:
        """5xx answers counted by the coordinator's own /metrics."""
        total = 0
        for line in self.call_text("/metrics").splitlines():
            if line.startswith("c3dm_http_requests_total{") and 'status="5' in line:
                total += int(float(line.rsplit(" ", 1)[1]))
        return total

    def conn(self) -> http.client.HTTPConnection:
        return http.client.HTTPConnection(self.host, self.port, timeout=60)

    def call(self, method: str, path: str, body=None):
        c = self.conn()
        try:
            data = None if body is None else json.dumps(body).encode()
            c.request(method, path, body=data, headers={"Content-Type": "application/json"})
            r = c.getresponse()
            payload = r.read()
            if r.status >= 400:
                raise RuntimeError(f"{method} {path}: {r.status} {payload[:300]!r}")
            return json.loads(payload)
        finally:
            c.close()


def _load(srv: _Server, clients: int, seconds: float, request) -> dict:
    """``clients`` threads calling ``request(conn, rng)`` for ``seconds``; with the
    coordinator's CPU milliseconds per request."""
    lat: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def worker(i: int) -> None:
        conn, rng = srv.conn(), random.Random(i)
        start.wait()
        while time.perf_counter() < stop_at[0]:
            t0 = time.perf_counter()
            try:
                ok = request(conn, rng)
            except (OSError, http.client.HTTPException):
                conn.close()
                conn, ok = srv.conn(), False
            lat[i].append(time.perf_counter() - t0)
            errors[i] += not ok
        conn.close()

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.perf_counter() + seconds
    t0, cpu0 = time.perf_counter(), _cpu_s(srv.proc.pid)
    start.wait()
    for t in threads:
        t.join()
    wall, cpu = time.perf_counter() - t0, _cpu_s(srv.proc.pid) - cpu0
    flat = [x for xs in lat for x in xs]
    return {"requests": len(flat), "errors": sum(errors),
            "requests_per_s": round(len(flat) / wall, 1),
            "p50_ms": round(1000 * _pct(flat, 0.5), 3), "p99_ms": round(1000 * _pct(flat, 0.99),
                                                                        3),
            "server_cpu_ms_per_request": round(1000 * cpu / max(1, len(flat)), 3),
            "load_avg_1m": round(os.getloadavg()[0], 2)}


def _api(tmp: Path, runs: int, clients: int, seconds: float, say, load_clients: int = 0,
         load_requests: int = 0) -> dict:
    with _Server(tmp / "api", 0) as srv:
        posted = min(runs, SWEEP_RUNS)
        say(f"posting a sweep of {posted} runs")
        t0 = time.perf_counter()
        side = max(1, int(posted ** 0.5))
        demos = list(range(1, side + 1))
        seeds = list(range(-(-posted // side)))
        sweep = srv.call("POST", "/sweeps", {"name": "bench", "base": TINY,
                                             "grid": {"demos": demos}, "seeds": seeds})
        posted = sweep["runs_total"]
        submit_s = time.perf_counter() - t0
        db_path = tmp / "api" / "coordinator.db"
        t0 = time.perf_counter()
        if runs > posted:
            say(f"filling the store up to {runs} runs")
        runs = posted + _seed(db_path, sweep["id"], runs)
        seed_s = time.perf_counter() - t0
        db = sqlite3.connect(db_path, timeout=30)
        with db:  # a tenth running, as if dispatched (this coordinator has no workers)
            db.execute("UPDATE runs SET status = 'running', started_at = ? WHERE sweep_id = ? "
                       "AND seq IN (SELECT seq FROM runs ORDER BY seq LIMIT ?)",
                       (time.time(), sweep["id"], max(1, posted // 10)))
        running = [r[0] for r in db.execute("SELECT id FROM runs WHERE status = 'running'")]
        db.close()
        path = f"/sweeps/{sweep['id']}"

        def get(conn, rng) -> bool:
            conn.request("GET", path)
            r = conn.getresponse()
            r.read()
            return r.status == 200

        def post(conn, rng, n: int = 1) -> bool:
            run_id = rng.choice(running)
            ev = {"events": [{"event": "progress", "stage": "train", "epoch": rng.randint(1, 9),
                              "epochs": 10, "loss": rng.random(), "t": time.time()}
                             for _ in range(n)]}
            conn.request("POST", f"/runs/{run_id}/events", body=json.dumps(ev).encode(),
                         headers={"Content-Type": "application/json"})
            r = conn.getresponse()
            r.read()
            return r.status == 202

        def get_list(conn, rng) -> bool:
            conn.request("GET", "/sweeps?limit=50")
            r = conn.getresponse()
            r.read()
            return r.status == 200

        say(f"GET {path}: {clients} clients for {seconds:g} s")
        get_stats = _load(srv, clients, seconds, get)
        say(f"GET /sweeps?limit=50: {clients} clients for {seconds:g} s")
        list_stats = _load(srv, clients, seconds, get_list)
        say(f"POST /runs/{{id}}/events: {clients} clients for {seconds:g} s")
        post_stats = _load(srv, clients, seconds, post)
        post_stats["events_per_s"] = post_stats["requests_per_s"]
        say(f"POST /runs/{{id}}/events, {EVENT_BATCH} a request: {clients} clients for "
            f"{seconds:g} s")
        batch_stats = _load(srv, clients, seconds, lambda c, rng: post(c, rng, EVENT_BATCH))
        batch_stats["events_per_s"] = round(EVENT_BATCH * batch_stats["requests_per_s"], 1)
        out = {"runs_in_db": runs, "runs_in_sweep": posted, "submit_s": round(submit_s, 3),
               "seed_s": round(seed_s, 1), "get_sweep": get_stats, "list_sweeps": list_stats,
               "post_events": post_stats, "post_event_batches": batch_stats}
        if load_requests:
            from service.reliability import load

            say(f"load: {load_clients} clients x {load_requests} requests (reads and events)")
            out["load"] = load(srv, sweep["id"], running, load_clients, load_requests)
            out["load"]["server_5xx"] = srv.server_errors()
    return out


def _overhead(tmp: Path, n: int, say) -> dict:
    workers = len(os.sched_getaffinity(0))
    rows: list[dict] = []
    with _Server(tmp / "overhead", workers) as srv:
        seed = 0
        while len(rows) < n:
            batch = min(workers, n - len(rows))
            say(f"overhead: {batch} tiny runs ({len(rows)}/{n} done)")
            sweep = srv.call("POST", "/sweeps", {"name": "overhead", "base": TINY,
                                                 "seeds": list(range(seed, seed + batch))})
            seed += batch
            deadline = time.time() + 300
            while srv.call("GET", f"/sweeps/{sweep['id']}")["status"] not in (
                    "succeeded", "failed", "cancelled"):
                if time.time() > deadline:
                    raise RuntimeError("overhead runs did not finish in 5 minutes")
                time.sleep(0.2)
            for r in srv.call("GET", f"/sweeps/{sweep['id']}/runs")["items"]:
                full = srv.call("GET", f"/runs/{r['id']}")
                a = full["attempt_list"][-1]
                events = srv.call("GET", f"/runs/{r['id']}/events?limit=1000")["items"]
                done_t = next((e["t"] for e in events if e.get("event") == "done"), None)
                rows.append({"queued": full["queued_at"], "started": a["started_at"],
                             "exited": a["exited_at"], "recorded": full["finished_at"],
                             "done": done_t, "ok": full["status"] == "succeeded"})

    def stats(xs: list[float]) -> dict:
        return {"p50": round(_pct(xs, 0.5), 2), "max": round(max(xs), 2)} if xs else {}

    return {"runs": len(rows), "workers": workers, "succeeded": sum(r["ok"] for r in rows),
            "queued_to_start_ms": stats([1000 * (r["started"] - r["queued"]) for r in rows]),
            "exit_to_result_ms": stats([1000 * (r["recorded"] - r["exited"]) for r in rows]),
            "done_event_to_result_ms": stats([1000 * (r["recorded"] - r["done"])
                                              for r in rows if r["done"]])}


def run_bench(runs: int, clients: int, seconds: float, overhead_runs: int,
              load_clients: int = 0, load_requests: int = 0) -> dict:
    def say(msg: str) -> None:
        print(f"bench api: {msg}", file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="c3dm-bench-api-") as d:
        tmp = Path(d)
        out = {"runs_in_db": runs, "clients": clients, "seconds": seconds,
               "cores": len(os.sched_getaffinity(0)),
               "load_avg": [round(x, 2) for x in os.getloadavg()]}
        out.update(_api(tmp, runs, clients, seconds, say, load_clients, load_requests))
        if overhead_runs:
            out["overhead"] = _overhead(tmp, overhead_runs, say)
        with contextlib.suppress(OSError):
            out["db_mb"] = round((tmp / "api" / "coordinator.db").stat().st_size / 2**20, 1)
    return out
