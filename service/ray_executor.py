"""The Ray executor: each run a Ray task on a cluster, the coordinator still the truth.

``c3dm serve --executor ray [--ray-address ADDR]`` (``pip install .[ray]``). Each attempt is
one Ray task reserving ``cpus_per_run`` CPUs, ``max_retries=0`` (the coordinator alone
retries, so nothing runs twice); inside it, :func:`workers.run.execute` runs the spec, the
same function ``python -m workers.cli`` runs for the local executor, with ``C3DM_THREADS``
set to the CPUs reserved.

Tasks are submitted by a **supervisor**: a detached actor (``c3dm-supervisor`` in namespace
``c3dm``, no CPUs, on the head node, which outlives coordinators and worker nodes) that owns
them, so they outlive a coordinator that dies; the next coordinator finds the supervisor by
name and re-attaches to the attempts it still knows (``adopt``, by the attempt's token), as
the local executor adopts processes.

**Events and results travel through Ray**: the task pushes its progress events (numbered,
``seq``) to the supervisor; the coordinator pulls them (``poll``) and appends them to the run
folder's ``events.jsonl`` on its own disk, acknowledging what it wrote; the task's return
value carries the outcome (exit status 0 / 1 / 2 as the CLI's), the metrics, which the
coordinator writes to ``metrics.json`` if the shared folder did not bring it, and the events
not pushed yet (the ``done`` or ``error`` event among them), and the coordinator's waiter
thread, blocked in the supervisor's ``wait``, gets all of it in the reply that tells it the
task ended: a run's end costs one round trip, not three (push, poll, outcome). A crash of
the Ray worker or a lost node makes the task fail: the attempt ends with no exit status and
goes into the coordinator's retry path. Cancel is ``ray.cancel(ref, force=True)``.

**What the cluster must provide**: the coordinator's data folder's ``runs/`` and ``cache/``
at the same path on every node (a shared mount, e.g. one volume), so run folders (the
artifacts: fixation images, recordings, episodes) and the stage cache are where the
coordinator serves them from; and this package installed on every node (the same image).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import ray

from service.executor import Handle

log = logging.getLogger("c3dm.service")
NAMESPACE = "c3dm"
SUPERVISOR = "c3dm-supervisor"
FINISHED_TTL_S = 3600.0  # how long the supervisor remembers a finished attempt
PUSH_EVERY_S = 0.2
WAIT_S = 60.0  # how long one supervisor.wait call blocks before the coordinator renews it
# the supervisor's threads for those calls (Ray starts them all up front): attempts beyond
# this many are still seen to end, at the dispatcher's next poll instead of at once
WAITERS = 128
HEAD = "node:__internal_head__"  # Ray's resource of the head node: the supervisor lives there


_supervisors: dict[str, object] = {}  # in a Ray worker: the supervisor's handle, by actor id


def _supervisor(actor_id: str):
    """The supervisor, looked up by name once per worker process: an actor handle passed as
    a task argument costs each task ~2 ms to (de)serialise."""
    if actor_id not in _supervisors:
        _supervisors.clear()
        _supervisors[actor_id] = ray.get_actor(SUPERVISOR, namespace=NAMESPACE)
    return _supervisors[actor_id]


def _run(spec: dict, out: str, cache: str, token: str, attempt_id: int, supervisor_id: str,
         threads: int, fresh_after: float | None = None, heartbeat_s: float = 0.0) -> dict:
    """The Ray task: one attempt of one run, in a Ray worker process."""
    os.environ["C3DM_THREADS"] = str(threads)
    supervisor = _supervisor(supervisor_id)
    ctx = ray.get_runtime_context()
    supervisor.started.remote(token, os.getpid(), ctx.get_node_id())  # no round trip
    from c3dm.spec import SpecError
    from workers.run import error_code, execute, heartbeat

    seq = itertools.count()
    batch: list[dict] = []
    last = [time.monotonic()]
    pending: list = []
    lock = threading.Lock()  # the heartbeat thread emits too

    def flush() -> None:
        if batch:
            pending.append(supervisor.push.remote(token, list(batch)))
            batch.clear()
        last[0] = time.monotonic()

    def emit(ev: dict) -> None:
        with lock:
            batch.append({**ev, "seq": next(seq), "attempt": attempt_id})
            if ev.get("event") in ("done", "error"):
                return  # the last events travel with the result (no push, no round trip)
            if ev.get("event") != "progress" or time.monotonic() - last[0] > PUSH_EVERY_S:
                flush()

    Path(out).mkdir(parents=True, exist_ok=True)
    try:
        with heartbeat(emit, heartbeat_s):
            metrics = execute(spec, out, cache, emit, fresh_after)
        result = {"rc": 0, "metrics": metrics}
    except SpecError as exc:
        emit({"event": "error", "t": time.time(), "reason": error_code(exc),
              "message": f"bad spec: {exc.details}"})
        result = {"rc": 2, "metrics": None}
    except Exception as exc:  # the run failed: logged in its folder and its error event
        result = {"rc": 1, "metrics": None, "error": f"{type(exc).__name__}: {exc}"}
    ray.get(pending)  # every pushed event is with the supervisor before the result is
    with lock:
        result["events"] = list(batch)  # the rest, the done or error event among them
    return result


run_task = ray.remote(max_retries=0)(_run)


@ray.remote(num_cpus=0, max_restarts=0, max_task_retries=0,
            concurrency_groups={"wait": WAITERS})
class Supervisor:
    """Owns the run tasks; holds each attempt's events until the coordinator acknowledges
    them. Threaded (``max_concurrency``): pushes, polls and cancels do not wait on each other,
    and each running attempt's ``wait`` blocks a thread of its own group."""

    def __init__(self):
        self.runs: dict[str, dict] = {}
        self.lock = threading.Lock()
        self.actor_id = ray.get_runtime_context().get_actor_id()

    def submit(self, token: str, attempt_id: int, spec: dict, out: str, cache: str,
               cpus: float, threads: int, fresh_after: float | None = None,
               heartbeat_s: float = 0.0) -> None:
        ref = run_task.options(
            num_cpus=cpus, max_retries=0, retry_exceptions=False, name=f"c3dm-{token}",
        ).remote(spec, out, cache, token, attempt_id, self.actor_id, threads, fresh_after,
                 heartbeat_s)
        with self.lock:
            self._gc()
            self.runs[token] = {"ref": ref, "events": {}, "acked": 0, "pid": None,
                                "node": None, "result": None, "finished": None}

    def started(self, token: str, pid: int, node: str) -> None:
        with self.lock:
            if token in self.runs:
                self.runs[token].update(pid=pid, node=node)

    def push(self, token: str, events: list[dict]) -> None:
        with self.lock:
            r = self.runs.get(token)
            if r is not None:
                r["events"].update({ev["seq"]: ev for ev in events if ev["seq"] >= r["acked"]})

    def poll(self, token: str, acked: int) -> dict:
        """Events from ``acked`` on (contiguous), and the outcome once the task is over."""
        with self.lock:
            r = self.runs.get(token)
            if r is None:
                return {"known": False}
            r["acked"] = max(r["acked"], acked)
            for s in [s for s in r["events"] if s < r["acked"]]:
                del r["events"][s]
        return self._state(r)

    def _state(self, r: dict) -> dict:
        if r["result"] is None and ray.wait([r["ref"]], timeout=0)[0]:
            result = self._outcome(r["ref"])
            with self.lock:
                r["events"].update({ev["seq"]: ev for ev in result.pop("events", ())})
                r["result"], r["finished"] = result, time.time()
        with self.lock:
            events, s = [], r["acked"]
            while s in r["events"]:
                events.append(r["events"][s])
                s += 1
            return {"known": True, "events": events, "result": r["result"],
                    "pid": r["pid"], "node": r["node"]}

    @staticmethod
    def _outcome(ref) -> dict:
        try:
            return ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            return {"rc": -9, "metrics": None, "error": "cancelled"}
        except ray.exceptions.RayError as exc:  # worker crashed, node died, object lost
            return {"rc": None, "metrics": None, "error": f"{type(exc).__name__}: "
                                                          f"{str(exc)[:500]}"}

    def cancel(self, token: str) -> bool:
        with self.lock:
            r = self.runs.get(token)
        if r is None or r["result"] is not None:
            return False
        ray.cancel(r["ref"], force=True)
        return True

    @ray.method(concurrency_group="wait")
    def wait(self, token: str, timeout: float) -> dict | None:
        """Block up to ``timeout`` s until this attempt's task is over, then return what
        :meth:`poll` would, so the coordinator learns the outcome in the reply that says the
        task ended (None: still running). Its own thread pool: one blocked call per attempt
        never holds up pushes, polls or cancels."""
        with self.lock:
            r = self.runs.get(token)
        if r is None:
            return {"known": False}
        ready, _ = ray.wait([r["ref"]], timeout=timeout)
        return self._state(r) if ready else None

    def ping(self) -> str:
        return ray.get_runtime_context().get_node_id()

    def _gc(self) -> None:
        old = time.time() - FINISHED_TTL_S
        for token in [t for t, r in self.runs.items() if r["finished"] and r["finished"] < old]:
            del self.runs[token]


@dataclass
class RayHandle(Handle):
    token: str = ""
    acked: int = 0  # events written to events.jsonl (the next seq expected)
    node: str | None = None


class RayExecutor:
    """Runs on a Ray cluster (``address``; None starts a private local one of ``workers``
    x ``cpus_per_run`` CPUs) through the supervisor actor. Each task sends a heartbeat event
    every ``heartbeat_s`` seconds (the local workers' ``$C3DM_HEARTBEAT_S``), so the
    dispatcher's silence rule (``--heartbeat-timeout``) covers Ray runs alike: a task that
    goes silent is cancelled and retried."""

    def __init__(self, cache_dir: Path, workers: int, address: str | None = None,
                 cpus_per_run: float = 1.0, init_kwargs: dict | None = None,
                 heartbeat_s: float = 60.0):
        self.cache_dir, self.cpus, self.heartbeat_s = Path(cache_dir), cpus_per_run, heartbeat_s
        self.threads = max(1, int(cpus_per_run))
        if not ray.is_initialized():
            kw = {"namespace": NAMESPACE, "log_to_driver": False, "include_dashboard": False,
                  **(init_kwargs or {})}
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(address="local", num_cpus=max(1, int(workers * cpus_per_run)),
                         object_store_memory=kw.pop("object_store_memory", 100 << 20), **kw)
        self.supervisor = Supervisor.options(
            name=SUPERVISOR, namespace=NAMESPACE, lifetime="detached", get_if_exists=True,
            max_concurrency=64, resources={HEAD: 0.001}).remote()
        ray.get(self.supervisor.ping.remote(), timeout=120)
        # each attempt has a supervisor.wait call out, whose reply (the task ended, with its
        # outcome and last events) wakes the dispatcher at once and is what the next poll()
        # reads: no polling loop, no round trip after the task ends but that reply
        self._ready: dict[str, dict] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def _watch(self, token: str, on_exit) -> None:
        def ended(future) -> None:
            if self._stop.is_set():
                return
            try:
                state = future.result()
            except Exception:  # disconnected or the supervisor is gone: poll() will tell
                return
            if state is None:  # still running: renew the call (from a thread of ours)
                threading.Thread(target=self._watch, args=(token, on_exit), daemon=True).start()
                return
            with self._lock:
                self._ready[token] = state
            on_exit()

        self.supervisor.wait.remote(token, WAIT_S).future().add_done_callback(ended)

    # -- the executor contract ------------------------------------------------------------
    def start(self, run_id, attempt_id, token, spec, run_dir, slot, on_exit,
              fresh_after=None) -> RayHandle:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        events = run_dir / "events.jsonl"
        offset = events.stat().st_size if events.exists() else 0
        try:
            ray.get(self.supervisor.submit.remote(token, attempt_id, spec, str(run_dir),
                                                  str(self.cache_dir), self.cpus,
                                                  self.threads, fresh_after, self.heartbeat_s),
                    timeout=60)
        except (ray.exceptions.RayError, TimeoutError) as exc:
            raise OSError(f"the Ray cluster did not take the run: {exc}") from None
        self._watch(token, on_exit)
        return RayHandle(run_id, attempt_id, 0, 0, run_dir, time.time(), offset, token=token)

    def adopt(self, run_id, attempt_id, pid, proc_start, run_dir, started_at, offset,
              token=""):
        h = RayHandle(run_id, attempt_id, 0, 0, Path(run_dir), started_at, offset,
                      token=token, acked=_next_seq(Path(run_dir), attempt_id))
        try:
            state = ray.get(self.supervisor.poll.remote(token, h.acked), timeout=30)
        except (ray.exceptions.RayError, TimeoutError):
            return None
        return h if state["known"] else None

    def poll(self, handle: Handle) -> bool:
        if not isinstance(handle, RayHandle):  # an attempt no supervisor knows: ended
            handle.exited_at = handle.exited_at or time.time()
            return True
        if handle.exited_at is not None:
            return True
        with self._lock:
            state = self._ready.pop(handle.token, None)
        try:
            if state is None:
                state = ray.get(self.supervisor.poll.remote(handle.token, handle.acked),
                                timeout=30)
        except (ray.exceptions.RayError, TimeoutError) as exc:
            log.warning("run %s: the Ray supervisor is unreachable (%s): attempt lost",
                        handle.run_id, exc)
            state = {"known": False}
        if not state["known"]:
            handle.exit_code, handle.exited_at = None, time.time()
            return True
        events = [ev for ev in state["events"] if ev["seq"] >= handle.acked]
        if events:  # (the waiter's state may repeat events this handle has written)
            with open(handle.run_dir / "events.jsonl", "ab") as f:
                f.write(b"".join(json.dumps(ev).encode() + b"\n" for ev in events))
            handle.acked = events[-1]["seq"] + 1
        handle.node = state["node"]
        result = state["result"]
        if result is None:
            return False
        if result["rc"] is None:
            log.warning("run %s: Ray attempt lost: %s", handle.run_id, result.get("error"))
        if result.get("metrics") is not None and not (handle.run_dir / "metrics.json").exists():
            _write_atomic(handle.run_dir / "metrics.json", result["metrics"])
        handle.exit_code, handle.exited_at = result["rc"], time.time()
        return True

    def kill(self, handle: Handle) -> None:
        if isinstance(handle, RayHandle) and handle.exited_at is None:
            with contextlib.suppress(ray.exceptions.RayError, TimeoutError):
                ray.get(self.supervisor.cancel.remote(handle.token), timeout=30)

    def close(self, disconnect: bool = True) -> None:
        """Stop watching and disconnect (the supervisor and its runs go on: a next coordinator
        re-attaches); ``disconnect=False`` keeps this process's Ray connection for others."""
        self._stop.set()
        if disconnect and ray.is_initialized():
            ray.shutdown()


def _next_seq(run_dir: Path, attempt_id: int) -> int:
    """The next event number of ``attempt_id`` after what ``events.jsonl`` holds already
    (a coordinator killed between writing events and recording that it had: no repeats)."""
    try:
        lines = (run_dir / "events.jsonl").read_bytes().splitlines()
    except OSError:
        return 0
    nxt = 0
    for line in lines:
        with contextlib.suppress(ValueError, AttributeError):
            ev = json.loads(line)
            if ev.get("attempt") == attempt_id and isinstance(ev.get("seq"), int):
                nxt = max(nxt, ev["seq"] + 1)
    return nxt


def _write_atomic(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True))
    os.replace(tmp, path)
