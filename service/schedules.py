"""Schedules: a sweep re-submitted on a cron expression, each firing compared with the last.

A schedule is a five-field cron expression (croniter), read in an IANA time zone (zoneinfo,
so DST is the zone's), and either an inline SweepSpec or the name of a file in the sweeps
folder (read again at every firing, so an edited file applies from the next one on).

**Firing** (:meth:`Scheduler.fire`): one transaction creates the sweep (the same code as
``POST /sweeps``), records the firing and moves ``next_at`` to the first slot after now,
compare-and-set on the ``next_at`` it read, and ``UNIQUE (schedule_id, slot_at)`` besides. So
two coordinators on one data folder never fire a slot twice: the store is the lock, and a
coordinator killed mid-firing leaves either the whole firing or none of it.

**What a rerun recomputes**: runs are keyed on the resolved spec plus the code and method
versions (:func:`c3dm.spec.run_key`); a firing reuses every run whose key succeeded before
and recomputes what a code or method change touched. ``force`` (the schedule's, or the
sweep's own) reruns everything, every stage recomputed rather than read from the stage
cache (the fresh entries replace the old: docs/runs-and-sweeps.md), to catch nondeterminism
or a changed environment.

**Missed slots** (the coordinator was down): one catch-up firing at start-up, for the latest
missed slot, with the number of slots passed recorded in ``missed``; never one per slot. A
slot is "missed" when the firing comes more than :data:`GRACE_S` after it.

Regressions (each finished firing against the previous and a pinned baseline) live in
:mod:`service.regressions`; the clock is injected (``clock``), so tests drive time.
"""

from __future__ import annotations

import json
import logging
import re
import secrets
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError, available_timezones

from croniter import CroniterBadCronError, CroniterBadDateError, croniter
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.errors import ApiError, pydantic_path
from service.store import Store, dumps

log = logging.getLogger("c3dm.service")
GRACE_S = 60.0        # a firing later than this after its slot is a catch-up
TICK_S = 1.0          # how often the scheduler looks for due schedules
MAX_MISSED_COUNT = 100_000
FILE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*\.json$")


class ScheduleSpec(BaseModel):
    """The body of ``POST /schedules``."""

    model_config = ConfigDict(extra="forbid", strict=True)

    cron: str = Field(min_length=1, max_length=200, description="five cron fields: minute "
                      "hour day-of-month month day-of-week")
    timezone: str = Field("UTC", max_length=100, description="an IANA time zone name")
    sweep: dict[str, Any] | None = Field(None, description="an inline SweepSpec")
    sweep_file: str | None = Field(None, max_length=300, description="a SweepSpec file in the "
                                   "coordinator's sweeps folder, read at every firing")
    name: str | None = Field(None, min_length=1, max_length=200)
    force: bool = Field(False, description="rerun every run at each firing (no reuse)")
    enabled: bool = True
    webhook: str | None = Field(None, max_length=2000, description="POSTed a JSON summary "
                                "of each firing with a regression (http or https)")


class SchedulePatch(BaseModel):
    """The body of ``PATCH /schedules/{id}``: pause/resume, pin a baseline, rename."""

    model_config = ConfigDict(extra="forbid", strict=True)

    enabled: bool | None = None
    baseline: str | None = Field(None, max_length=64, description="a firing id to compare "
                                 "every later firing with; null unpins")
    name: str | None = Field(None, min_length=1, max_length=200)
    force: bool | None = None
    webhook: str | None = Field(None, max_length=2000)


def _bad(message: str, path: str, detail: str, status: int = 400) -> ApiError:
    return ApiError(status, "invalid_schedule", message, [{"path": path, "message": detail}])


def check_cron(expr: str) -> str:
    expr = " ".join(expr.split())
    if len(expr.split()) != 5:
        raise _bad("the cron expression must have five fields", "cron",
                   f"minute hour day-of-month month day-of-week; got {expr!r}")
    try:
        croniter(expr, datetime(2026, 1, 1, tzinfo=ZoneInfo("UTC"))).get_next(float)
    except (CroniterBadCronError, CroniterBadDateError, ValueError, KeyError) as exc:
        raise _bad("the cron expression is invalid", "cron", f"{expr!r}: {exc}") from None
    return expr


def check_timezone(name: str) -> str:
    if name not in available_timezones() and name != "UTC":
        raise _bad("unknown time zone", "timezone",
                   f"{name!r} is not an IANA time zone name (e.g. Europe/Paris, UTC)")
    try:
        ZoneInfo(name)
    except (ZoneInfoNotFoundError, ValueError):
        raise _bad("unknown time zone", "timezone", f"{name!r}") from None
    return name


def sweep_path(sweeps_dir: Path, name: str) -> Path:
    """The file ``name`` inside the sweeps folder (400 if it is not a plain name there)."""
    root = Path(sweeps_dir).resolve()
    if not FILE_RE.match(name) or ".." in name.split("/"):
        raise _bad("bad sweep file name", "sweep_file", f"a .json file name inside the sweeps "
                   f"folder, got {name!r}")
    path = (root / name).resolve()
    if not path.is_relative_to(root) or not path.is_file():
        known = sorted(str(p.relative_to(root)) for p in root.rglob("*.json"))[:50]
        raise _bad("unknown sweep file", "sweep_file",
                   f"no {name!r} in the sweeps folder; known: {', '.join(known) or 'none'}")
    return path


def load_sweep(sched: dict, sweeps_dir: Path):
    """The schedule's SweepSpec (validated) and its expanded runs; raises :class:`ApiError`."""
    from service.sweeps import expand, validate

    if sched.get("sweep_file"):
        path = sweep_path(sweeps_dir, sched["sweep_file"])
        try:
            body = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise _bad("the sweep file is not valid JSON", "sweep_file", str(exc)) from None
    else:  # a store row holds it as JSON text
        body = sched["sweep"]
        body = json.loads(body) if isinstance(body, str) else body
    try:
        spec = validate(body)
        if sched.get("force"):
            spec = spec.model_copy(update={"force": True})
        return spec, expand(spec)
    except ApiError as exc:  # the sweep's own 422, its paths under `sweep`
        exc.details = [{**d, "path": f"sweep.{d['path']}" if d["path"] != "(body)" else "sweep"}
                       for d in exc.details]
        raise


def validate_schedule(body: Any, sweeps_dir: Path) -> ScheduleSpec:
    if not isinstance(body, dict):
        raise _bad("a schedule must be a JSON object", "(body)",
                   f"got {type(body).__name__}")
    try:
        spec = ScheduleSpec.model_validate(body)
    except ValidationError as exc:
        raise ApiError(400, "invalid_schedule", "the schedule is invalid", [
            {"path": pydantic_path(e["loc"]), "message": e["msg"]}
            for e in exc.errors(include_url=False)]) from None
    spec.cron = check_cron(spec.cron)
    check_timezone(spec.timezone)
    if (spec.sweep is None) == (spec.sweep_file is None):
        raise _bad("give exactly one of `sweep` and `sweep_file`", "sweep",
                   "an inline SweepSpec or the name of a file in the sweeps folder")
    if spec.webhook is not None:
        check_webhook(spec.webhook)
    sweep, _ = load_sweep(spec.model_dump(), sweeps_dir)  # 400 / 422 now, not at 3 a.m.
    spec.name = spec.name or sweep.name
    return spec


def check_webhook(url: str) -> str:
    if not re.match(r"^https?://[^\s/]+(/\S*)?$", url):
        raise _bad("the webhook must be an http(s) URL", "webhook", f"got {url[:200]!r}")
    return url


def next_slot(cron: str, timezone: str, after: float) -> float:
    """The first cron slot strictly after ``after`` (unix seconds), read in ``timezone``."""
    start = datetime.fromtimestamp(after, ZoneInfo(timezone))
    return float(croniter(cron, start).get_next(float))


def slots_between(cron: str, timezone: str, first: float, now: float) -> int:
    """How many slots lie in ``[first, now]`` (``first`` is a slot)."""
    it = croniter(cron, datetime.fromtimestamp(first, ZoneInfo(timezone)))
    n, t = 1, first
    while n < MAX_MISSED_COUNT:
        t = it.get_next(float)
        if t > now:
            break
        n += 1
    return n


class Scheduler:
    """Fires due schedules, compares finished firings, delivers webhooks (own threads)."""

    def __init__(self, store: Store, sweeps_dir: Path, wake_dispatcher, clock=time.time,
                 tick_s: float = TICK_S, time_limit_s: float = 24 * 3600.0):
        self.store, self.sweeps_dir = store, Path(sweeps_dir)
        self.time_limit_s = time_limit_s
        self.wake_dispatcher, self.clock, self.tick_s = wake_dispatcher, clock, tick_s
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        from service.regressions import Webhooks

        self.webhooks = Webhooks(store, clock)

    def start(self) -> None:
        self.tick()  # the catch-up firing, before the first request is answered
        for name, fn in (("scheduler", self._loop), ("webhooks", self.webhooks.loop)):
            t = threading.Thread(target=fn, args=(self._stop, self.tick_s), name=name,
                                 daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=10)

    def _loop(self, stop: threading.Event, every: float) -> None:
        while not stop.wait(every):
            try:
                self.tick()
            except Exception:  # a bug here must not stop the schedules for good
                log.exception("scheduler pass failed")

    def tick(self, now: float | None = None) -> list[dict]:
        """Fire every due schedule once and compare finished firings; returns the firings."""
        from service.regressions import compare_finished

        with self._lock:
            now = self.clock() if now is None else now
            due = self.store.all("SELECT * FROM schedules WHERE enabled = 1 AND deleted_at IS "
                                 "NULL AND next_at <= ? ORDER BY next_at", (now,))
            fired = [f for s in due if (f := self.fire(s, now, "cron")) is not None]
            compare_finished(self.store, now)
            return fired

    def fire(self, sched: dict, now: float, trigger: str) -> dict | None:
        """One firing of ``sched`` (``trigger`` cron: for its ``next_at`` slot, if still due;
        manual: now, outside the slots). None when another coordinator fired it first."""
        from service.api import insert_sweep

        slot = sched["next_at"] if trigger == "cron" else None
        missed = 0
        if trigger == "cron":
            if now - slot > GRACE_S:
                trigger = "catch-up"
            missed = slots_between(sched["cron"], sched["timezone"], slot, now)
        sweep_id, error, runs = None, None, None
        try:
            spec, runs = load_sweep(sched, self.sweeps_dir)
        except ApiError as exc:  # the file vanished or no longer validates
            error = {"code": exc.code, "message": exc.message, "details": exc.details}
        firing_id = "fi_" + secrets.token_hex(6)
        nxt = next_slot(sched["cron"], sched["timezone"], now)
        with self.store.tx() as c:
            if trigger != "manual":
                n = c.execute("UPDATE schedules SET next_at = ?, updated_at = ? WHERE id = ? "
                              "AND next_at = ? AND enabled = 1 AND deleted_at IS NULL",
                              (nxt, now, sched["id"], slot)).rowcount
                if not n:
                    return None  # fired by another coordinator on this data folder
            if runs is not None:
                time_limit = spec.time_limit_s or self.time_limit_s
                # the sweep's own times are the wall clock's (the dispatcher's clock)
                sweep_id = insert_sweep(c, spec, runs, time_limit, time.time())
            c.execute("INSERT INTO firings (id, schedule_id, slot_at, fired_at, trigger, missed, "
                      "sweep_id, error) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                      (firing_id, sched["id"], slot, now, trigger, max(0, missed - 1),
                       sweep_id, dumps(error)))
        log.info("schedule %s fired (%s%s): %s", sched["id"], trigger,
                 f", {missed - 1} slots skipped" if missed > 1 else "",
                 sweep_id or f"no sweep: {error['message']}")
        if sweep_id:
            self.wake_dispatcher()
        return self.store.one("SELECT * FROM firings WHERE id = ?", (firing_id,))

    def create(self, spec: ScheduleSpec, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        sched_id = "sc_" + secrets.token_hex(6)
        with self.store.tx() as c:
            c.execute("INSERT INTO schedules (id, name, cron, timezone, sweep, sweep_file, force, "
                      "webhook, enabled, next_at, created_at, updated_at) VALUES (?, ?, ?, ?, ?, "
                      "?, ?, ?, ?, ?, ?, ?)",
                      (sched_id, spec.name, spec.cron, spec.timezone, dumps(spec.sweep),
                       spec.sweep_file, int(spec.force), spec.webhook, int(spec.enabled),
                       next_slot(spec.cron, spec.timezone, now) if spec.enabled else None,
                       now, now))
        return sched_id

    def set_enabled(self, sched: dict, enabled: bool, now: float | None = None) -> None:
        """Pause (no ``next_at``) or resume (from the next slot after now: a resumed schedule
        does not catch up on the slots it was paused over)."""
        now = self.clock() if now is None else now
        nxt = next_slot(sched["cron"], sched["timezone"], now) if enabled else None
        with self.store.tx() as c:
            c.execute("UPDATE schedules SET enabled = ?, next_at = CASE WHEN ? AND enabled = 1 "
                      "THEN next_at ELSE ? END, updated_at = ? WHERE id = ?",
                      (int(enabled), int(enabled), nxt, now, sched["id"]))
