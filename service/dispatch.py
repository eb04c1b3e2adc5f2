"""The dispatcher: one thread that hands queued runs to worker slots and watches them.

Each pass of its loop (woken by a submit, a cancel or a worker's exit, at the latest every
``TICK`` seconds):

1. ingests new progress events of every running attempt (events, the run's ``progress``
   and the attempt's read offset in one transaction, so a restart neither loses nor repeats
   one);
2. finishes attempts whose process exited: ``metrics.json`` present and exit 0 -> succeeded;
   exit 1 (the run raised) or 2 (bad spec) -> failed; killed by a signal, crashed or
   vanished -> retried while fewer than ``max_attempts`` attempts crashed, else failed;
3. kills the process groups of runs cancelled meanwhile and of runs over their time limit
   (marked failed with error code ``time_limit``);
4. starts queued runs on free slots, in priority order, oldest first. A run whose key
   succeeded meanwhile is linked to that result instead (unless forced); one whose key is
   running elsewhere waits. So does one whose model another running run is training (a
   sweep over evaluation settings: one training, several evaluations) until the model is in
   the stage cache (for a forced run: until that run ends), instead of holding a slot while
   its worker waits on the cache's lock: the slot goes to the next run that can start.
   A forced run's worker gets the run's creation time as ``fresh_after``: it reuses no stage
   cache entry built before then (:class:`workers.cache.Cache`), so its stages run again.

On start (:meth:`Dispatcher.recover`), attempts the last coordinator left ``running`` are
adopted when their process (PID + start time) still lives, else finished from what their run
folder shows (a worker that wrote ``metrics.json`` and its ``done`` event succeeded).
"""

from __future__ import annotations

import json
import logging
import math
import secrets
import shutil
import threading
import time
from pathlib import Path

from c3dm.spec import resolve, stage_keys
from service.errors import storage_error
from service.events import T_MAX, clean, finite, number
from service.executor import Executor, Handle, has_model, read_regular
from service.results import find_result
from service.store import Store, dumps, loads, refresh_sweep

log = logging.getLogger("c3dm.service")
TICK = 0.25
MAX_BACKOFF_S = 60.0
# before its first event a worker is importing torch and loading data: it gets at least this
# long (a loaded machine can take tens of seconds) before its silence counts
STARTUP_GRACE_S = 120.0
LOW_DISK_BYTES = 16 << 20
# a run that failed for one of these (the machine's fault, not the run's) is retried like a
# crash while it has attempts left; "diverged" and other run errors fail for good
RETRYABLE = ("no_space", "out_of_memory", "worker_silent")
STAGE_WEIGHTS = {"demos": (0.0, 0.15), "train": (0.15, 0.7), "eval": (0.85, 0.15)}


def progress_of(ev: dict, old: dict | None) -> dict:
    """A run's live progress from its latest event: stage, counters and a fraction in [0, 1].

    Only fields of the right type and range are taken (:func:`service.events.number`), so an
    event that slipped past the checks (``"episode": -1000``) cannot push it outside."""
    prog = dict(old or {})
    stage = ev.get("stage") if ev.get("stage") in STAGE_WEIGHTS else prog.get("stage")
    base, weight = STAGE_WEIGHTS.get(stage, (0.0, 0.0))
    prog["stage"] = stage
    kind = ev.get("event")
    if kind == "progress":
        done = number(ev, "epoch") if "epoch" in ev else number(ev, "episode")
        total = number(ev, "epochs", 1) if "epochs" in ev else number(ev, "episodes", 1)
        for k in ("epoch", "epochs", "episode", "episodes"):
            if k in ev:
                prog[k] = number(ev, k, 0.0)
        if "loss" in ev:
            prog["loss"] = number(ev, "loss", -math.inf)
        if "success_rate" in ev:
            prog["success_rate"] = number(ev, "success_rate", 0.0, 1.0)
        share = min(1.0, (done or 0) / (total or 1))
        prog["fraction"] = round(base + weight * share, 4)
    elif kind == "stage":
        status = ev.get("status")
        prog["status"] = status if isinstance(status, str) else None
        end = status in ("done", "cached")
        prog["fraction"] = round(base + (weight if end else 0.0), 4)
    elif kind == "done":
        prog["fraction"] = 1.0
    prog["fraction"] = min(1.0, max(0.0, prog.get("fraction") or 0.0))
    prog["t"] = number(ev, "t", 0.0, T_MAX)
    return prog


_READ = object()


def ingest(c, run_id: str, attempt_id: int | None, events: list[dict],
           checked: bool = False, progress: str | None | object = _READ) -> None:
    """Store events and the run's progress (inside the caller's transaction). Events are
    cleaned first (:func:`service.events.clean`): nothing non-finite is stored; ``checked``
    events (a POST's, which :func:`service.events.check_batch` passed) are not checked
    twice. Heartbeats only prove the worker alive; they are not stored. ``progress``: the
    run's stored progress column when the caller read it in this transaction already."""
    events = [e for e in (events if checked else (clean(ev) for ev in events))
              if e is not None and e.get("event") != "heartbeat"]
    if not events:
        return
    if progress is _READ:
        row = c.execute("SELECT progress FROM runs WHERE id = ?", (run_id,)).fetchone()
        progress = row[0] if row else None
    prog = loads(progress) if progress else None
    prog = prog if isinstance(prog, dict) else None
    rows = []
    now = time.time()
    for ev in events:
        t = number(ev, "t", 0.0, T_MAX) or now
        kind = str(ev.get("event", "unknown"))[:32]
        rows.append((run_id, attempt_id, t, kind, dumps(ev)))
        if kind in ("progress", "stage", "done"):
            prog = progress_of(ev, prog)
    c.executemany("INSERT INTO events (run_id, attempt, t, kind, data) VALUES (?, ?, ?, ?, ?)",
                  rows)
    c.execute("UPDATE runs SET progress = ? WHERE id = ? AND status = 'running'",
              (dumps(prog), run_id))


class Dispatcher:
    def __init__(self, store: Store, executor: Executor, data_dir: Path, workers: int,
                 default_time_limit_s: float, heartbeat_timeout_s: float = 300.0):
        self.store, self.executor = store, executor
        self.data_dir, self.workers = Path(data_dir), workers
        self.default_time_limit_s = default_time_limit_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.backoff_s = 0.0  # > 0 while the disk is full (or the db unwritable)
        self.handles: dict[str, Handle] = {}  # run id -> running attempt
        self.slots: dict[str, int] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._resume_at = 0.0
        self.stats = {"started": 0, "retried": 0, "adopted": 0}
        self._model_keys: dict[str, str | None] = {}  # queued run id -> its model's key

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        self.recover()
        self._thread = threading.Thread(target=self._loop, name="dispatcher", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        self._wake.set()

    def stop(self, kill_workers: bool = True) -> None:
        """Stop dispatching; kill running workers and re-queue their runs (they resume from
        their checkpoints on the next start)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if not kill_workers:
            return
        with self._lock:
            for h in list(self.handles.values()):
                h.killed_for = "shutdown"
                self.executor.kill(h)
            deadline = time.time() + 5
            while time.time() < deadline and not all(self.executor.poll(h)
                                                     for h in self.handles.values()):
                time.sleep(0.02)
            self._reap()

    def busy(self) -> int:
        return len(self.handles)

    def _back_off(self, why: str) -> None:
        """Start no run for a while (doubling, up to a minute): the disk is full."""
        self.backoff_s = min(MAX_BACKOFF_S, max(1.0, 2 * self.backoff_s))
        self._resume_at = time.time() + self.backoff_s
        log.warning("dispatcher: %s; starting no run for %.0f s", why, self.backoff_s)

    def heard(self, run_id: str) -> None:
        """A worker reported (``POST /runs/{id}/events``): it is alive."""
        h = self.handles.get(run_id)
        if h is not None:
            h.heard_at, h.heard_any = time.time(), True

    # -- the loop -------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(TICK)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                with self._lock:
                    self._reap()
                    self._enforce()
                    if time.time() >= self._resume_at:
                        started = self._fill()
                        if started and self.backoff_s:
                            log.info("dispatcher: runs start again")
                            self.backoff_s = 0.0
            except Exception as exc:  # a bug here must not stop dispatching for good
                err = storage_error(exc)
                if err is None:
                    log.exception("dispatcher pass failed")
                    time.sleep(TICK)
                    continue
                # a full disk: wait, doubling up to a minute, and say so once a wait
                self._back_off(f"{err.message} ({exc})")
                self._stop.wait(self.backoff_s)

    def _reap(self) -> None:
        for run_id, h in list(self.handles.items()):
            exited = self.executor.poll(h)
            events, offset = h.read_events()
            if events or offset != h.offset:
                h.heard_at, h.heard_any = time.time(), True
                with self.store.tx() as c:
                    ingest(c, run_id, h.attempt_id, events)
                    c.execute("UPDATE attempts SET events_offset = ? WHERE id = ?",
                              (offset, h.attempt_id))
                h.offset = offset
            if exited:
                self._finish(h)
                del self.handles[run_id]
                self.slots.pop(run_id, None)

    def _finish(self, h: Handle) -> None:
        """Record an exited attempt and its run's outcome (once: compare-and-set)."""
        now = time.time()
        metrics = _read_metrics(h.run_dir)
        rc = h.exit_code
        if h.killed_for == "shutdown":
            a_status, outcome = "interrupted", "requeue"
        elif h.killed_for in ("cancelled", "timeout"):
            a_status, outcome = h.killed_for, h.killed_for
        elif h.killed_for == "silent":
            a_status, outcome = "crashed", "crashed"
        elif metrics is not None and rc in (0, None):  # None: adopted, exit status unknown
            a_status, outcome = "succeeded", "succeeded"
        elif rc in (1, 2):
            a_status, outcome = "failed", "failed"
        else:
            a_status, outcome = ("lost" if rc is None else "crashed"), "crashed"
        reason = _exit_reason(rc, h, self.heartbeat_timeout_s)
        code = {"crashed": "worker_died", "timeout": "time_limit"}.get(outcome, "run_failed")
        if h.killed_for == "silent":
            code = "worker_silent"
        if outcome in ("failed", "crashed") and not h.killed_for:
            err_code, message = _last_error(h.run_dir) if outcome == "failed" else (None, None)
            reason = message or reason
            if err_code:
                code = err_code
            elif _disk_low(h.run_dir):  # it could not even write why: the disk is full
                code, reason = "no_space", f"{reason}; the run folder's disk is full"
            if code in RETRYABLE:  # an infrastructure fault, not the run's own: retry it
                a_status, outcome = "crashed", "crashed"
            if code == "no_space":  # and start nothing for a while: the next would fail too
                self._back_off(f"run {h.run_id}: {reason}")
        log.info("run %s: worker %s ended (%s): %s", h.run_id, h.pid or "(remote)", a_status,
                 reason)
        with self.store.tx() as c:
            c.execute("UPDATE attempts SET status = ?, exit_code = ?, exited_at = ?, reason = ? "
                      "WHERE id = ?", (a_status, rc, h.exited_at or now,
                                       None if a_status == "succeeded" else reason,
                                       h.attempt_id))
            run = c.execute("SELECT sweep_id, status, failures, max_attempts FROM runs WHERE "
                            "id = ?", (h.run_id,)).fetchone()
            if run is None or run["status"] != "running":
                return  # cancelled meanwhile: the cancel was recorded already
            if outcome == "succeeded":
                c.execute("UPDATE runs SET status = 'succeeded', metrics = ?, finished_at = ?, "
                          "error = NULL WHERE id = ? AND status = 'running'",
                          (dumps(metrics), now, h.run_id))
                done = c.execute("SELECT id, key, dir, metrics FROM runs WHERE id = ?",
                                 (h.run_id,)).fetchone()
                self._link_waiting(c, done["key"], dict(done), now)
            elif outcome == "requeue":
                # interrupted, not failed (the coordinator shut down): it keeps its place in
                # the queue, so a restart resumes it first, from its checkpoint
                c.execute("UPDATE runs SET status = 'queued' WHERE id = ?", (h.run_id,))
            elif outcome == "crashed" and run["failures"] + 1 < run["max_attempts"]:
                c.execute("UPDATE runs SET status = 'queued', queued_at = ?, failures = "
                          "failures + 1, error = ? WHERE id = ?",
                          (now, dumps({"code": code, "message": reason}), h.run_id))
                self.stats["retried"] += 1
            else:
                c.execute("UPDATE runs SET status = ?, failures = failures + ?, error = ?, "
                          "finished_at = ? WHERE id = ?",
                          ("cancelled" if outcome == "cancelled" else "failed",
                           int(outcome == "crashed"), dumps({"code": code, "message": reason}),
                           now, h.run_id))
            refresh_sweep(c, run["sweep_id"], now)

    def _enforce(self) -> None:
        """Kill workers whose run is no longer ``running`` in the db, or over its limit."""
        if not self.handles:
            return
        ids = list(self.handles)
        marks = ",".join("?" * len(ids))
        rows = self.store.all(f"SELECT id, status, time_limit_s FROM runs WHERE id IN ({marks})",
                              ids)
        now = time.time()
        for r in rows:
            h = self.handles[r["id"]]
            if h.killed_for:
                continue
            if r["status"] != "running":
                h.killed_for = "cancelled"
            elif now - h.started_at > r["time_limit_s"]:
                h.killed_for = "timeout"
            elif now - h.heard_at > (self.heartbeat_timeout_s if h.heard_any else
                                     max(self.heartbeat_timeout_s, STARTUP_GRACE_S)):
                h.killed_for = "silent"
                log.warning("run %s: worker pid %d silent for %.0f s; killing it", r["id"],
                            h.pid, now - h.heard_at)
            else:
                continue
            self.executor.kill(h)

    def _fill(self) -> int:
        """Start queued runs on free slots; returns how many started."""
        free = self.workers - len(self.handles)
        if free <= 0:
            return 0
        started = 0
        running_keys = {h.key for h in self.handles.values()}
        training = {h.model_key for h in self.handles.values() if h.model_key}
        # runs whose key is running elsewhere wait for its result: leave them out here, so
        # thousands of such duplicates never hide the runs queued behind them
        marks = ",".join("?" * len(running_keys))
        waiting = f" AND (force = 1 OR key NOT IN ({marks}))" if running_keys else ""
        queued = self.store.all("SELECT id, key, force, spec, dir, sweep_id, created_at FROM "
                                f"runs WHERE status = 'queued'{waiting} ORDER BY priority "
                                "DESC, queued_at, seq LIMIT ?",
                                (*running_keys, free + 50))
        # keep the model keys of the runs at the queue's head only (a cancelled or linked
        # run's entry would stay for the coordinator's lifetime)
        self._model_keys = {r["id"]: self._model_keys[r["id"]] for r in queued
                            if r["id"] in self._model_keys}
        for run in queued:
            if free <= 0:
                break
            if run["id"] in self.handles:
                continue  # cancelled and retried before its old worker was reaped
            if run["key"] in running_keys and not run["force"]:
                continue  # the same run is running for another sweep: wait for its result
            if not run["force"] and self._link_existing(run):
                continue
            if run["id"] not in self._model_keys:  # resolved once a run, not every pass
                self._model_keys[run["id"]] = _model_key(run["spec"])
            run["model_key"] = self._model_keys[run["id"]]
            if run["model_key"] in training and (  # holds no None: see the add below
                    run["force"] or not has_model(self.executor.cache_dir, run["model_key"])):
                continue  # its model is training elsewhere: it would hold a slot on the lock
            if self._start(run):
                running_keys.add(run["key"])
                if run["model_key"]:
                    training.add(run["model_key"])
                free -= 1
                started += 1
        return started

    def _link_waiting(self, c, key: str, result: dict, now: float) -> int:
        """Link every queued, unforced run of ``key`` to ``result`` (``{"id", "dir",
        "metrics"}``: a succeeded run of the key, or an imported result; in the caller's
        transaction). Duplicates that waited drain in one statement, however many there are;
        returns how many."""
        sweeps = [r[0] for r in c.execute(
            "SELECT DISTINCT sweep_id FROM runs WHERE key = ? AND status = 'queued' AND "
            "force = 0", (key,))]
        if not sweeps:
            return 0
        n = c.execute("UPDATE runs SET status = 'succeeded', reused_from = ?, dir = ?, "
                      "metrics = ?, finished_at = ?, progress = ? WHERE key = ? AND status = "
                      "'queued' AND force = 0",
                      (result["id"], result["dir"], result["metrics"], now,
                       dumps({"fraction": 1.0, "reused": True}), key)).rowcount
        for sweep_id in sweeps:
            refresh_sweep(c, sweep_id, now)
        return n

    def _link_existing(self, run: dict) -> bool:
        """Link ``run`` (and every other queued copy of its key) to its key's result, if there
        is one (:func:`service.results.find_result`: computed here, else imported)."""
        with self.store.tx() as c:
            done = find_result(c, run["key"])
            if done is None:
                return False
            self._link_waiting(c, run["key"], done, time.time())
        return True

    def _start(self, run: dict) -> bool:
        now = time.time()
        token = secrets.token_hex(12)
        slot = min(set(range(self.workers)) - set(self.slots.values()), default=0)
        with self.store.tx() as c:
            n = c.execute("UPDATE runs SET status = 'running', attempts = attempts + 1, "
                          "started_at = coalesce(started_at, ?), progress = NULL WHERE id = ? "
                          "AND status = 'queued'", (now, run["id"])).rowcount
            if not n:
                return False
            number = c.execute("SELECT attempts FROM runs WHERE id = ?", (run["id"],))\
                .fetchone()[0]
            attempt_id = c.execute(
                "INSERT INTO attempts (run_id, number, token, status, slot, spawned_at) VALUES "
                "(?, ?, ?, 'starting', ?, ?)", (run["id"], number, token, slot, now)).lastrowid
            refresh_sweep(c, run["sweep_id"], now)
        run_dir = self.data_dir / run["dir"]
        try:
            h = self.executor.start(run["id"], attempt_id, token, run["spec"], run_dir, slot,
                                    self.wake, run["created_at"] if run["force"] else None)
        except OSError as exc:
            if storage_error(exc) is not None:  # a full disk: queue it again and back off
                with self.store.tx() as c:
                    c.execute("UPDATE attempts SET status = 'failed', reason = ? WHERE id = ?",
                              (f"could not start the worker: {exc}", attempt_id))
                    c.execute("UPDATE runs SET status = 'queued', attempts = attempts - 1 "
                              "WHERE id = ?", (run["id"],))
                    refresh_sweep(c, run["sweep_id"], now)
                raise
            with self.store.tx() as c:
                msg = f"could not start the worker: {exc}"
                c.execute("UPDATE attempts SET status = 'failed', reason = ? WHERE id = ?",
                          (msg, attempt_id))
                c.execute("UPDATE runs SET status = 'failed', finished_at = ?, error = ? WHERE "
                          "id = ?", (now, dumps({"code": "start_failed", "message": msg}),
                                     run["id"]))
                refresh_sweep(c, run["sweep_id"], now)
            return False
        h.key = run["key"]
        h.model_key = run["model_key"]  # resolved by _fill
        with self.store.tx() as c:
            c.execute("UPDATE attempts SET status = 'running', pid = ?, proc_start = ?, "
                      "started_at = ?, events_offset = ? WHERE id = ?",
                      (h.pid or None, h.proc_start or None, h.started_at, h.offset, attempt_id))
        self.handles[run["id"]] = h
        self.slots[run["id"]] = slot
        self.stats["started"] += 1
        log.info("run %s attempt %d started: worker %s, slot %d", run["id"], number,
                 h.pid or token, slot)
        return True

    # -- restart --------------------------------------------------------------------------
    def recover(self) -> None:
        """Adopt or finish the attempts a previous coordinator left behind; re-queue the rest."""
        rows = self.store.all(
            "SELECT a.*, r.dir AS run_dir, r.key AS key, r.spec AS spec, r.status AS run_status "
            "FROM attempts a "
            "JOIN runs r ON r.id = a.run_id WHERE a.status IN ('starting', 'running')")
        for a in rows:
            pid, start = a["pid"], a["proc_start"]
            run_dir = self.data_dir / a["run_dir"]
            # the executor finds its worker: by PID + start time, else by the attempt's token
            h = self.executor.adopt(a["run_id"], a["id"], pid, start, run_dir,
                                    a["started_at"] or a["spawned_at"], a["events_offset"],
                                    token=a["token"])
            if h is None:  # gone: finish it from its folder, as if we had seen it exit
                h = Handle(a["run_id"], a["id"], pid or 0, start or 0, run_dir,
                       a["started_at"] or a["spawned_at"], a["events_offset"])
            else:
                self.stats["adopted"] += 1
                log.info("adopted worker %s of run %s", h.pid or a["token"], a["run_id"])
            h.key, h.model_key = a["key"], _model_key(a["spec"])
            with self.store.tx() as c:
                c.execute("UPDATE attempts SET status = 'running', pid = ?, proc_start = ? "
                          "WHERE id = ?", (h.pid or None, h.proc_start or None, a["id"]))
            self.handles[a["run_id"]] = h
            self.slots[a["run_id"]] = a["slot"] if a["slot"] is not None else 0
        with self._lock:
            self._reap()
        # a run 'running' without a live attempt (cannot happen in one transaction, but the
        # db is the truth): queue it again
        with self.store.tx() as c:
            ids = [r[0] for r in c.execute(
                "SELECT id FROM runs WHERE status = 'running' AND id NOT IN (SELECT run_id FROM "
                "attempts WHERE status = 'running')")]
            for run_id in ids:
                if run_id not in self.handles:
                    c.execute("UPDATE runs SET status = 'queued', queued_at = ? WHERE id = ?",
                              (time.time(), run_id))


def _model_key(spec: str | dict) -> str | None:
    """The model stage's key of a run's stored spec (``c3dm.spec.stage_keys``, as its worker
    computes it), or None for a spec that no longer resolves (its worker will say why)."""
    try:
        return stage_keys(resolve(loads(spec) if isinstance(spec, str) else spec))["model"]
    except (KeyError, TypeError, ValueError):  # c3dm.spec.SpecError is a ValueError
        return None


def _read_metrics(run_dir: Path) -> dict | None:
    try:
        metrics = json.loads(read_regular(run_dir / "metrics.json", 0, 16 << 20))
    except (OSError, ValueError, RecursionError):
        return None
    return finite(metrics) if isinstance(metrics, dict) else None


def _last_error(run_dir: Path) -> tuple[str | None, str | None]:
    """The ``(reason, message)`` of the worker's last ``error`` event, if it wrote one."""
    try:
        size = (run_dir / "events.jsonl").stat().st_size
        data = read_regular(run_dir / "events.jsonl", max(0, size - (256 << 10)))
    except OSError:
        return None, None
    for line in reversed(data.splitlines()[-20:]):
        try:
            ev = json.loads(line)
        except (ValueError, RecursionError):
            continue
        if isinstance(ev, dict) and ev.get("event") == "error":
            code = ev.get("reason")
            return (code if isinstance(code, str) and len(code) <= 64 else None,
                    str(ev.get("message"))[:2000])
    return None, None


def _disk_low(folder: Path) -> bool:
    """Whether the disk of ``folder`` is (about) full: under 16 MiB or 2 % of it free."""
    try:
        usage = shutil.disk_usage(folder)
    except OSError:
        return False
    return usage.free < min(LOW_DISK_BYTES, usage.total // 50) + 4096


def _exit_reason(rc: int | None, h: Handle, heartbeat_s: float = 0.0) -> str:
    if h.killed_for == "timeout":
        return "stopped: the run exceeded its time limit"
    if h.killed_for == "silent":
        return (f"killed: the worker sent nothing (no event, no heartbeat) for "
                f"{heartbeat_s:g} s")
    if h.killed_for == "cancelled":
        return "cancelled"
    if h.killed_for == "shutdown":
        return "the coordinator shut down; re-queued"
    if rc is None:
        return "the worker process vanished (its exit status is unknown)"
    if rc < 0:
        return f"the worker was killed by signal {-rc}"
    return f"the worker exited with status {rc}"
