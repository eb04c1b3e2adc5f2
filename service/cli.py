"""``c3dm serve``, ``c3dm sweep submit|status|cancel|retry|priority``,
``c3dm results export|import``, ``c3dm schedule ...`` (:mod:`service.schedule_cli`),
``c3dm bench api`` and ``c3dm bench sweep``.

Imports stay inside the handlers, so ``c3dm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from c3dm.errors import UsageError
from c3dm.vocab import RUN_STATUSES

SERVE_HELP = """Start the coordinator: the JSON API, the SQLite store and the local workers.

Every flag has an environment variable (flag wins). C3DM_API_TOKEN (environment only, so it
stays out of `ps`): when set, state-changing routes need `Authorization: Bearer <token>`.
Listening beyond loopback needs a token. Data folder layout: DATA/coordinator.db, DATA/runs/
<run_id>/ (run folders), DATA/cache/ (the stage cache shared by runs), DATA/results/<run_key>/
(the folders of imported results).

With --executor ray each run is a Ray task (pip install '.[ray]'); the cluster's nodes must
see DATA/runs and DATA/cache at the same path (a shared mount); events and results come back
through Ray. Schedules (POST /schedules, `c3dm schedule`) fire from this process."""

RESULTS_HELP = """Result rows (JSON lines; docs/results.md): a row per run, one per evaluation
episode.

`c3dm results export SWEEP_ID > rows.jsonl` writes a sweep's rows; `c3dm results import
rows.jsonl` loads them into another coordinator, where posting the same sweep then reuses
them (`runs_reused`) instead of running them again; `c3dm report rows.jsonl --out DIR`
builds the report from them alone."""
BATCH_BYTES = 512 << 10  # rows a POST /results (the server takes bodies up to 1 MiB)


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name)
    if value is None:
        return default
    try:
        return int(value)
    except ValueError:
        raise UsageError(f"${name} must be an integer, got {value!r}") from None


def register(commands, bench) -> None:
    cores = len(os.sched_getaffinity(0))
    p = commands.add_parser("serve", help="start the experiment coordinator (HTTP API)",
                            description=SERVE_HELP,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default=os.environ.get("C3DM_HOST", "127.0.0.1"),
                   help="address to listen on ($C3DM_HOST; default 127.0.0.1, loopback)")
    p.add_argument("--port", type=int, default=None,
                   help="port ($C3DM_PORT; default 8321; 0 picks a free one)")
    p.add_argument("--data-dir", default=os.environ.get("C3DM_DATA_DIR", "var"),
                   help="the data folder: database, run folders, cache ($C3DM_DATA_DIR; "
                        "default ./var)")
    p.add_argument("--workers", type=int, default=None,
                   help=f"worker processes run at once ($C3DM_WORKERS; default the cores: "
                        f"{cores})")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="default per-run time limit ($C3DM_TIME_LIMIT_S; default 86400); a "
                        "sweep's time_limit_s overrides it")
    p.add_argument("--import-dir", default=os.environ.get("C3DM_IMPORT_DIR") or None,
                   metavar="DIR", help="import the result rows of every *.jsonl under DIR at "
                                       "start-up ($C3DM_IMPORT_DIR; default none): sweeps then "
                                       "reuse them; importing the same rows again is a no-op")
    p.add_argument("--executor", default=os.environ.get("C3DM_EXECUTOR", "local"),
                   choices=("local", "ray"),
                   help="where runs execute ($C3DM_EXECUTOR): local worker processes "
                        "(default) or Ray tasks (needs `pip install .[ray]`)")
    p.add_argument("--ray-address", default=os.environ.get("C3DM_RAY_ADDRESS"),
                   help="the Ray cluster to join ($C3DM_RAY_ADDRESS, e.g. ray-head:6379); "
                        "default: start a private local Ray of --workers CPUs")
    p.add_argument("--ray-cpus-per-run", type=float, default=None, metavar="N",
                   help="CPUs each run reserves on Ray ($C3DM_RAY_CPUS_PER_RUN; default 1); "
                        "its torch threads follow")
    p.add_argument("--auth-reads", action=argparse.BooleanOptionalAction, default=None,
                   help="reads (logs, artifacts, pages, the API) need the token too; default: "
                        "on when a token is set and --host is not loopback ($C3DM_AUTH_READS "
                        "1/0). /healthz stays open for probes")
    p.add_argument("--heartbeat-timeout", type=float, default=None, metavar="SECONDS",
                   help="kill and retry (as a crash) a worker silent this long "
                        "($C3DM_HEARTBEAT_TIMEOUT_S; default 300; workers beat every fifth "
                        "of it)")
    p.add_argument("--log-level", default=os.environ.get("C3DM_LOG_LEVEL", "INFO"),
                   choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   help="($C3DM_LOG_LEVEL; default INFO)")
    p.set_defaults(handler=cmd_serve)

    sweep = commands.add_parser("sweep", help="submit, watch and cancel sweeps on a coordinator")
    sub = sweep.add_subparsers(dest="sweep_command", metavar="ACTION")
    sweep.set_defaults(handler=lambda args: sweep.print_help() or 2)

    def common(q) -> None:
        q.add_argument("--server", "--url", default=None,
                       help="coordinator URL ($C3DM_SERVER; default http://127.0.0.1:8321); "
                            "the token comes from $C3DM_API_TOKEN")
        q.add_argument("--json", action="store_true", help="print the JSON answer")

    q = sub.add_parser("submit", help="post a SweepSpec file")
    q.add_argument("file", help="a SweepSpec JSON file ('-' reads standard input)")
    q.add_argument("--wait", action="store_true",
                   help="follow the sweep to its end: a bar of runs done / total with ETA")
    q.add_argument("--idempotency-key", default=None,
                   help="a retried submit with the same key returns the first sweep")
    common(q)
    q.set_defaults(handler=cmd_submit)
    q = sub.add_parser("plan", help="which runs of a SweepSpec file the committed result rows "
                       "already hold, and what the rest would cost (no coordinator)",
                       description=PLAN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("file", nargs="+", help="a SweepSpec JSON file ('-' reads standard "
                   "input); several: one summary line each and their total")
    q.add_argument("--rows", action="append", metavar="DIR",
                   help="a folder of row files (*.jsonl, searched recursively), or one file; "
                        "repeatable (default: docs/results)")
    q.add_argument("--missing", metavar="OUT",
                   help="write a SweepSpec of the runs the rows do not hold to OUT (the same "
                        "name with ' (the rest)', report hints and priority)")
    q.add_argument("--where", action="append", default=[], metavar="FIELD=VALUE",
                   help="only the runs whose resolved FIELD (a RunSpec field or "
                        "policy.<setting>) is VALUE (JSON, else a string); repeatable, all must "
                        "hold: e.g. --where method=ngdf --where epochs=1500")
    q.add_argument("--priority", type=int, default=None,
                   help="with --missing: the written sweep's priority (default: the file's)")
    q.add_argument("--json", action="store_true", help="print the plan as JSON")
    q.set_defaults(handler=cmd_plan)
    q = sub.add_parser("list", help="the coordinator's sweeps, newest first: id, status, "
                       "runs, name")
    q.add_argument("--status", default=None, choices=RUN_STATUSES,
                   help="only the sweeps in this status")
    q.add_argument("--limit", type=int, default=20, help="how many, 1 to 1000 (default 20)")
    common(q)
    q.set_defaults(handler=cmd_list)
    q = sub.add_parser("status", help="a sweep's counts by status, progress and ETA")
    q.add_argument("id")
    common(q)
    q.set_defaults(handler=cmd_status)
    q = sub.add_parser("cancel", help="cancel a sweep's queued and running runs, or one run "
                       "of it (an id run_...)")
    q.add_argument("id", help="a sweep's id (sw_...) or one run's (run_...)")
    common(q)
    q.set_defaults(handler=cmd_cancel)
    q = sub.add_parser("retry", help="re-queue a sweep's failed and cancelled runs (at the back "
                       "of its priority)")
    q.add_argument("id", help="a sweep's id (sw_...)")
    common(q)
    q.set_defaults(handler=cmd_retry)
    q = sub.add_parser("priority", help="set a sweep's queue priority: its queued runs start "
                       "before those of lower priority (default 0)")
    q.add_argument("id", help="a sweep's id (sw_...)")
    q.add_argument("priority", type=int, help="an integer from -100 to 100; higher starts first")
    common(q)
    q.set_defaults(handler=cmd_priority)

    res = commands.add_parser("results", help="export and import result rows (JSON lines)",
                              description=RESULTS_HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    rsub = res.add_subparsers(dest="results_command", metavar="ACTION")
    res.set_defaults(handler=lambda args: res.print_help() or 2)
    q = rsub.add_parser("export", help="a sweep's result rows, to standard output")
    q.add_argument("id", metavar="SWEEP_ID")
    q.add_argument("--out", "-o", metavar="FILE", help="write them to FILE instead")
    q.add_argument("--follow", action="store_true",
                   help="with --out: rewrite FILE (atomically) each time another run of the "
                        "sweep succeeds, until the sweep ends, so a study's finished cells "
                        "are on disk (and can be committed) as they come")
    q.add_argument("--every", type=float, default=30.0, metavar="S",
                   help="with --follow: seconds between polls (default 30)")
    q.add_argument("--patience", type=float, default=FOLLOW_PATIENCE, metavar="S",
                   help="with --follow: how long to keep retrying while the coordinator "
                        "cannot be reached (a restart), in seconds (default 600)")
    common(q)
    q.set_defaults(handler=cmd_results_export)
    q = rsub.add_parser("import", help="load result rows into a coordinator (POST /results)")
    q.add_argument("files", nargs="+", metavar="ROWS.jsonl")
    common(q)
    q.set_defaults(handler=cmd_results_import)

    from service.schedule_cli import register as register_schedule

    register_schedule(commands, common)

    b = bench.add_parser("api", help="coordinator throughput, latency and per-run overhead")
    b.add_argument("--runs", type=int, default=10_000,
                   help="runs in the db (default 10000; past 10000, finished copies of the "
                        "measured sweep fill it, up to 5000000)")
    b.add_argument("--clients", type=int, default=8, help="concurrent clients (default 8)")
    b.add_argument("--seconds", type=float, default=5.0, help="per measurement (default 5)")
    b.add_argument("--overhead-runs", type=int, default=4,
                   help="tiny real runs timed for the per-run overhead (default 4; 0 skips)")
    b.add_argument("--load-clients", type=int, default=50,
                   help="the load check: concurrent keep-alive clients (default 50)")
    b.add_argument("--load-requests", type=int, default=1000,
                   help="the load check: requests per client, a mix of reads and event posts "
                        "(default 1000; 0 skips it)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(handler=cmd_bench)
    b = bench.add_parser("executors", help="the same small sweep through the local executor "
                                           "and through a private Ray: wall time, overhead")
    b.add_argument("--runs", type=int, default=4, help="tiny synthetic runs (default 4)")
    b.add_argument("--workers", type=int, default=2, help="runs at once (default 2)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(handler=cmd_bench_executors)

    b = bench.add_parser("sweep", help="a sweep of N runs on W workers: wall time against "
                                       "its runs' own time / W, and where the rest went")
    b.add_argument("--runs", type=int, default=8, help="runs in the sweep (default 8)")
    b.add_argument("--workers", type=int, default=2, help="worker slots (default 2)")
    b.add_argument("--task", default="synthetic", help="the runs' task (default synthetic)")
    b.add_argument("--epochs", type=int, default=40, help="epochs a run (default 40)")
    b.add_argument("--demos", type=int, default=4, help="demos a run (default 4)")
    b.add_argument("--quick", action="store_true",
                   help="the quick profile as it is instead (~5 CPU-minutes a run)")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(handler=cmd_bench_sweep)

    k = bench.add_parser("kills", help="coordinator kill -9 during a sweep and during POST "
                                       "bursts: runs lost, duplicated, db integrity")
    k.add_argument("--trials", type=int, default=10, help="kills of each kind (default 10)")
    k.add_argument("--runs", type=int, default=4, help="runs in the killed sweep (default 4)")
    k.add_argument("--epochs", type=int, default=6, help="epochs of each run (default 6)")
    k.add_argument("--clients", type=int, default=8, help="posting clients (default 8)")
    k.add_argument("--seed", type=int, default=0, help="when to kill (default 0)")
    k.add_argument("--only", choices=("sweep", "posts"), default=None,
                   help="one kind of trial only")
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(handler=cmd_bench_kills)


def cmd_serve(args) -> int:
    import logging
    import signal
    import threading

    from service.app import LOOPBACK, App, Config

    port = args.port if args.port is not None else _env_int("C3DM_PORT", 8321)
    workers = args.workers if args.workers is not None else _env_int(
        "C3DM_WORKERS", len(os.sched_getaffinity(0)))
    limit = args.time_limit if args.time_limit is not None else float(
        os.environ.get("C3DM_TIME_LIMIT_S", 86400))
    if not 0 <= port <= 65535:
        raise UsageError(f"--port must be in 0..65535, got {port}")
    if not 0 <= workers <= 1024:
        raise UsageError(f"--workers must be in 0..1024, got {workers}")
    if limit <= 0:
        raise UsageError(f"--time-limit must be positive, got {limit}")
    heartbeat = args.heartbeat_timeout if args.heartbeat_timeout is not None else float(
        os.environ.get("C3DM_HEARTBEAT_TIMEOUT_S", 300))
    if not heartbeat > 0:
        raise UsageError(f"--heartbeat-timeout must be positive, got {heartbeat}")
    auth_reads = args.auth_reads
    if auth_reads is None and os.environ.get("C3DM_AUTH_READS") not in (None, ""):
        auth_reads = os.environ["C3DM_AUTH_READS"].lower() in ("1", "true", "yes", "on")
    # the token is read once, then taken out of the environment: nothing this process starts
    # (workers, tools) inherits it
    token = os.environ.pop("C3DM_API_TOKEN", None) or None
    if args.host not in LOOPBACK and not token:
        raise UsageError(f"refusing to listen on {args.host} without C3DM_API_TOKEN: set a "
                         "token to serve beyond loopback")
    if auth_reads and not token:
        raise UsageError("--auth-reads needs C3DM_API_TOKEN set")
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cpus = args.ray_cpus_per_run if args.ray_cpus_per_run is not None else float(
        os.environ.get("C3DM_RAY_CPUS_PER_RUN", 1))
    if cpus <= 0:
        raise UsageError(f"--ray-cpus-per-run must be positive, got {cpus}")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ModuleNotFoundError:
            raise UsageError("--executor ray needs Ray: pip install '.[ray]'") from None
    if args.import_dir and not Path(args.import_dir).is_dir():
        raise UsageError(f"--import-dir: no such folder: {args.import_dir}")
    from service.app import DataDirError

    config = Config(host=args.host, port=port, data_dir=Path(args.data_dir), workers=workers,
                    token=token, time_limit_s=limit, auth_reads=auth_reads,
                    heartbeat_timeout_s=heartbeat, executor=args.executor,
                    ray_address=args.ray_address, ray_cpus_per_run=cpus)
    try:
        app = App(config)
    except DataDirError as exc:
        raise UsageError(str(exc)) from None
    if args.import_dir:
        _import_dir(app, Path(args.import_dir))
    try:
        host, bound = app.start()
    except OSError as exc:
        app.close()
        raise UsageError(f"cannot listen on {args.host}:{port}: {exc.strerror}") from None
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    guard = ", token required for every route but /healthz" if config.guard_reads else \
        ", token required for writes" if token else ""
    print(f"c3dm coordinator on http://{host}:{bound} (data {app.data_dir}, {workers} workers"
          f"{' on Ray' if args.executor == 'ray' else ''}"
          f"{guard})", file=sys.stderr, flush=True)
    try:
        while not stop.wait(1):
            pass
    except KeyboardInterrupt:
        pass
    print("c3dm coordinator: stopping (running runs are re-queued)", file=sys.stderr)
    app.close(kill_workers=True)
    return 0


def _import_dir(app, folder: Path) -> None:
    """``--import-dir``: every row file under ``folder`` before anything is dispatched."""
    from reports.results import RowError
    from service.results import load_dir

    try:
        got = load_dir(app.store, app.data_dir, folder)
    except RowError as exc:
        app.close()
        raise UsageError(f"--import-dir: {exc}") from None
    print(f"c3dm coordinator: {got['runs']} runs in {got['files']} row files under {folder}: "
          f"{got['imported']} imported, {got['unchanged']} already here, {got['conflicts']} "
          "conflicting (the first kept)", file=sys.stderr, flush=True)


def _client(args):
    from service.client import Client

    return Client(args.server)


def _call(fn, *a):
    """``fn(*a)``; a client error (unreachable coordinator included) ends as a usage error."""
    return _patient(fn, 0.0, *a)


FOLLOW_PATIENCE = 600.0  # s a follower (submit --wait, export --follow) waits out a restart


def _patient(fn, patience: float, *a):
    """``fn(*a)``, retried while the coordinator cannot be reached (status 0: refused, reset,
    timed out) for up to ``patience`` seconds, so a follower rides over a restart; every other
    error, and the last unreachable one, ends it as a usage error."""
    from service.client import ClientError

    t0, said = time.monotonic(), False
    while True:
        try:
            return fn(*a)
        except ClientError as exc:
            waited = time.monotonic() - t0
            if exc.status != 0 or waited >= patience:
                raise UsageError(str(exc)) from None
            if not said:
                print(f"{exc}; retrying for up to {patience:.0f} s", file=sys.stderr)
                said = True
            time.sleep(min(2.0, max(0.0, patience - waited)))


def _line(s: dict) -> str:
    c = s.get("counts", {})
    counts = ", ".join(f"{k} {v}" for k, v in c.items() if v)
    eta = s.get("eta_s")
    eta_txt = f", ETA {_fmt_s(eta)}" if eta else ""
    prog = f" {100 * s['progress']:.0f} %" if "progress" in s else ""
    prio = f"; priority {s['priority']}" if s.get("priority") else ""
    return (f"{s['id']} {s['name']!r}: {s['status']}{prog} ({counts or 'no runs'}{eta_txt})"
            f"{prio}")


def _fmt_s(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def cmd_submit(args) -> int:
    from c3dm.errors import read_json_arg

    body = read_json_arg(args.file)
    client = _client(args)
    headers = {"Idempotency-Key": args.idempotency_key} if args.idempotency_key else {}
    created = _call(client.post, "/sweeps", body, headers)
    if args.json and not args.wait:
        print(json.dumps(created))
        return 0
    print(f"sweep {created['id']}: {created['runs_total']} runs ({created['runs_new']} new, "
          f"{created['runs_reused']} reused)", file=sys.stderr)
    if not args.wait:
        print(created["id"])
        return 0
    final = _follow(client, created["id"])
    print(json.dumps(final) if args.json else _line(final))
    return 0 if final["status"] == "succeeded" else 1


def _follow(client, sweep_id: str) -> dict:
    from tqdm import tqdm

    s = _call(client.get, f"/sweeps/{sweep_id}")
    bar = tqdm(total=s["runs_total"], desc=sweep_id, unit="run", file=sys.stderr,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}/{total} runs [{elapsed}"
                          "{postfix}]")
    try:
        while True:
            done = sum(s["counts"][k] for k in ("succeeded", "failed", "cancelled"))
            bar.n = done
            eta = s.get("eta_s")
            bar.set_postfix_str(f"ETA {_fmt_s(eta)}" if eta else "ETA ?", refresh=False)
            bar.refresh()
            if s["status"] in ("succeeded", "failed", "cancelled"):
                return s
            time.sleep(1.0)
            s = _patient(client.get, FOLLOW_PATIENCE, f"/sweeps/{sweep_id}")
    finally:
        bar.close()


PLAN_HELP = """\
Expands the sweep here (as POST /sweeps would) and looks its run keys up in result rows
(c3dm results export), so a study's next session sees what is left before it posts
anything. The runs the rows do not hold are grouped by the settings the file varies;
"like runs" is the median wall time of the rows' runs of the same method, constrain, task
(either form), observation, demonstrations and epochs that trained their own model (failing
that, of those at the nearest epochs, scaled by epochs), and the total sums it over the runs
that have one: a planning figure, for the machine the rows came from. A run that evaluates a
model another run of the plan trains (an evaluation-only axis) costs what the rows' runs that
reused a model took, of its method, task, observation and eval backend ("N evaluate a model
trained here"). A group whose settings the rows hold under another key says at which method
or task version (an earlier code computed them).

  c3dm sweep plan sweeps/precision-study.json
  c3dm sweep plan sweeps/*-study.json sweeps/budgets-*.json      # a line each, and the total
  c3dm sweep plan sweeps/precision-study.json --missing rest.json && c3dm sweep submit rest.json
  c3dm sweep plan sweeps/budgets-precision.json --where method=ngdf --missing ngdf.json \
      --priority 15
"""

def _row_results(paths: list[str]) -> list:
    from reports.results import RowError
    from service.results import read_rows, row_files

    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files += row_files(p)
        elif p.is_file():
            files.append(p)
        else:
            raise UsageError(f"--rows {p}: no such file or folder")
    out = []
    for f in files:
        try:
            out += read_rows(f)
        except RowError as exc:
            d = exc.details[0]
            raise UsageError(f"{d['path']}: {d['message']}") from None
    return out


def _where(terms: list[str]) -> dict:
    """``--where FIELD=VALUE`` terms as ``{field: value}`` (VALUE parsed as JSON, else kept as
    a string)."""
    out = {}
    for term in terms:
        field, eq, text = term.partition("=")
        if not eq or not field:
            raise UsageError(f"--where {term!r}: expected FIELD=VALUE, e.g. method=ngdf")
        try:
            out[field] = json.loads(text)
        except ValueError:
            out[field] = text
    return out


def sweep_plan(body, rows: list, where: dict | None = None) -> dict:
    """:func:`service.results.plan` of the sweep ``body`` (only its runs matching ``where``);
    an invalid sweep or filter is a usage error."""
    from service.errors import ApiError
    from service.results import plan
    from service.sweeps import expand, validate

    try:
        spec = validate(body)
        runs = expand(spec)
    except ApiError as exc:
        places = "; ".join(f"{d['path']}: {d['message']}" for d in exc.details[:5])
        raise UsageError(exc.message + (f" ({places})" if places else "")) from None
    named = [*spec.grid, *(f"policy.{p}" if k == "policy" else k for e in spec.include
                           for k in e for p in (e[k] if k == "policy" else [None]))]
    try:
        return plan(runs, list(dict.fromkeys(named)), rows, where)
    except KeyError as exc:
        raise NoSuchSetting(f"--where {exc.args[0]}: no run of the sweep has that setting") \
            from None


class NoSuchSetting(UsageError):
    """A ``--where`` setting that no run of the sweep has."""


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


def _plan_files(args, rows: list, where: dict) -> int:
    """Several sweep files: a summary line each (a file none of whose runs has a ``--where``
    setting counts none) and the total."""
    from c3dm.errors import read_json_arg

    if args.missing or args.priority is not None:
        raise UsageError("--missing and --priority take one sweep file")
    keys = ("runs", "held", "to_run", "estimate_cpu_hours", "runs_without_estimate")
    out = []
    for name in args.file:
        try:
            plan = sweep_plan(read_json_arg(name), rows, where)
        except NoSuchSetting:
            plan = dict.fromkeys(keys, 0)
        except UsageError as exc:
            raise UsageError(f"{name}: {exc}") from None
        out.append({"file": name, **{k: plan[k] for k in keys}})
    total = {k: round(sum(f[k] for f in out), 2) for k in keys}
    if args.json:
        print(json.dumps({"files": out, "total": total}))
        return 0
    for f in [*out, {"file": "total", **total}]:
        note = f"; {f['runs_without_estimate']} without an estimate" \
            if f["runs_without_estimate"] else ""
        print(f"{f['file']}: {f['runs']} runs, {f['held']} in the rows, {f['to_run']} to run, "
              f"about {f['estimate_cpu_hours']} CPU-hours by like runs{note}")
    return 0


def cmd_plan(args) -> int:
    from c3dm.errors import read_json_arg

    sources = args.rows or ["docs/results"]
    where = _where(args.where)
    if len(args.file) > 1:
        return _plan_files(args, _row_results(sources), where)
    args.file = args.file[0]
    body = read_json_arg(args.file)
    if args.priority is not None and not -100 <= args.priority <= 100:
        raise UsageError(f"--priority is -100 to 100, got {args.priority}")
    plan = sweep_plan(body, _row_results(sources), where)
    missing = plan.pop("missing")
    if args.missing:
        rest_of = " (the rest" + "".join(f", {k}={v}" for k, v in where.items()) + ")"
        rest_of = rest_of if len(rest_of) <= 120 else rest_of[:118] + "…)"
        name = body.get("name", "sweep")[:200 - len(rest_of)] + rest_of  # at most 200
        rest = {"name": name, "include": missing, "report": body.get("report") or {},
                "priority": body.get("priority", 0) if args.priority is None else args.priority}
        try:
            Path(args.missing).write_text(json.dumps(rest, indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--missing {args.missing}: cannot write it: {exc}") from None
    if args.json:
        print(json.dumps(plan))
        return 0
    only = " (" + ", ".join(f"{k}={v}" for k, v in where.items()) + ")" if where else ""
    print(f"{args.file}{only}: {plan['runs']} runs; {plan['held']} in the rows under "
          f"{', '.join(sources)}, {plan['to_run']} to run")
    for g in plan["groups"]:
        label = " ".join(f"{k}={v}" for k, v in g["settings"].items()) or "(one setting)"
        seeds = ", ".join(str(s) for s in g["seeds"])
        like = "no like runs in the rows"
        if g["like_rows"]:
            each = g["training_seconds"] / (g["runs"] - g["evaluations"])
            like = (f"like runs {_duration(each)} each, "
                    f"{g['like_rows']} rows" + (" at " + " ".join(
                        f"{k}={v}" for k, v in g["scaled_from"].items()) + ", scaled"
                        if g["scaled_from"] else "")
                    + (f" and x {g['task_factor']:.2g} for the task, by other methods' runs on both"
                       if g["task_factor"] else ""))
        if g["evaluations"]:
            like = ("" if g["evaluations"] == g["runs"] else like + "; ") + \
                (f"{g['evaluations']} evaluate a model trained here, "
                 f"{_duration(g['evaluation_seconds'] / g['evaluations'])} each")
        if g["held_as"]:
            like += f"; the rows hold these settings at {' / '.join(g['held_as'])}"
        print(f"  {g['runs']:>4}  {label}  (seeds {seeds}; {like})")
    if plan["runs_without_estimate"] == plan["to_run"] > 0:
        print("no estimate: the rows have no like runs")
    elif plan["to_run"]:
        print(f"about {plan['estimate_cpu_hours']} CPU-hours by like runs"
              + (f"; {plan['runs_without_estimate']} runs have none"
                 if plan["runs_without_estimate"] else ""))
    if args.missing:
        print(f"wrote {args.missing}: {len(missing)} runs", file=sys.stderr)
    return 0


def cmd_list(args) -> int:
    if not 1 <= args.limit <= 1000:
        raise UsageError(f"--limit is 1 to 1000, got {args.limit}")
    query = f"?limit={args.limit}" + (f"&status={args.status}" if args.status else "")
    page = _call(_client(args).get, f"/sweeps{query}")
    if args.json:
        print(json.dumps(page))
        return 0
    for s in page["items"]:
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(s["created_at"]))
        print(f"{s['id']}  {s['status']:<9}  {s['runs_total']:>5} runs ({s['runs_reused']} "
              f"reused)  {when}  {s['name']}")
    if not page["items"]:
        print("no sweeps" + (f" {args.status}" if args.status else ""))
    elif page.get("next_cursor"):
        print(f"(more: --limit {min(1000, 2 * args.limit)})" if args.limit < 1000 else
              f"(more: GET /sweeps?cursor={page['next_cursor']})")
    return 0


def cmd_status(args) -> int:
    s = _call(_client(args).get, f"/sweeps/{args.id}")
    print(json.dumps(s) if args.json else _line(s))
    return 0


def cmd_cancel(args) -> int:
    if args.id.startswith("run_"):
        r = _call(_client(args).post, f"/runs/{args.id}/cancel")
        print(json.dumps(r) if args.json else f"{r['id']}: {r['status']} (sweep {r['sweep_id']})")
        return 0
    s = _call(_client(args).post, f"/sweeps/{args.id}/cancel")
    print(json.dumps(s) if args.json else _line(s))
    return 0


def cmd_retry(args) -> int:
    s = _call(_client(args).post, f"/sweeps/{args.id}/retry")
    print(json.dumps(s) if args.json else _line(s))
    return 0


def cmd_priority(args) -> int:
    s = _call(_client(args).post, f"/sweeps/{args.id}/priority", {"priority": args.priority})
    print(json.dumps(s) if args.json else _line(s) + ("" if s["priority"] else "; priority 0"))
    return 0


def cmd_bench(args) -> int:
    from service.bench import run_bench

    if args.runs < 1 or args.clients < 1 or args.seconds <= 0 or args.overhead_runs < 0 \
            or args.load_clients < 1 or args.load_requests < 0:
        raise UsageError("--runs, --clients, --seconds and --load-clients must be positive")
    if args.runs > 5_000_000:
        raise UsageError(f"--runs is at most 5000000, got {args.runs}")
    result = run_bench(args.runs, args.clients, args.seconds, args.overhead_runs,
                       args.load_clients, args.load_requests)
    print(json.dumps(result, indent=2) if args.json else _bench_text(result))
    return 0


def cmd_bench_sweep(args) -> int:
    from c3dm.vocab import TASKS
    from service.bench_sweep import SMALL, run_bench

    if not 1 <= args.runs <= 1000 or not 1 <= args.workers <= 64 or args.epochs < 1 \
            or args.demos < 1:
        raise UsageError("--runs (1 to 1000), --workers (1 to 64), --epochs and --demos must "
                         "be positive")
    if args.task not in TASKS:
        raise UsageError(f"unknown task {args.task!r}; one of {', '.join(TASKS)}")
    base = {"task": args.task} if args.quick else {**SMALL, "task": args.task,
                                                     "epochs": args.epochs,
                                                     "demos": args.demos}
    r = run_bench(args.runs, args.workers, base)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    p = r["per_run"]
    print(f"{r['runs']} runs on {r['workers']} workers: wall {r['wall_s']:.1f} s, runs' own "
          f"time {r['work_s']:.1f} s (spawn -> exit {r['span_s']:.1f} s): efficiency "
          f"{r['efficiency']:.3f} ({r['efficiency_spans']:.3f} over spans)\n"
          f"per run: work {p['work_s']:.1f} s, dispatch {p['dispatch_ms']} ms, startup "
          f"{p['startup_ms']} ms, teardown {p['teardown_ms']} ms, record {p['record_ms']} ms; "
          f"idle slot-seconds {r['idle_gaps_s']:.1f} between runs, {r['idle_tail_s']:.1f} in "
          "the tail")
    return 0


def cmd_bench_kills(args) -> int:
    import tempfile

    from service.reliability import kill_during_posts, kill_during_sweep, kill_recorded

    if args.trials < 1 or args.runs < 1 or args.epochs < 1 or args.clients < 1:
        raise UsageError("--trials, --runs, --epochs and --clients must be positive")

    def say(msg: str) -> None:
        print(f"bench kills: {msg}", file=sys.stderr, flush=True)

    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="c3dm-bench-kills-") as d:
        try:
            if args.only in (None, "sweep"):
                out["sweep"] = kill_during_sweep(Path(d), args.trials, args.runs, args.epochs,
                                                 seed=args.seed, say=say)
            if args.only in (None, "posts"):
                out["posts"] = kill_during_posts(Path(d), args.trials, args.clients,
                                                 seed=args.seed, say=say)
        finally:
            kill_recorded(Path(d) / "kill-sweep")
    ok = all(r["lost"] == 0 and r["duplicated"] == 0 and r["integrity_ok"]
             for r in out.values())
    print(json.dumps(out, indent=2) if args.json else "\n".join(
        f"{k}: {r['trials']} kills, lost {r['lost']}, duplicated {r['duplicated']}, integrity "
        f"{'ok' if r['integrity_ok'] else 'FAILED'}" for k, r in out.items()))
    return 0 if ok else 1


def _bench_text(r: dict) -> str:
    lines = []
    for name in ("get_sweep", "list_sweeps", "post_events", "post_event_batches"):
        m = r[name]
        lines.append(f"{name}: {m['requests_per_s']:.0f} req/s, p50 {m['p50_ms']:.2f} ms, "
                     f"p99 {m['p99_ms']:.2f} ms, server CPU {m['server_cpu_ms_per_request']:.2f}"
                     f" ms/request ({m['requests']} requests, {r['clients']} clients, "
                     f"{r['runs_in_db']} runs in the db, load {m['load_avg_1m']:.1f})"
                     + (f": {m['events_per_s']:.0f} events/s" if name.startswith("post") else ""))
    ld = r.get("load")
    if ld:
        lines.append(f"load: {ld['clients']} clients x {ld['requests_per_client']} requests: "
                     f"{ld['requests_per_s']:.0f} req/s, p50 {ld['p50_ms']:.2f} ms, p99 "
                     f"{ld['p99_ms']:.2f} ms, {ld['errors']} errors, {ld['server_5xx']} x 5xx")
    o = r.get("overhead")
    if o:
        lines.append(f"per run: queued -> worker start p50 {o['queued_to_start_ms']['p50']:.1f}"
                     f" ms, worker exit -> result p50 {o['exit_to_result_ms']['p50']:.1f} ms "
                     f"({o['runs']} runs)")
    return "\n".join(lines)


def _rows(client, sweep_id: str, patience: float = 0.0) -> bytes:
    data = _patient(client.get, patience, f"/sweeps/{sweep_id}/rows")
    if not isinstance(data, bytes):
        raise UsageError(f"unexpected answer from the coordinator: {str(data)[:200]}")
    return data


def _write_rows(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)  # a reader (or a commit) never sees half a file


def _say_rows(data: bytes, sweep_id: str) -> None:
    kinds = [json.loads(line).get("kind") for line in data.splitlines() if line.strip()]
    print(f"sweep {sweep_id}: {kinds.count('run')} runs, {kinds.count('episode')} episode rows"
          + ("" if kinds else " (no succeeded run yet)"), file=sys.stderr)


def cmd_results_export(args) -> int:
    if args.follow and not args.out:
        raise UsageError("--follow needs --out FILE (the file it keeps up to date)")
    if not args.every > 0:
        raise UsageError(f"--every must be > 0, got {args.every}")
    if not args.patience >= 0:
        raise UsageError(f"--patience must be >= 0, got {args.patience}")
    client = _client(args)
    if not args.out:
        data = _rows(client, args.id)
        sys.stdout.buffer.write(data)
        sys.stdout.flush()
        _say_rows(data, args.id)
        return 0
    out, written = Path(args.out), -1
    patience = args.patience if args.follow else 0.0
    while True:
        sweep = _patient(client.get, patience, f"/sweeps/{args.id}")
        succeeded = sweep["counts"]["succeeded"]
        if succeeded != written:  # one more cell finished (or the first look)
            data = _rows(client, args.id, patience)
            _write_rows(out, data)
            _say_rows(data, args.id)
            written = succeeded
        if not args.follow or sweep["status"] in ("succeeded", "failed", "cancelled"):
            return 0
        time.sleep(args.every)


def _batches(results) -> list[bytes]:
    """Whole runs (a row and its episodes) packed into bodies of at most BATCH_BYTES."""
    out, cur = [], b""
    for res in results:
        chunk = "".join(line + "\n" for line in res.lines()).encode()
        if len(chunk) > BATCH_BYTES:
            raise UsageError(f"run {res.key}'s rows are {len(chunk)} bytes, more than one "
                             "request takes: put the file in the folder of `c3dm serve "
                             "--import-dir` instead")
        if len(cur) + len(chunk) > BATCH_BYTES:
            out.append(cur)
            cur = b""
        cur += chunk
    return [*out, cur] if cur else out


def cmd_results_import(args) -> int:
    from reports.results import RowError, read_rows

    client = _client(args)
    total = {"runs": 0, "episodes": 0, "imported": 0, "unchanged": 0, "conflicts": [],
             "not_reusable": []}
    for name in args.files:
        try:
            results = read_rows(Path(name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"cannot read {name}: {exc}") from None
        except RowError as exc:  # checked here first, so the message names the file's line
            d = exc.details[0]
            line = d["path"].removeprefix("lines[").split("]")[0]
            more = f" (and {len(exc.details) - 1} more)" if len(exc.details) > 1 else ""
            raise UsageError(f"{name}:{int(line) + 1}: {d['path']}: {d['message']}{more}") \
                from None
        got = dict.fromkeys(total, 0) | {"conflicts": [], "not_reusable": []}
        for body in _batches(results):
            part = _call(client.request, "POST", "/results", None, None, body,
                         "application/x-ndjson")
            for k, v in part.items():
                got[k] = got.get(k, 0) + v if isinstance(v, int) else [*got.get(k, []), *v]
        for k, v in got.items():
            total[k] = total[k] + v
        if not args.json:
            print(f"{name}: {got['runs']} runs ({got['episodes']} episodes): {got['imported']} "
                  f"imported, {got['unchanged']} already there, {len(got['conflicts'])} "
                  "conflicting (the coordinator keeps its own)"
                  + (f", {len(got['not_reusable'])} of another code version (kept, not "
                     "reused)" if got["not_reusable"] else ""), file=sys.stderr)
    if args.json:
        print(json.dumps(total))


def cmd_bench_executors(args) -> int:
    from service.bench_executors import run_bench

    if args.runs < 1 or args.workers < 1:
        raise UsageError("--runs and --workers must be positive")
    r = run_bench(args.runs, args.workers)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    for kind in ("local", "ray"):
        for phase in ("cold", "warm"):
            m = r[kind][phase]
            print(f"{kind:5} {phase}: sweep {m['wall_s']:.2f} s for {m['runs']} runs; per run: "
                  f"overhead {m['overhead_ms']} ms (start {m['start_lag_ms']} ms, end "
                  f"{m['end_lag_ms']} ms), the run itself {m['run_wall_ms']} ms")
    print(f"Ray's overhead per run (warm): {r['ray_overhead_ms']} ms; Ray - local: "
          f"{r['ray_minus_local_overhead_ms']} ms")
    return 0
