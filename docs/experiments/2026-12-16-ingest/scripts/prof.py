"""Profile one-event-per-request ingestion in-process: the server's handler thread under
cProfile (Python 3.11: per thread), a client in a subprocess on one keep-alive connection.

usage: PYTHONPATH=<tree> python prof.py N [--noprof | --stages] [--sql] [--top K]
Prints the handler thread's CPU per request (time.thread_time) and the profile.
"""
import cProfile
import io
import json
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

N = int(sys.argv[1]) if len(sys.argv) > 1 else 5000
PROF = "--noprof" not in sys.argv
TOP = int(sys.argv[sys.argv.index("--top") + 1]) if "--top" in sys.argv else 45

from service import app as appmod  # noqa: E402
from service.app import App, Config  # noqa: E402

CLIENT = r"""
import json, socket, sys, time, random
host, port, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
runs = json.loads(sys.argv[4])
rng = random.Random(0)
s = socket.create_connection((host, port))
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
f = s.makefile("rb")
for i in range(n):
    ev = {"events": [{"event": "progress", "stage": "train", "epoch": rng.randint(1, 9),
                      "epochs": 10, "loss": rng.random(), "t": time.time()}]}
    body = json.dumps(ev).encode()
    head = (f"POST /runs/{rng.choice(runs)}/events HTTP/1.1\r\nHost: {host}:{port}\r\n"
            f"Accept-Encoding: identity\r\nContent-Length: {len(body)}\r\n"
            "Content-Type: application/json\r\n\r\n").encode()
    s.sendall(head + body)
    status = f.readline()
    length = 0
    while True:
        line = f.readline()
        if line in (b"\r\n", b""):
            break
        if line.lower().startswith(b"content-length:"):
            length = int(line.split(b":")[1])
    f.read(length)
    assert b" 202 " in status, status
s.close()
"""

stats = {"cpu": 0.0, "n": 0}
prof = cProfile.Profile(time.thread_time)
orig_handle = appmod.Handler.handle


def handle(self):
    c0 = time.thread_time()
    if PROF:
        prof.enable()
    try:
        orig_handle(self)
    finally:
        if PROF:
            prof.disable()
        stats["cpu"] += time.thread_time() - c0


appmod.Handler.handle = handle

STAGES = {}
if "--stages" in sys.argv:
    PROF = False
    import service.api as apimod
    import service.dispatch as dispmod
    import service.events as evmod
    import service.store as storemod

    def timed(owner, name, label):
        fn = getattr(owner, name)

        def wrapper(*a, **kw):
            t0 = time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                STAGES[label] = STAGES.get(label, 0.0) + time.thread_time() - t0
        setattr(owner, name, wrapper)

    timed(appmod.Handler, "parse_request", "parse_request (request line + headers)")
    timed(appmod, "find", "route find")
    timed(appmod.App, "check_token", "auth (no token set)")
    timed(appmod.Handler, "_read_body", "read body")
    timed(appmod.Request, "json", "JSON decode + checks")
    timed(evmod, "check_batch", "event validation")
    timed(dispmod, "ingest", "ingest (SQL insert/update + dumps)")
    timed(storemod.Store, "tx", "tx enter (BEGIN)")
    timed(apimod, "post_events", "post_events total")
    timed(appmod.Handler, "_send", "response (build + sendall)")
    timed(appmod.Handler, "_serve", "_serve total")
    timed(appmod.Handler, "handle_one_request", "handle_one_request total")
    from service import routes as routesmod
    for r in routesmod.ROUTES:
        if r.handler.__name__ == "post_events":
            object.__setattr__(r, "handler", apimod.post_events)

SQL = [  # main's statements of one POST /runs/{id}/events, in order (the writer's inside a tx)
    ("reader SELECT 1", False, "SELECT 1 FROM runs WHERE id = ?", "id"),
    ("BEGIN IMMEDIATE", True, "BEGIN IMMEDIATE", None),
    ("SELECT status", True, "SELECT status FROM runs WHERE id = ?", "id"),
    ("SELECT max(attempt)", True, "SELECT max(id) FROM attempts WHERE run_id = ?", "id"),
    ("SELECT progress", True, "SELECT progress FROM runs WHERE id = ?", "id"),
    ("INSERT event", True, "INSERT INTO events (run_id, attempt, t, kind, data) VALUES "
     "(?, NULL, ?, 'progress', ?)", "event"),
    ("UPDATE progress", True, "UPDATE runs SET progress = ? WHERE id = ? AND status = "
     "'running'", "progress"),
    ("COMMIT", True, "COMMIT", None),
]


def sql_timings(store, running: list[str], n: int = 3000) -> None:
    """Each statement's thread CPU, alone (the store's writer and this thread's reader)."""
    data = json.dumps({"epoch": 3, "epochs": 10, "event": "progress", "loss": 0.5,
                       "stage": "train", "t": time.time()})
    reader, totals = store.read(), dict.fromkeys([row[0] for row in SQL], 0.0)
    for i in range(n):
        rid = running[i % len(running)]
        args = {"id": (rid,), "event": (rid, time.time(), data), None: (),
                "progress": ('{"fraction":0.1,"stage":"train"}', rid)}
        with store._lock:
            for label, writer, sql, kind in SQL:
                conn = store._writer if writer else reader
                t0 = time.thread_time()
                conn.execute(sql, args[kind]).fetchone()
                totals[label] += time.thread_time() - t0
    for label, total in totals.items():
        print(f"  sql {label:40s} {1e6 * total / n:7.1f} us")



with tempfile.TemporaryDirectory() as d:
    app = App(Config(port=0, data_dir=Path(d), workers=0, schedules=False))
    host, port = app.start(dispatch=False)
    import http.client

    c = http.client.HTTPConnection(host, port)
    tiny = {"task": "synthetic", "epochs": 3, "demos": 4, "batch_size": 8, "eval_episodes": 1,
            "image_size": 32, "encoder_width": 8, "policy": {"preset": None}}
    c.request("POST", "/sweeps", json.dumps({"name": "p", "base": tiny,
                                             "seeds": list(range(100))}).encode(),
              {"Content-Type": "application/json"})
    sweep = json.loads(c.getresponse().read())
    c.close()
    with app.store.tx() as t:
        t.execute("UPDATE runs SET status = 'running', started_at = ? WHERE sweep_id = ? AND "
                  "seq IN (SELECT seq FROM runs ORDER BY seq LIMIT 10)", (time.time(),
                                                                           sweep["id"]))
        running = [r[0] for r in t.execute("SELECT id FROM runs WHERE status = 'running'")]
    stats["cpu"] = 0.0
    prof = cProfile.Profile(time.thread_time)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", CLIENT, host, str(port), str(N),
                    json.dumps(running)], check=True)
    wall = time.perf_counter() - t0
    time.sleep(0.2)
    if "--sql" in sys.argv:
        sql_timings(app.store, running)
    app.close()
    print(f"{N} requests in {wall:.2f} s ({N / wall:.0f}/s, one connection); handler thread "
          f"CPU {1000 * stats['cpu'] / N:.3f} ms a request (profiling {'on' if PROF else 'off'})")
    for k, v in STAGES.items():
        print(f"  {k:45s} {1e6 * v / N:7.1f} us")
    if PROF:
        out = io.StringIO()
        ps = pstats.Stats(prof, stream=out)
        ps.sort_stats("tottime").print_stats(TOP)
        ps.sort_stats("cumulative").print_stats(TOP)
        print(out.getvalue())
