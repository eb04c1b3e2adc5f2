"""``c3dm bench sweep``: how close a sweep on N workers comes to its runs' own time / N.

A coordinator subprocess with ``workers`` worker slots (as ``c3dm serve`` runs it) gets one
sweep of ``runs`` runs (seeds ``0..runs-1`` of one spec, each its own demos, model and
evaluation: nothing is shared through the cache) in a fresh data folder. From the
coordinator's own timestamps (the sweep's ``created_at``, each attempt's spawn and exit, each
run's result) and each worker's events and ``metrics.json``:

* ``wall_s``: the sweep posted -> its last result recorded;
* ``work_s``: the sum of the workers' own ``wall_seconds`` (:func:`workers.run.execute`:
  torch's import, demos, training, evaluation, artifacts) and ``span_s``: the sum of the
  attempts' spawn -> exit (that plus the interpreter's start and exit);
* ``efficiency``: ``wall_s / (work_s / workers)`` (1.0 is perfect; the goal is <= 1.1) and
  the same over ``span_s``;
* where the rest went, per run (medians): ``dispatch_ms`` (a slot freed, or the sweep
  posted -> the next worker spawned), ``startup_ms`` (spawned -> ``execute`` began: the
  interpreter and ``workers.run``'s imports), ``first_event_ms`` (spawned -> the worker's
  first event: that, torch's import and the stage set-up), ``teardown_ms`` (its ``done``
  event -> its exit: the interpreter's shutdown), ``record_ms`` (exit -> result committed);
  and the idle
  slot-seconds of the whole sweep, split into ``idle_gaps_s`` (while runs were queued) and
  ``idle_tail_s`` (after the last run started: the tail of unequal run lengths).

The run budget is a flag (``--epochs``, ``--demos``, ``--task``, or ``--quick``: the quick
profile as it is, ~5 CPU-minutes a run).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

from service.bench import TINY, _Server

SMALL = {k: v for k, v in {**TINY, "eval_episodes": 2}.items() if k != "epochs"}


def _med_ms(xs: list[float]) -> float | None:
    return round(1000 * statistics.median(xs), 1) if xs else None


def _idle(spans: list[tuple[float, float]], workers: int, t0: float, t1: float,
          split: float) -> tuple[float, float]:
    """Idle slot-seconds in [t0, t1] given the attempts' (spawn, exit) spans: before and
    after ``split`` (the last spawn)."""
    edges = sorted({t0, t1, split, *[t for s in spans for t in s]})
    before = after = 0.0
    for a, b in zip(edges, edges[1:], strict=False):
        if b <= t0 or a >= t1:
            continue
        busy = sum(1 for s, e in spans if s <= a and e >= b)
        idle = max(0, workers - busy) * (b - a)
        if b <= split:
            before += idle
        else:
            after += idle
    return before, after


def run_bench(runs: int, workers: int, base: dict, say=None) -> dict:
    say = say or (lambda msg: print(f"bench sweep: {msg}", file=sys.stderr, flush=True))
    with tempfile.TemporaryDirectory(prefix="c3dm-bench-sweep-") as d, \
            _Server(Path(d) / "data", workers) as srv:
        say(f"{runs} runs on {workers} workers: {base}")
        sweep = srv.call("POST", "/sweeps", {"name": "bench-sweep", "base": base,
                                             "seeds": list(range(runs))})
        while (s := srv.call("GET", f"/sweeps/{sweep['id']}"))["status"] in ("queued",
                                                                             "running"):
            time.sleep(0.5)
        items = srv.call("GET", f"/sweeps/{sweep['id']}/runs?limit=1000")["items"]
        rows = []
        for r in items:
            full = srv.call("GET", f"/runs/{r['id']}")
            events = srv.call("GET", f"/runs/{r['id']}/events?limit=1000")["items"]
            a = full["attempt_list"][-1]
            rows.append({"ok": full["status"] == "succeeded", "spawned": a["spawned_at"],
                         "exited": a["exited_at"], "recorded": full["finished_at"],
                         "first": min((e["t"] for e in events), default=None),
                         "done": next((e["t"] for e in events if e.get("event") == "done"),
                                      None),
                         "work": (full["metrics"] or {}).get("wall_seconds")})
    if s["status"] != "succeeded" or not all(r["ok"] and r["exited"] for r in rows):
        raise RuntimeError(f"the sweep ended {s['status']}: {s['counts']}")
    t0, t1 = sweep["created_at"], max(r["recorded"] for r in rows)
    wall = t1 - t0
    spans = sorted((r["spawned"], r["exited"]) for r in rows)
    work = sum(r["work"] for r in rows)
    span = sum(e - b for b, e in spans)
    # a worker is spawned when the sweep is posted or when a run's result frees its slot
    frees = sorted([t0] * workers + [r["recorded"] for r in rows])
    dispatch = [b - f for (b, _), f in zip(spans, frees, strict=False)]
    gaps, tail = _idle(spans, workers, t0, t1, spans[-1][0])
    return {
        "runs": runs, "workers": workers, "spec": base,
        "wall_s": round(wall, 2), "work_s": round(work, 2), "span_s": round(span, 2),
        "efficiency": round(wall / (work / workers), 3),
        "efficiency_spans": round(wall / (span / workers), 3),
        "per_run": {"work_s": round(work / runs, 2), "span_s": round(span / runs, 2),
                    "dispatch_ms": _med_ms(dispatch),
                    "startup_ms": _med_ms([r["exited"] - r["spawned"] - r["work"]
                                           - (r["exited"] - r["done"]) for r in rows
                                           if r["done"]]),
                    "first_event_ms": _med_ms([r["first"] - r["spawned"] for r in rows
                                               if r["first"]]),
                    "teardown_ms": _med_ms([r["exited"] - r["done"] for r in rows
                                            if r["done"]]),
                    "record_ms": _med_ms([r["recorded"] - r["exited"] for r in rows])},
        "idle_gaps_s": round(gaps, 2), "idle_tail_s": round(tail, 2),
    }
