"""SQLite, the source of truth: sweeps, runs, attempts, events, schedules, imported results.

WAL mode; numbered migrations recorded in ``schema_migrations``; every state change in one
transaction (:meth:`Store.tx`, ``BEGIN IMMEDIATE`` on the one writer connection, serialised
by a lock). Readers get a connection per thread and see the last committed state;
:meth:`Store.cached` keeps what a reader derived (a sweep's running runs' progress sums)
until any connection commits again (``PRAGMA data_version``), so a dashboard's polling costs
a lookup, not a query.

Run transitions are compare-and-set (``... WHERE status = 'running'``), so a result is
recorded once even when a cancel, a time limit and a worker's exit race.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from c3dm.vocab import RUN_DONE as DONE
from c3dm.vocab import RUN_STATUSES as STATUSES

log = logging.getLogger("c3dm.service")

MIGRATIONS: list[tuple[str, str]] = [
    ("initial schema", """
CREATE TABLE sweeps (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    name TEXT NOT NULL,
    status TEXT NOT NULL,
    spec TEXT NOT NULL,              -- the SweepSpec as posted (validated)
    report TEXT,                     -- report hints, kept for the report pages
    idempotency_key TEXT UNIQUE,
    request_hash TEXT,
    cancelled INTEGER NOT NULL DEFAULT 0,
    runs_total INTEGER NOT NULL,
    runs_new INTEGER NOT NULL,
    runs_reused INTEGER NOT NULL,
    counts TEXT,                     -- runs by status, kept by refresh_sweep
    mean_run_s REAL,                 -- mean wall time of its succeeded runs (for the ETA)
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    finished_at REAL
);
CREATE INDEX sweeps_status ON sweeps(status, seq);
CREATE TABLE runs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    sweep_id TEXT NOT NULL REFERENCES sweeps(id),
    key TEXT NOT NULL,               -- c3dm.spec.run_key of the resolved spec
    spec TEXT NOT NULL,              -- the resolved RunSpec
    status TEXT NOT NULL,
    force INTEGER NOT NULL DEFAULT 0,
    reused_from TEXT,                -- the succeeded run whose result this run links to
    dir TEXT NOT NULL,               -- the run folder, relative to the data folder
    attempts INTEGER NOT NULL DEFAULT 0,
    failures INTEGER NOT NULL DEFAULT 0,
    max_attempts INTEGER NOT NULL,
    time_limit_s REAL NOT NULL,
    progress TEXT,
    metrics TEXT,
    error TEXT,
    created_at REAL NOT NULL,
    queued_at REAL,
    started_at REAL,
    finished_at REAL
);
CREATE INDEX runs_sweep ON runs(sweep_id, status);
CREATE INDEX runs_key ON runs(key, status);
CREATE INDEX runs_queue ON runs(status, queued_at, seq);
CREATE TABLE attempts (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id TEXT NOT NULL REFERENCES runs(id),
    number INTEGER NOT NULL,
    token TEXT NOT NULL,             -- C3DM_ATTEMPT in the worker's environment
    status TEXT NOT NULL,            -- starting running succeeded failed crashed timeout
                                     -- cancelled interrupted lost
    pid INTEGER,
    proc_start INTEGER,              -- /proc/PID/stat starttime: PID reuse cannot fool us
    slot INTEGER,
    spawned_at REAL NOT NULL,
    started_at REAL,
    exited_at REAL,
    exit_code INTEGER,
    events_offset INTEGER NOT NULL DEFAULT 0,
    reason TEXT,                     -- why it ended, when not in success
    UNIQUE (run_id, number)
);
CREATE INDEX attempts_status ON attempts(status);
CREATE TABLE events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id TEXT NOT NULL,
    attempt INTEGER,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL
);
CREATE INDEX events_run ON events(run_id, id);
CREATE TABLE schedules (             -- filled by the schedules issue; no logic yet
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    spec TEXT NOT NULL,
    cron TEXT NOT NULL,
    enabled INTEGER NOT NULL DEFAULT 1,
    next_at REAL,
    last_sweep_id TEXT REFERENCES sweeps(id),
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL
);
"""),
    # 2: imported result rows (service/results.py), reused by sweeps of the same run key
    ("results", """
CREATE TABLE results (
    key TEXT PRIMARY KEY,            -- the run key (the row's run_key)
    spec TEXT NOT NULL,              -- the resolved RunSpec the row carries
    metrics TEXT NOT NULL,           -- its metrics.json
    episodes INTEGER NOT NULL,       -- its episode rows
    digest TEXT NOT NULL,            -- sha256 of its rows: the same rows again are a no-op
    dir TEXT NOT NULL,               -- the run folder made for it, relative to the data folder
    source TEXT NOT NULL,            -- "POST /results" or the --import-dir file it came from
    created_at REAL NOT NULL,        -- the row's: when the run's metrics were written
    imported_at REAL NOT NULL
);
"""),
    # 3 (issue 18): the reuse
    # lookup (the oldest original succeeded run of a key) in one index probe, however many
    # linked copies of the key there are
    ("reuse lookup index", """
CREATE INDEX runs_reuse ON runs(key, finished_at) WHERE status = 'succeeded' AND
    reused_from IS NULL;
"""),
    # 4 (issue 17): schedules, their firings and webhook deliveries
    ("schedules, their firings and webhook deliveries", """
DROP TABLE schedules;
CREATE TABLE schedules (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    name TEXT NOT NULL,
    cron TEXT NOT NULL,              -- five fields (croniter), read in `timezone`
    timezone TEXT NOT NULL,          -- an IANA name (zoneinfo)
    sweep TEXT,                      -- an inline SweepSpec, or NULL when sweep_file is set
    sweep_file TEXT,                 -- a file in the sweeps folder, read at every firing
    force INTEGER NOT NULL DEFAULT 0,
    webhook TEXT,                    -- POSTed a JSON summary when a firing regresses
    enabled INTEGER NOT NULL DEFAULT 1,
    next_at REAL,                    -- the next cron slot (unix seconds), the firing lock
    baseline TEXT,                   -- a pinned firing id, compared with besides the previous
    deleted_at REAL,                 -- kept (with its firings) so counters never go down
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL
);
CREATE INDEX schedules_due ON schedules(enabled, next_at);
CREATE TABLE firings (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    schedule_id TEXT NOT NULL REFERENCES schedules(id),
    slot_at REAL,                    -- the cron slot fired for; NULL for a manual firing
    fired_at REAL NOT NULL,
    trigger TEXT NOT NULL,           -- cron | catch-up | manual
    missed INTEGER NOT NULL DEFAULT 0,  -- slots passed while no coordinator ran (catch-up)
    sweep_id TEXT REFERENCES sweeps(id),
    error TEXT,                      -- why it made no sweep (a sweep file gone or invalid)
    compared_at REAL,
    comparison TEXT,                 -- cells against the previous and the baseline firing
    regressions INTEGER NOT NULL DEFAULT 0,
    UNIQUE (schedule_id, slot_at)
);
CREATE INDEX firings_schedule ON firings(schedule_id, seq);
CREATE TABLE webhook_deliveries (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    schedule_id TEXT NOT NULL,
    firing_id TEXT NOT NULL,
    url TEXT NOT NULL,
    payload TEXT NOT NULL,
    status TEXT NOT NULL,            -- pending | delivered | failed
    attempts INTEGER NOT NULL DEFAULT 0,
    next_at REAL NOT NULL,
    last_error TEXT,
    created_at REAL NOT NULL,
    delivered_at REAL
);
CREATE INDEX webhook_due ON webhook_deliveries(status, next_at);
"""),
    # 5 (issue 14): a page of a sweep's runs (GET /sweeps/{id}/runs, every status) in one index
    # range; with runs_sweep alone, every page sorted all of the sweep's runs (1 ms at 10 000)
    ("runs of a sweep in order", """
CREATE INDEX runs_sweep_seq ON runs(sweep_id, seq);
"""),
    # 6: queue order (SweepSpec.priority, POST /sweeps/{id}/priority): higher first, then
    # the order queued; a run keeps its sweep's priority through retries
    ("sweep priority", """
ALTER TABLE sweeps ADD COLUMN priority INTEGER NOT NULL DEFAULT 0;
ALTER TABLE runs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0;
DROP INDEX runs_queue;
CREATE INDEX runs_queue ON runs(status, priority DESC, queued_at, seq);
"""),
]

CACHE_ENTRIES = 256  # per reader thread (Store.cached): keep the values small
JSON_COLUMNS = ("spec", "report", "progress", "metrics", "error", "data", "counts")


def _finite_float(text: str) -> float | None:
    x = float(text)
    return x if math.isfinite(x) else None


def loads(text: str):
    """A stored JSON value, read leniently: a row written before the checks (``NaN``,
    ``1e999``) reads with ``null`` in their place, and text that is not JSON reads as
    ``None`` (logged): one bad row never takes a page down."""
    try:
        return json.loads(text, parse_constant=lambda _name: None, parse_float=_finite_float)
    except (ValueError, RecursionError):
        log.warning("unreadable JSON in the store (%d characters); read as null", len(text))
        return None


def row_dict(row: sqlite3.Row | None) -> dict | None:
    if row is None:
        return None
    out = dict(row)
    for col in JSON_COLUMNS:
        if col in out and isinstance(out[col], str):
            out[col] = loads(out[col])
    return out


def dumps(obj) -> str | None:
    """Canonical JSON for the store; a non-finite number is stored as ``null`` (callers check
    numbers where they enter, so this is the last guard, never the first)."""
    if obj is None:
        return None
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError:
        from service.events import finite

        return json.dumps(finite(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)


class Store:
    def __init__(self, path: str | Path):
        self.path = str(path)
        self._lock = threading.RLock()
        self._local = threading.local()
        self._writer = self._connect()
        self._writer.execute("PRAGMA journal_mode=WAL")
        self.migrate()

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False,
                               timeout=30)
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA foreign_keys=ON")
        conn.execute("PRAGMA synchronous=NORMAL")
        conn.execute("PRAGMA busy_timeout=30000")
        return conn

    def migrate(self) -> list[int]:
        """Apply the migrations not yet recorded; returns the versions applied."""
        with self.tx() as c:
            c.execute("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY "
                      "KEY, name TEXT NOT NULL, applied_at REAL NOT NULL)")
            done = {r[0] for r in c.execute("SELECT version FROM schema_migrations")}
            applied = []
            for version, (name, sql) in enumerate(MIGRATIONS, start=1):
                if version in done:
                    continue
                code = "\n".join(line.split("--")[0] for line in sql.splitlines())
                for statement in code.split(";"):
                    if statement.strip():
                        c.execute(statement)
                c.execute("INSERT INTO schema_migrations VALUES (?, ?, ?)",
                          (version, name, time.time()))
                applied.append(version)
        return applied

    @contextlib.contextmanager
    def tx(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (``BEGIN IMMEDIATE``); rolled back on any exception."""
        with self._lock:
            c = self._writer
            c.execute("BEGIN IMMEDIATE")
            try:
                yield c
            except BaseException:
                c.execute("ROLLBACK")
                raise
            c.execute("COMMIT")

    def read(self) -> sqlite3.Connection:
        """This thread's read connection."""
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = self._local.conn = self._connect()
        return conn

    def cached(self, key, compute):
        """``compute(conn)`` on this thread's read connection, reused until any connection
        (this process's writer or another process) commits a change: ``PRAGMA data_version``
        of the reader moves then. The version is read first, so a value is never older than
        the version it is kept under. Callers must not mutate the value."""
        conn = self.read()
        version = conn.execute("PRAGMA data_version").fetchone()[0]
        cache = self._local.__dict__.setdefault("cache", {})
        hit = cache.get(key)
        if hit is not None and hit[0] == version:
            return hit[1]
        if len(cache) >= CACHE_ENTRIES:
            cache.clear()
        value = compute(conn)
        cache[key] = (version, value)
        return value

    def one(self, sql: str, args=()) -> dict | None:
        return row_dict(self.read().execute(sql, args).fetchone())

    def all(self, sql: str, args=()) -> list[dict]:
        return [row_dict(r) for r in self.read().execute(sql, args).fetchall()]

    def close(self) -> None:
        with self._lock:
            self._writer.close()


def refresh_sweep(c: sqlite3.Connection, sweep_id: str, now: float | None = None) -> str:
    """Recompute a sweep's status and counts from its runs' (inside the caller's
    transaction); every run transition calls it, so ``GET /sweeps/{id}`` reads one row."""
    now = now or time.time()
    got = dict(c.execute("SELECT status, count(*) FROM runs WHERE sweep_id = ? GROUP BY "
                         "status", (sweep_id,)).fetchall())
    counts = {s: got.get(s, 0) for s in STATUSES}
    mean = c.execute("SELECT avg(finished_at - started_at) FROM runs WHERE sweep_id = ? AND "
                     "status = 'succeeded' AND reused_from IS NULL", (sweep_id,)).fetchone()[0]
    cancelled_flag = c.execute("SELECT cancelled FROM sweeps WHERE id = ?",
                               (sweep_id,)).fetchone()[0]
    active = counts["queued"] + counts["running"]
    finished = sum(counts[s] for s in DONE)
    if active:
        status = "running" if counts["running"] or finished else "queued"
    elif cancelled_flag or counts["cancelled"] and not counts["failed"]:
        status = "cancelled"
    elif counts["failed"]:
        status = "failed"
    else:
        status = "succeeded"
    finished_at = None if active else now
    c.execute("UPDATE sweeps SET status = ?, counts = ?, mean_run_s = ?, updated_at = ?, "
              "finished_at = CASE WHEN ? = status AND finished_at IS NOT NULL THEN finished_at "
              "ELSE ? END WHERE id = ?",
              (status, dumps(counts), mean, now, status, finished_at, sweep_id))
    return status


def reusable(c: sqlite3.Connection, key: str) -> sqlite3.Row | None:
    """The result a run of ``key`` can link to: the oldest original (not itself linked)
    succeeded run of the key — ``id, dir, metrics`` — in one probe of the ``runs_reuse``
    index, however many copies of the key there are."""
    return c.execute("SELECT id, dir, metrics FROM runs INDEXED BY runs_reuse WHERE key = ? "
                     "AND status = 'succeeded' AND reused_from IS NULL ORDER BY finished_at "
                     "LIMIT 1", (key,)).fetchone()
