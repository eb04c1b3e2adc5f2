"""The route handlers: ``handler(request) -> Response``; errors raise :class:`ApiError`.

Handlers are plain functions over the store; :mod:`service.routes` maps paths to them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import time

from service import artifacts
from service.errors import ApiError, not_found
from service.results import find_result
from service.store import DONE, STATUSES, dumps, refresh_sweep
from service.sweeps import expand, validate

MAX_EVENTS = 1000
DIGITS_RE = re.compile(r"[0-9]+")
CURSOR_MAX = 2**62
IDEMPOTENCY_RE = re.compile(r"[!-~]{1,200}")  # visible ASCII, no spaces: 1 to 200


def _resp(status, body, **kw):
    from service.app import Response

    return Response(status, body, **kw)


def _id(req, kind: str) -> str:
    from service.routes import ID_RE

    ident = req.params["id"]
    if not ID_RE.match(ident):
        raise not_found(kind, ident)
    return ident


def _digits(value: str, max_len: int = 19) -> int | None:
    """An ASCII decimal integer of at most ``max_len`` digits, else None (``isdigit()`` is
    true for '²' and '٣', which ``int()`` refuses or misreads)."""
    return int(value) if DIGITS_RE.fullmatch(value) and len(value) <= max_len else None


def _int_arg(req, name: str, default: int, lo: int, hi: int) -> int:
    value = req.arg(name)
    if value is None:
        return default
    n = _digits(value)
    if n is None or not lo <= n <= hi:
        raise ApiError(400, "invalid_query", f"{name} must be an integer in [{lo}, {hi}]",
                       [{"path": f"query.{name}", "message": f"got {value[:40]!r}"}])
    return n


def _status_arg(req) -> str | None:
    value = req.arg("status")
    if value is not None and value not in STATUSES:
        raise ApiError(400, "invalid_query", "unknown status",
                       [{"path": "query.status", "message": f"got {value!r}; one of "
                                                            f"{', '.join(STATUSES)}"}])
    return value


def _cursor_arg(req) -> int | None:
    value = req.arg("cursor")
    if value is None:
        return None
    n = _digits(value)
    if n is None or n > CURSOR_MAX:
        raise ApiError(400, "invalid_query", "bad cursor",
                       [{"path": "query.cursor", "message": "pass next_cursor unchanged"}])
    return n


# -- service --------------------------------------------------------------------------------
def healthz(req):
    store = req.app.store
    version = store.read().execute("SELECT max(version) FROM schema_migrations").fetchone()[0]
    disp = req.app.dispatcher
    return _resp(200, {"status": "ok", "schema_version": version, "workers": disp.workers,
                       "busy": disp.busy()})


def metrics(req):
    return _resp(200, req.app.metrics.render(req.app),
                 content_type="text/plain; version=0.0.4; charset=utf-8")


def openapi(req):
    from service.openapi import document

    cfg = req.app.config
    return _resp(200, document(bool(cfg.token), cfg.guard_reads))


# -- sweeps ---------------------------------------------------------------------------------
SUMMARY = ("id", "name", "status", "runs_total", "runs_new", "runs_reused", "created_at",
           "finished_at")


def _summary(sweep: dict) -> dict:
    return {k: sweep[k] for k in SUMMARY}


def insert_sweep(c, spec, runs: list[tuple[str, dict]], time_limit: float, now: float,
                 idem: str | None = None, digest: str | None = None) -> str:
    """Write a validated, expanded sweep and its runs (inside the caller's transaction); a run
    whose key succeeded before is linked to that result unless the sweep is forced. Returns
    the new sweep's id (``POST /sweeps`` and a schedule's firing both come here)."""
    sweep_id = "sw_" + secrets.token_hex(6)
    rows, reused = [], 0
    for key, resolved in runs:
        run_id = "run_" + secrets.token_hex(6)
        done = None if spec.force else find_result(c, key)
        if done is not None:
            reused += 1
            rows.append((run_id, sweep_id, key, dumps(resolved), "succeeded", 0, done["id"],
                         done["dir"], spec.max_attempts, time_limit,
                         dumps({"fraction": 1.0, "reused": True}), done["metrics"], now,
                         None, now, spec.priority))
        else:
            rows.append((run_id, sweep_id, key, dumps(resolved), "queued", int(spec.force),
                         None, f"runs/{run_id}", spec.max_attempts, time_limit, None, None,
                         now, now, None, spec.priority))
    c.execute("INSERT INTO sweeps (id, name, status, spec, report, idempotency_key, "
              "request_hash, runs_total, runs_new, runs_reused, created_at, updated_at, "
              "priority) VALUES (?, ?, 'queued', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
              (sweep_id, spec.name, dumps(spec.model_dump()), dumps(spec.report.model_dump()),
               idem, digest, len(rows), len(rows) - reused, reused, now, now, spec.priority))
    c.executemany("INSERT INTO runs (id, sweep_id, key, spec, status, force, reused_from, "
                  "dir, max_attempts, time_limit_s, progress, metrics, created_at, "
                  "queued_at, finished_at, priority) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, "
                  "?, ?, ?, ?, ?)", rows)
    refresh_sweep(c, sweep_id, now)
    return sweep_id


def create_sweep(req):
    body = req.json()
    if body is None:
        raise ApiError(400, "invalid_json", "the body is empty: send a SweepSpec",
                       [{"path": "(body)", "message": "empty"}])
    idem = req.headers.get("Idempotency-Key")
    if idem is not None and not IDEMPOTENCY_RE.fullmatch(idem):
        raise ApiError(400, "bad_request", "bad Idempotency-Key",
                       [{"path": "headers.Idempotency-Key", "message": "1 to 200 visible "
                                                                       "ASCII characters"}])
    spec = validate(body)
    runs = expand(spec)  # everything is checked before anything is written
    digest = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    store, now = req.app.store, time.time()
    time_limit = spec.time_limit_s or req.app.config.time_limit_s
    with store.tx() as c:
        if idem is not None:
            old = c.execute("SELECT * FROM sweeps WHERE idempotency_key = ?", (idem,)).fetchone()
            if old is not None:
                if old["request_hash"] != digest:
                    raise ApiError(409, "idempotency_conflict", "this Idempotency-Key was used "
                                   "for a different sweep", [{"path": "headers.Idempotency-Key",
                                                              "message": f"used by {old['id']}"}])
                return _resp(201, _summary(dict(old)), headers={
                    "Location": f"/sweeps/{old['id']}", "Idempotent-Replayed": "true"})
        sweep_id = insert_sweep(c, spec, runs, time_limit, now, idem, digest)
        sweep = dict(c.execute("SELECT * FROM sweeps WHERE id = ?", (sweep_id,)).fetchone())
    req.app.dispatcher.wake()
    return _resp(201, _summary(sweep), headers={"Location": f"/sweeps/{sweep_id}"})


def sweep_view(app, sweep: dict) -> dict:
    """A sweep with counts by status, progress fraction and ETA (seconds, or null)."""
    counts = sweep["counts"] or {s: 0 for s in STATUSES}
    total = sweep["runs_total"] or 1
    now = time.time()
    t, n_run, frac_sum, pace_t, inv_f = _running(app.store, sweep["id"])
    finished = sum(counts[s] for s in DONE)
    progress = min(1.0, max(0.0, (finished + frac_sum) / total))
    # ETA: mean wall time of this sweep's own finished runs (else the running ones' pace,
    # elapsed / fraction, which grows by 1 / fraction a second), spread over the workers the
    # remaining runs can use
    pace = None if pace_t is None else pace_t + (now - t) * inv_f
    mean = sweep["mean_run_s"] if sweep["mean_run_s"] is not None else pace
    eta = None
    left = counts["queued"] + n_run - frac_sum
    if counts["queued"] + counts["running"] == 0:
        eta = 0.0
    elif mean is not None:
        lanes = max(1, min(app.dispatcher.workers, counts["queued"] + counts["running"]))
        eta = round(left * mean / lanes, 1)
    return {**_summary(sweep), "spec": sweep["spec"], "report": sweep["report"],
            "counts": counts, "progress": round(progress, 4), "eta_s": eta,
            "updated_at": sweep["updated_at"], "priority": sweep["priority"],
            "runs_url": f"/sweeps/{sweep['id']}/runs"}


FRACTION = ("(CASE WHEN json_valid(progress) AND json_type(progress, '$.fraction') IN "
            "('integer', 'real') THEN min(1.0, max(0.0, json_extract(progress, '$.fraction'))) "
            "ELSE 0.0 END)")


def _running(store, sweep_id: str) -> tuple:
    """``(t, running, their summed fraction, their mean pace at t, mean 1 / fraction)`` of a
    sweep's running runs (pace: elapsed / fraction, over those past 5 %), kept until the next
    commit (:meth:`service.store.Store.cached`). A progress that is not valid JSON, or whose
    fraction is not a number, counts as 0: a row stored before the checks cannot fail the
    page; the fraction is clamped to [0, 1]."""
    def compute(conn) -> tuple:
        t = time.time()
        # MATERIALIZED: the fraction (three JSON functions) is computed once a run, not once
        # for each of the four aggregates that read it
        return (t, *conn.execute(
            f"WITH r AS MATERIALIZED (SELECT {FRACTION} AS f, started_at AS s FROM runs WHERE "
            "sweep_id = ? AND status = 'running') SELECT count(*), total(f), avg(CASE WHEN f "
            ">= 0.05 THEN (? - s) / f END), avg(CASE WHEN f >= 0.05 AND s IS NOT NULL THEN "
            "1.0 / f END) FROM r", (sweep_id, t)).fetchone())

    return store.cached(("running", sweep_id), compute)


def _sweep_or_404(req) -> dict:
    ident = _id(req, "sweep")
    sweep = req.app.store.one("SELECT * FROM sweeps WHERE id = ?", (ident,))
    if sweep is None:
        raise not_found("sweep", ident)
    return sweep


def get_sweep(req):
    return _resp(200, sweep_view(req.app, _sweep_or_404(req)))


def list_sweeps(req):
    status, limit = _status_arg(req), _int_arg(req, "limit", 100, 1, 1000)
    cursor = _cursor_arg(req)
    # only the summary's columns: decoding every listed sweep's spec cost ~2 ms a page
    sql, args = f"SELECT seq, {', '.join(SUMMARY)} FROM sweeps WHERE 1", []
    if status:
        sql, args = sql + " AND status = ?", [*args, status]
    if cursor is not None:
        sql, args = sql + " AND seq < ?", [*args, cursor]
    rows = req.app.store.all(sql + " ORDER BY seq DESC LIMIT ?", [*args, limit + 1])
    items = [_summary(r) for r in rows[:limit]]
    nxt = str(rows[limit - 1]["seq"]) if len(rows) > limit else None
    return _resp(200, {"items": items, "next_cursor": nxt})


def _cancel_runs(c, column: str, ident: str, message: str, now: float) -> int:
    """Mark the queued and running runs whose ``column`` is ``ident`` cancelled (the
    dispatcher kills their process groups); the number of runs marked."""
    return c.execute(f"UPDATE runs SET status = 'cancelled', finished_at = ?, error = ? WHERE "
                     f"{column} = ? AND status IN ('queued', 'running')",
                     (now, dumps({"code": "cancelled", "message": message}), ident)).rowcount


def cancel_sweep(req):
    sweep = _sweep_or_404(req)
    now = time.time()
    with req.app.store.tx() as c:
        c.execute("UPDATE sweeps SET cancelled = 1 WHERE id = ?", (sweep["id"],))
        _cancel_runs(c, "sweep_id", sweep["id"], "the sweep was cancelled", now)
        refresh_sweep(c, sweep["id"], now)
    req.app.dispatcher.wake()  # it kills the cancelled runs' process groups
    return get_sweep(req)


def retry_sweep(req):
    sweep = _sweep_or_404(req)
    now = time.time()
    with req.app.store.tx() as c:
        c.execute("UPDATE sweeps SET cancelled = 0 WHERE id = ?", (sweep["id"],))
        c.execute("UPDATE runs SET status = 'queued', queued_at = ?, finished_at = NULL, "
                  "error = NULL, max_attempts = failures + ? WHERE sweep_id = ? AND status IN "
                  "('failed', 'cancelled')", (now, sweep["spec"]["max_attempts"], sweep["id"]))
        refresh_sweep(c, sweep["id"], now)
    req.app.dispatcher.wake()
    return get_sweep(req)


def set_priority(req):
    """The sweep's priority, for its runs queued now and any its retry re-queues."""
    sweep = _sweep_or_404(req)
    body = req.json()
    value = body.get("priority") if isinstance(body, dict) else None
    if (not isinstance(body, dict) or set(body) != {"priority"} or isinstance(value, bool)
            or not isinstance(value, int) or not -100 <= value <= 100):
        raise ApiError(422, "invalid_priority", 'send {"priority": N}, an integer from -100 '
                       "to 100 (higher starts first)",
                       [{"path": "priority", "message": f"got {json.dumps(body)[:80]}"}])
    now = time.time()
    with req.app.store.tx() as c:
        c.execute("UPDATE sweeps SET priority = ?, updated_at = ? WHERE id = ?",
                  (value, now, sweep["id"]))
        c.execute("UPDATE runs SET priority = ? WHERE sweep_id = ?", (value, sweep["id"]))
    req.app.dispatcher.wake()
    return get_sweep(req)


def cancel_run(req):
    """One run cancelled (its worker's process group killed); the rest of its sweep goes on,
    and the sweep's retry re-queues it."""
    run = _run_or_404(req)
    now = time.time()
    with req.app.store.tx() as c:
        n = _cancel_runs(c, "id", run["id"], "the run was cancelled", now)
        if n:
            refresh_sweep(c, run["sweep_id"], now)
    if not n:
        raise ApiError(409, "not_cancellable", f"run {run['id']} is {run['status']}; only a "
                       "queued or running run can be cancelled",
                       [{"path": "(url)", "message": f"status {run['status']}"}])
    req.app.dispatcher.wake()  # it kills the run's process group
    return get_run(req)


# -- runs -----------------------------------------------------------------------------------
def _run_summary(run: dict) -> dict:
    return {"id": run["id"], "sweep_id": run["sweep_id"], "key": run["key"],
            "status": run["status"], "force": bool(run["force"]),
            "reused_from": run["reused_from"], "spec": run["spec"],
            "attempts": run["attempts"], "progress": run["progress"], "metrics": run["metrics"],
            "error": run["error"], "queued_at": run["queued_at"],
            "started_at": run["started_at"], "finished_at": run["finished_at"]}


def list_runs(req):
    sweep = _sweep_or_404(req)
    status, limit = _status_arg(req), _int_arg(req, "limit", 100, 1, 1000)
    cursor = _cursor_arg(req)
    sql, args = "SELECT * FROM runs WHERE sweep_id = ?", [sweep["id"]]
    if status:
        sql, args = sql + " AND status = ?", [*args, status]
    if cursor is not None:
        sql, args = sql + " AND seq > ?", [*args, cursor]
    rows = req.app.store.all(sql + " ORDER BY seq LIMIT ?", [*args, limit + 1])
    nxt = str(rows[limit - 1]["seq"]) if len(rows) > limit else None
    return _resp(200, {"items": [_run_summary(r) for r in rows[:limit]], "next_cursor": nxt})


def _run_or_404(req) -> dict:
    ident = _id(req, "run")
    run = req.app.store.one("SELECT * FROM runs WHERE id = ?", (ident,))
    if run is None:
        raise not_found("run", ident)
    return run


def get_run(req):
    run = _run_or_404(req)
    attempts = req.app.store.all(
        "SELECT number, status, pid, proc_start, spawned_at, started_at, exited_at, exit_code, "
        "reason FROM attempts WHERE run_id = ? ORDER BY number", (run["id"],))
    folder = req.app.data_dir / run["dir"]
    try:
        files = sorted(e.name for e in os.scandir(folder) if e.is_file(follow_symlinks=False))
    except OSError:
        files = []
    return _resp(200, {**_run_summary(run), "attempt_list": attempts, "artifacts": [
        f"/runs/{run['id']}/artifacts/{name}" for name in files],
        "log_url": f"/runs/{run['id']}/log"})


def _file_response(req, opened, ctype: str):
    """A file streamed whole, or the one byte range asked for (206)."""
    if opened is None:
        return _resp(200, b"", content_type=ctype, headers={"Accept-Ranges": "bytes"})
    f, size = opened
    try:
        span = artifacts.byte_range(req.headers.get("Range"), size)
    except ApiError:
        f.close()
        raise
    headers = {"Accept-Ranges": "bytes"}
    if span is None:
        return _resp(200, None, content_type=ctype, headers=headers, file=f, span=(0, size))
    headers["Content-Range"] = f"bytes {span[0]}-{span[0] + span[1] - 1}/{size}"
    return _resp(206, None, content_type=ctype, headers=headers, file=f, span=span)


def get_log(req):
    run = _run_or_404(req)
    opened = artifacts.open_file(req.app.data_dir / run["dir"], ["log.txt"], missing_ok=True)
    return _file_response(req, opened, "text/plain; charset=utf-8")


def get_artifact(req):
    run = _run_or_404(req)
    segments = req.params["_segments"]
    opened = artifacts.open_file(req.app.data_dir / run["dir"], segments)
    return _file_response(req, opened, artifacts.content_type(segments[-1]))


def list_events(req):
    run = _run_or_404(req)
    after, limit = _int_arg(req, "after", 0, 0, 2**62), _int_arg(req, "limit", 100, 1, 1000)
    rows = req.app.store.all("SELECT id, attempt, t, kind, data FROM events WHERE run_id = ? "
                             "AND id > ? ORDER BY id LIMIT ?", (run["id"], after, limit))
    return _resp(200, {"items": [{"id": r["id"], "attempt": r["attempt"], **r["data"]}
                                 for r in rows]})


def post_events(req):
    from service.dispatch import ingest
    from service.events import check_batch

    # (the token was checked by the route's auth "run"; only whether the run exists is read
    # here, not its row: decoding its spec cost more than storing the event)
    run_id = _id(req, "run")
    if req.app.store.read().execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() \
            is None:
        raise not_found("run", run_id)
    events, details = check_batch(req.json(), MAX_EVENTS)
    if details:
        raise ApiError(422, "invalid_events", "some events are invalid", details)
    with req.app.store.tx() as c:  # the run's status, progress and last attempt: one read
        row = c.execute("SELECT status, progress, (SELECT max(id) FROM attempts WHERE run_id "
                        "= runs.id) FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row["status"] != "running":
            raise ApiError(409, "run_not_running", f"run {run_id} is {row['status']}",
                           [{"path": "id", "message": "events are taken for running runs"}])
        ingest(c, run_id, row[2], events, checked=True, progress=row["progress"])
    req.app.dispatcher.heard(run_id)
    return _resp(202, {"accepted": len(events)})
