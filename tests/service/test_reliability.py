"""The reliability suite: schemathesis against the running server, kills, a silent and a
poisoning worker, a full disk, an unusable data folder, the token kept from workers, reads
guarded, duplicates drained. Real servers on free loopback ports, real workers, real SQLite.

The long versions are benchmarks: ``c3dm bench kills`` (10 kills of each kind) and the load
check of ``c3dm bench api`` (50 clients x 1000 requests).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from svc_helpers import TINY, call, wait_for

from service.routes import ROUTES

HERE = Path(__file__).parent
TOKEN = "reliability-token-0123456789"


def _strict(data) -> None:
    """A parsed JSON answer holds no NaN or infinity (bytes: a page, nothing to check)."""
    if not isinstance(data, bytes):
        json.dumps(data, allow_nan=False)


def _server_5xx(srv) -> int:
    status, _, text = call(srv.base, "GET", "/metrics", headers=srv.headers)
    assert status == 200
    return sum(int(float(line.rsplit(" ", 1)[1])) for line in text.decode().splitlines()
               if line.startswith("c3dm_http_requests_total{") and 'status="5' in line)


@pytest.mark.slow
def test_schemathesis_finds_nothing(server, tmp_path):
    """Every phase (examples, coverage, fuzzing, stateful), every check, seeded and bounded,
    against a server that guards reads too: 0 failures, and 0 x 5xx counted by the server."""
    srv = server(workers=0, env={"C3DM_API_TOKEN": TOKEN}, args=("--auth-reads",))
    st = Path(sys.executable).parent / "st"
    cmd = [str(st), "--config-file", str(HERE / "schemathesis.toml"), "run",
           f"{srv.base}/openapi.json", "-H", f"Authorization: Bearer {TOKEN}", "--checks", "all",
           "--max-examples", "3", "--seed", "18", "--workers", "1", "--no-color",
           "--generation-database", "none", "--request-timeout", "20",
           "--phases", "examples,coverage,fuzzing,stateful",
           # POST /schedules answers 400 to a schema-valid body whose cron expression, time
           # zone or sweep file is bad (issue 17 asks for 400; JSON Schema cannot say what
           # croniter accepts), which ST202 counts as a failure: its bad inputs are covered by
           # tests/service/test_schedules.py instead
           "--exclude-path-regex", "^/schedules"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    tail = out.stdout[-6000:]
    assert out.returncode == 0, tail
    m = re.search(r"(\d+) generated, (\d+) passed", out.stdout)
    assert m and int(m.group(1)) >= 200 and m.group(1) == m.group(2), tail
    assert "Failures:" not in out.stdout and "Errors:" not in out.stdout, tail
    for phase in ("Examples", "Coverage", "Fuzzing", "Stateful"):
        assert re.search(rf"✅ +{phase}", out.stdout), (phase, tail)
    assert _server_5xx(srv) == 0


def test_kills_during_post_bursts_lose_and_duplicate_nothing(tmp_path):
    from service.reliability import kill_during_posts

    r = kill_during_posts(tmp_path, trials=2, clients=6, seed=18, say=lambda _m: None)
    assert r["acknowledged"] > 0 and r["unanswered_then_retried"] == r["retried_ok"]
    assert (r["lost"], r["duplicated"], r["half_written"], r["missing_after_retry"]) == \
        (0, 0, 0, 0), r
    assert r["integrity_ok"] and r["integrity_checks"] == 3


@pytest.mark.slow
def test_a_silent_worker_is_killed_and_retried_and_its_poison_is_cleaned(server):
    """A real worker: never sees the API token; a NaN, an infinity and a -1000 episode in its
    event stream are stored as null and never reach a page; stopped (SIGSTOP), it sends no
    heartbeat and is killed and retried as a crash; the retry resumes and succeeds."""
    srv = server(workers=1, env={"C3DM_API_TOKEN": TOKEN}, args=("--heartbeat-timeout", "5"))
    _, _, sweep = srv.post("/sweeps", {"name": "silent", "base": {**TINY, "epochs": 6}},
                           expect=201)
    run_id = srv.runs(sweep["id"])[0]["id"]

    def training():
        run = srv.get(f"/runs/{run_id}")
        live = [a for a in run["attempt_list"] if a["status"] == "running" and a["pid"]]
        prog = run["progress"] or {}
        return live[-1] if live and prog.get("stage") == "train" else None

    attempt = wait_for(training, 120, 0.1, "training")
    env = Path(f"/proc/{attempt['pid']}/environ").read_bytes().split(b"\0")
    assert not any(e.startswith(b"C3DM_API_TOKEN=") for e in env)
    assert any(e.startswith(b"C3DM_ATTEMPT=") for e in env)
    os.killpg(attempt["pid"], signal.SIGSTOP)  # hung from now on: no event, no heartbeat
    poison = (b'{"event": "progress", "stage": "train", "epoch": 2, "epochs": 6, "loss": NaN, '
              b'"t": 1e999}\n{"event": "progress", "stage": "eval", "episode": -1000, '
              b'"episodes": 4, "success_rate": Infinity}\n')
    with open(srv.data_dir / "runs" / run_id / "events.jsonl", "ab") as f:
        f.write(poison)

    def poisoned():
        items = srv.get(f"/runs/{run_id}/events?limit=1000")["items"]
        return [e for e in items if e.get("nonfinite")]

    bad = wait_for(poisoned, 30, 0.1, "the poisoned events")
    assert bad[0]["loss"] is None and bad[0]["t"] is None
    assert "events.t" not in json.dumps(bad)  # cleaned, not refused: the run goes on
    for path in ("/", f"/sweeps/{sweep['id']}", f"/sweeps/{sweep['id']}/runs",
                 f"/runs/{run_id}", f"/runs/{run_id}/events", f"/sweeps/{sweep['id']}/report"):
        status, _, data = call(srv.base, "GET", path, headers=srv.headers)
        assert status == 200, (path, data)
        _strict(data)
    assert 0 <= srv.get(f"/sweeps/{sweep['id']}")["progress"] <= 1
    done = srv.wait_sweep(sweep["id"], 180)
    assert done["status"] == "succeeded", done
    run = srv.get(f"/runs/{run_id}")
    first, last = run["attempt_list"][0], run["attempt_list"][-1]
    assert first["status"] == "crashed" and "sent nothing" in first["reason"], first
    assert last["status"] == "succeeded" and run["attempts"] == 2


def test_per_run_secret_and_guarded_reads(app_server):
    app = app_server(token=TOKEN, auth_reads=True)
    _, _, created = call(app.base, "POST", "/sweeps", {"name": "guard", "base": TINY},
                         {"Authorization": f"Bearer {TOKEN}"})
    run_id = call(app.base, "GET", f"/sweeps/{created['id']}/runs", headers={
        "Authorization": f"Bearer {TOKEN}"})[2]["items"][0]["id"]
    for route in ROUTES:  # every route but /healthz needs the token
        path = route.pattern.replace("{id}", run_id if "/runs/" in route.pattern else
                                     created["id"]).replace("{path+}", "log.txt")
        status = call(app.base, route.method, path, {} if route.method == "POST" else None)[0]
        assert (status == 401) == (route.pattern != "/healthz"), (route.name, status)
    with app.store.tx() as c:  # as an executor starts an attempt: its own secret
        c.execute("UPDATE runs SET status = 'running' WHERE id = ?", (run_id,))
        c.execute("INSERT INTO attempts (run_id, number, token, status, spawned_at) VALUES "
                  "(?, 1, 'attempt-secret-1', 'running', 0)", (run_id,))
    ev = {"events": [{"event": "heartbeat"}]}
    assert call(app.base, "POST", f"/runs/{run_id}/events", ev,
                {"Authorization": "Bearer attempt-secret-1"})[0] == 202
    assert call(app.base, "POST", f"/runs/{run_id}/events", ev,
                {"Authorization": "Bearer attempt-secret-2"})[0] == 401
    # the secret opens nothing else
    assert call(app.base, "GET", f"/runs/{run_id}/log",
                headers={"Authorization": "Bearer attempt-secret-1"})[0] == 401
    doc = call(app.base, "GET", "/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"})[2]
    secured = {(m.upper(), p) for p, ops in doc["paths"].items() for m, op in ops.items()
               if op.get("security")}
    assert ("GET", "/healthz") not in secured and ("GET", "/runs/{id}/log") in secured


def test_openapi_security_follows_the_configuration():
    from service.app import Config
    from service.openapi import document

    assert not Config(token=None).guard_reads
    assert not Config(token="t", host="127.0.0.1").guard_reads
    assert Config(token="t", host="0.0.0.0").guard_reads  # beyond loopback: on by default
    assert not Config(token="t", host="0.0.0.0", auth_reads=False).guard_reads
    writes_methods = {"POST", "PATCH", "DELETE"}
    for writes, reads, want in ((False, False, set()), (True, False, writes_methods),
                                (True, True, {"GET", *writes_methods})):
        doc = document(writes, reads)
        methods = {m.upper() for ops in doc["paths"].values() for m, op in ops.items()
                   if op.get("security")}
        assert methods == want
        assert ("securitySchemes" in doc["components"]) == writes


def test_an_unusable_data_folder_is_one_line_and_exit_2(tmp_path):
    afile = tmp_path / "a-file"
    afile.write_text("x")
    (tmp_path / "db-dir" / "coordinator.db").mkdir(parents=True)
    bad_db = tmp_path / "bad-db"
    bad_db.mkdir()
    (bad_db / "coordinator.db").write_bytes(b"this is not a database" * 100)
    cases = [(afile, "is not a folder"), (afile / "sub", "Not a directory"),
             (tmp_path / "db-dir", "coordinator.db"), (bad_db, "not a database")]
    env = {k: v for k, v in os.environ.items() if k != "C3DM_API_TOKEN"}
    for folder, problem in cases:
        out = subprocess.run([sys.executable, "-m", "c3dm_cli", "serve", "--port", "0",
                              "--data-dir", str(folder), "--workers", "0"], capture_output=True,
                             text=True, env=env, timeout=60)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1, out.stderr
        assert str(folder) in lines[0] and problem in lines[0], lines


def _can_mount() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs "
                            "/mnt && umount /mnt"], capture_output=True, timeout=30)
    return probe.returncode == 0


def _on_tmpfs(folder: Path, size: str, fill: bool = False) -> tuple[str, ...]:
    """A command prefix: a private mount namespace with ``folder`` on a tmpfs of ``size``
    (filled up at once with ``fill``), then the command."""
    script = f"mount -t tmpfs -o size={size} tmpfs {folder}"
    if fill:
        script += f" && (dd if=/dev/zero of={folder}/filler bs=64k 2>/dev/null; true)"
    return ("unshare", "-m", "sh", "-c", script + ' && exec "$0" "$@"')


NEEDS_MOUNT = pytest.mark.skipif(not _can_mount(),
                                 reason="needs root and mount namespaces (a small tmpfs)")


@NEEDS_MOUNT
def test_a_full_disk_answers_507_and_the_server_stays_up(server, tmp_path):
    """The data folder on a 2 MiB tmpfs: posts fill it; then 507 in the error shape, and
    reads still answer."""
    data = tmp_path / "small"
    data.mkdir()
    srv = server(workers=0, data_dir=data, prefix=_on_tmpfs(data, "2m"),
                 args=("--log-level", "ERROR"))
    big = {"name": "fill", "base": TINY, "grid": {"demos": list(range(1, 900))}}
    statuses = []
    for i in range(12):
        status, _, body = srv.post("/sweeps", {**big, "seeds": [i]})
        statuses.append(status)
        if status != 201:
            break
    assert statuses[0] == 201 and statuses[-1] == 507, statuses
    assert set(body["error"]) == {"code", "message", "details"}
    assert body["error"]["code"] == "insufficient_storage"
    assert srv.get("/healthz")["status"] == "ok"
    assert len(srv.get("/sweeps?limit=100")["items"]) == len(statuses) - 1


@NEEDS_MOUNT
def test_a_run_on_a_full_disk_fails_with_its_cause_after_a_retry(server, tmp_path):
    """Run folders on a full tmpfs (the database elsewhere): the worker cannot write; the run
    is retried (an infrastructure fault), then fails with code no_space, the cause named."""
    data = tmp_path / "data"
    (data / "runs").mkdir(parents=True)
    srv = server(workers=1, data_dir=data, prefix=_on_tmpfs(data / "runs", "1m", fill=True),
                 args=("--log-level", "ERROR"))
    _, _, sweep = srv.post("/sweeps", {"name": "no-space", "base": TINY}, expect=201)
    done = srv.wait_sweep(sweep["id"], 120)
    assert done["status"] == "failed"
    run = srv.runs(sweep["id"])[0]
    assert run["error"]["code"] == "no_space", run["error"]
    assert "disk is full" in run["error"]["message"]
    full = srv.get(f"/runs/{run['id']}")
    assert [a["status"] for a in full["attempt_list"]] == ["crashed", "crashed"]


def test_thousands_of_queued_duplicates_drain_at_once(app_server):
    """5 000 queued runs of one key whose result exists are linked in one pass; the reuse
    lookup is one index probe however many copies of the key exist."""
    app = app_server(workers=1, dispatch=False)
    _, _, created = call(app.base, "POST", "/sweeps", {"name": "dupes", "base": TINY,
                                                      "seeds": [5]})
    run = call(app.base, "GET", f"/sweeps/{created['id']}/runs")[2]["items"][0]
    now = time.time()
    with app.store.tx() as c:
        c.execute("UPDATE runs SET status = 'succeeded', finished_at = ?, metrics = '{}' WHERE "
                  "id = ?", (now, run["id"]))
        rows = [(f"run_d{i:05d}", created["id"], run["key"], json.dumps(run["spec"]), "queued",
                 f"runs/run_d{i:05d}", 2, 60.0, now, now) for i in range(5000)]
        c.executemany("INSERT INTO runs (id, sweep_id, key, spec, status, dir, max_attempts, "
                      "time_limit_s, created_at, queued_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, "
                      "?)", rows)
        plan = " ".join(str(r[-1]) for r in c.execute(
            "EXPLAIN QUERY PLAN SELECT id FROM runs INDEXED BY runs_reuse WHERE key = ? AND "
            "status = 'succeeded' AND reused_from IS NULL ORDER BY finished_at LIMIT 1",
            (run["key"],)))
    assert "runs_reuse" in plan and "TEMP B-TREE" not in plan, plan
    t0 = time.perf_counter()
    with app.dispatcher._lock:
        app.dispatcher._fill()
    assert time.perf_counter() - t0 < 5
    counts = call(app.base, "GET", f"/sweeps/{created['id']}")[2]["counts"]
    assert counts["succeeded"] == 5001 and counts["queued"] == 0, counts
    db = sqlite3.connect(app.data_dir / "coordinator.db")
    linked = db.execute("SELECT count(*) FROM runs WHERE reused_from = ?", (run["id"],))
    assert linked.fetchone()[0] == 5000
    db.close()


def test_runs_whose_stored_specs_no_longer_resolve_start_and_fail_with_the_reason(app_server):
    """Two queued runs whose stored specs name a method this code does not have (renamed
    since they were queued) have no model key: one dispatcher pass starts both, and each
    fails with its worker's reason."""
    app = app_server(workers=2, dispatch=False)
    _, _, created = call(app.base, "POST", "/sweeps", {"name": "stale", "base": TINY,
                                                      "seeds": [0, 1]})
    runs = call(app.base, "GET", f"/sweeps/{created['id']}/runs")[2]["items"]
    with app.store.tx() as c:
        for r in runs:
            c.execute("UPDATE runs SET spec = ? WHERE id = ?",
                      (json.dumps({**r["spec"], "method": "renamed-method"}), r["id"]))
    with app.dispatcher._lock:
        assert app.dispatcher._fill() == 2

    def finished():
        with app.dispatcher._lock:
            app.dispatcher._reap()
        return not app.dispatcher.handles

    wait_for(finished, 120, what="both workers to exit")
    for r in runs:
        run = call(app.base, "GET", f"/runs/{r['id']}")[2]
        assert run["status"] == "failed", run["status"]  # not retried: it cannot succeed
        assert run["error"]["code"] == "invalid_spec", run["error"]
        assert "method: unknown method" in run["error"]["message"], run["error"]
