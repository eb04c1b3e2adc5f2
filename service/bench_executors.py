"""``c3dm bench executors``: the same small synthetic sweep through the local executor and
through Ray (a private local Ray), side by side: wall time and what each adds per run.

Per run, from the store and the run's events: ``start_lag`` (the attempt spawned -> its first
event: for local, a new interpreter importing torch; for Ray, task submission, scheduling and
the first event's trip through the supervisor), ``end_lag`` (the ``done`` event -> the result
recorded: the dispatcher's poll) and ``overhead`` = the attempt's span less the worker's own
``wall_seconds``. Each executor runs the sweep twice: cold, then with the next seeds (new
runs, computed in full, with Ray's worker processes warm: torch imported); ``ray_overhead_ms``
is the warm Ray runs' median overhead, what Ray adds to a run (a local run's overhead also
holds a new interpreter's start, which Ray's warm workers do not pay, so the difference of the
two, ``ray_minus_local_overhead_ms``, is negative).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

TINY = {"task": "synthetic", "epochs": 5, "demos": 4, "batch_size": 8, "eval_episodes": 2,
        "image_size": 32}


def _per_run(app, sweep_id: str) -> dict:
    rows = app.store.all(
        "SELECT r.id, r.finished_at, r.metrics, a.spawned_at, (SELECT min(t) FROM events e WHERE "
        "e.run_id = r.id AND e.attempt = a.id) AS first_t, (SELECT max(t) FROM events e WHERE "
        "e.run_id = r.id AND e.attempt = a.id AND e.kind = 'done') AS done_t FROM runs r JOIN "
        "attempts a ON a.run_id = r.id AND a.status = 'succeeded' WHERE r.sweep_id = ?",
        (sweep_id,))

    def med(xs):
        xs = [x for x in xs if x is not None]
        return round(1000 * statistics.median(xs), 1) if xs else None

    return {"runs": len(rows),
            "start_lag_ms": med([r["first_t"] - r["spawned_at"] for r in rows if r["first_t"]]),
            "end_lag_ms": med([r["finished_at"] - r["done_t"] for r in rows if r["done_t"]]),
            "overhead_ms": med([r["finished_at"] - r["spawned_at"] - r["metrics"]["wall_seconds"]
                                for r in rows]),
            "run_wall_ms": med([r["metrics"]["wall_seconds"] for r in rows])}


def _sweep(app, body: dict) -> tuple[float, dict]:
    from service.client import Client

    client = Client(app.base)
    t0 = time.perf_counter()
    sweep = client.post("/sweeps", body)
    while client.get(f"/sweeps/{sweep['id']}")["status"] not in ("succeeded", "failed",
                                                                 "cancelled"):
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    return wall, {"wall_s": round(wall, 2), **_per_run(app, sweep["id"])}


def run_bench(runs: int = 4, workers: int = 2) -> dict:
    from service.app import App, Config
    from service.executor import LocalExecutor

    out: dict = {"runs": runs, "workers": workers, "spec": TINY}
    for kind in ("local", "ray"):
        data = Path(tempfile.mkdtemp(prefix=f"c3b-{kind}-", dir="/tmp"))
        if kind == "local":
            ex = LocalExecutor(data / "cache", workers)
        else:

            from service.ray_executor import RayExecutor

            os.environ["RAY_TMPDIR"] = str(data)  # a private Ray: its files stay in `data`
            (data / "ray").mkdir()
            ex = RayExecutor(data / "cache", workers, None, 1.0,
                             init_kwargs={"_temp_dir": str(data / "ray")})
        app = App(Config(port=0, data_dir=data / "coordinator", workers=workers,
                         schedules=False), executor=ex)
        host, port = app.start()
        app.base = f"http://{host}:{port}"
        try:
            body = {"name": f"bench-{kind}", "base": TINY, "seeds": list(range(runs))}
            _, cold = _sweep(app, body)
            _, warm = _sweep(app, {**body, "seeds": list(range(runs, 2 * runs))})
            out[kind] = {"cold": cold, "warm": warm}
        finally:
            app.close()
            if kind == "ray":
                ex.close()  # and the private Ray this process started
    warm_l, warm_r = out["local"]["warm"], out["ray"]["warm"]
    out["ray_overhead_ms"] = warm_r["overhead_ms"]
    out["ray_minus_local_overhead_ms"] = round(warm_r["overhead_ms"] - warm_l["overhead_ms"], 1)
    return out
