"""The API against a real server on a free loopback port (no workers: nothing runs here)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest
from svc_helpers import TINY, call

from service.routes import ROUTES

GOOD = {"name": "ok", "base": TINY, "grid": {"demos": [4, 5]}, "seeds": [0, 1]}
J = {"Content-Type": "application/json"}


def _with(**kw):
    return {**GOOD, **kw}


# (name, method, path, body (dict -> JSON, bytes -> raw), headers, status, error path)
BAD = [
    ("unknown route", "GET", "/nope", None, {}, 404, "(url)"),
    ("unknown nested route", "GET", "/sweeps/x/nope", None, {}, 404, "(url)"),
    ("trailing slash", "GET", "/sweeps/", None, {}, 404, "(url)"),
    ("unknown sweep", "GET", "/sweeps/sw_000000000000", None, {}, 404, "id"),
    ("bad sweep id chars", "GET", "/sweeps/a%20b", None, {}, 404, "id"),
    ("unknown run", "GET", "/runs/run_000000000000", None, {}, 404, "id"),
    ("unknown run log", "GET", "/runs/run_0/log", None, {}, 404, "id"),
    ("cancel unknown sweep", "POST", "/sweeps/sw_0/cancel", {}, {}, 404, "id"),
    ("retry unknown sweep", "POST", "/sweeps/sw_0/retry", {}, {}, 404, "id"),
    ("priority of unknown sweep", "POST", "/sweeps/sw_0/priority", {"priority": 1}, {}, 404,
     "id"),
    ("priority out of range", "POST", "/sweeps", _with(priority=101), {}, 422, "priority"),
    ("priority not an int", "POST", "/sweeps", _with(priority=1.5), {}, 422, "priority"),
    ("wrong method DELETE", "DELETE", "/sweeps", None, {}, 405, "(method)"),
    ("wrong method PUT", "PUT", "/sweeps/sw_0", b"{}", J, 405, "(method)"),
    ("GET on cancel", "GET", "/sweeps/sw_0/cancel", None, {}, 405, "(method)"),
    ("POST on healthz", "POST", "/healthz", {}, {}, 405, "(method)"),
    ("unknown method", "BREW", "/sweeps", None, {}, 405, "(method)"),
    ("empty body", "POST", "/sweeps", b"", J, 400, "(body)"),
    ("malformed JSON", "POST", "/sweeps", b"{\"name\": ", J, 400, "(body)"),
    ("NaN in JSON", "POST", "/sweeps", b"{\"name\": NaN}", J, 400, "(body)"),
    ("not UTF-8", "POST", "/sweeps", b"{\"name\": \"\xff\"}", J, 400, "(body)"),
    ("wrong content type", "POST", "/sweeps", json.dumps(GOOD).encode(),
     {"Content-Type": "text/plain"}, 415, "headers.Content-Type"),
    ("body not an object", "POST", "/sweeps", [1, 2], {}, 422, "(body)"),
    ("missing name", "POST", "/sweeps", {"base": TINY}, {}, 422, "name"),
    ("empty name", "POST", "/sweeps", _with(name=""), {}, 422, "name"),
    ("name not a string", "POST", "/sweeps", _with(name=3), {}, 422, "name"),
    ("unknown top field", "POST", "/sweeps", _with(grdi={}), {}, 422, "grdi"),
    ("unknown base field", "POST", "/sweeps", _with(base={"epoch": 3}), {}, 422, "base.epoch"),
    ("bad base method", "POST", "/sweeps", _with(base={"method": "gan"}), {}, 422,
     "base.method"),
    ("string number in base", "POST", "/sweeps", _with(base={"epochs": "30"}), {}, 422,
     "base.epochs"),
    ("impossible grid value", "POST", "/sweeps", _with(grid={"demos": [4, -1]}), {}, 422,
     "grid.demos[1]"),
    ("wrong grid value type", "POST", "/sweeps", _with(grid={"epochs": [5, "x"]}), {}, 422,
     "grid.epochs[1]"),
    ("unknown grid axis", "POST", "/sweeps", _with(grid={"colour": [1]}), {}, 422,
     "grid.colour"),
    ("empty grid axis", "POST", "/sweeps", _with(grid={"demos": []}), {}, 422, "grid.demos"),
    ("grid axis not a list", "POST", "/sweeps", _with(grid={"demos": 4}), {}, 422,
     "grid.demos"),
    ("image size not a multiple of 16", "POST", "/sweeps", _with(grid={"image_size": [40]}),
     {}, 422, "grid.image_size[0]"),
    ("seed out of range", "POST", "/sweeps", _with(seeds=[0, -3]), {}, 422, "seeds[1]"),
    ("seed not an int", "POST", "/sweeps", _with(seeds=[0, 1.5]), {}, 422, "seeds[1]"),
    ("empty seeds", "POST", "/sweeps", _with(seeds=[]), {}, 422, "seeds"),
    ("seed twice", "POST", "/sweeps", _with(grid={"seed": [1]}), {}, 422, "grid.seed"),
    ("bad include", "POST", "/sweeps", _with(include=[{"epochs": 0}]), {}, 422,
     "include[0].epochs"),
    ("include not objects", "POST", "/sweeps", _with(include=[3]), {}, 422, "include[0]"),
    ("bad report axis", "POST", "/sweeps", _with(report={"rows": ["colour"]}), {}, 422,
     "report.rows[0]"),
    ("unknown report field", "POST", "/sweeps", _with(report={"cols": []}), {}, 422,
     "report.cols"),
    ("force not a bool", "POST", "/sweeps", _with(force="yes"), {}, 422, "force"),
    ("max_attempts zero", "POST", "/sweeps", _with(max_attempts=0), {}, 422, "max_attempts"),
    ("negative time limit", "POST", "/sweeps", _with(time_limit_s=-1), {}, 422,
     "time_limit_s"),
    ("too many runs", "POST", "/sweeps", _with(grid={"demos": list(range(1, 201)),
                                                   "epochs": list(range(1, 201))}), {}, 422,
     "grid"),
    ("oversized body", "POST", "/sweeps", b"{" + b" " * (1 << 20) + b"}", J, 413, "(body)"),
    ("bad Content-Length", "POST", "/sweeps", None, {"Content-Length": "abc"}, 400,
     "headers.Content-Length"),
    ("bad status filter", "GET", "/sweeps?status=done", None, {}, 400, "query.status"),
    ("bad limit", "GET", "/sweeps?limit=0", None, {}, 400, "query.limit"),
    ("limit not a number", "GET", "/sweeps?limit=ten", None, {}, 400, "query.limit"),
    ("bad cursor", "GET", "/sweeps?cursor=zz", None, {}, 400, "query.cursor"),
    ("unknown query parameter", "GET", "/sweeps?colour=red", None, {}, 400, "query.colour"),
    ("query on a route without any", "GET", "/healthz?x=1", None, {}, 400, "query.x"),
    ("bad Idempotency-Key", "POST", "/sweeps", GOOD, {"Idempotency-Key": "a\tb"}, 400,
     "headers.Idempotency-Key"),
    ("events to unknown run", "POST", "/runs/run_0/events", {"events": [{"event": "x"}]}, {},
     404, "id"),
]


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    from service.app import App, Config

    app = App(Config(port=0, data_dir=tmp_path_factory.mktemp("api"), workers=0))
    host, port = app.start()
    app.base = f"http://{host}:{port}"
    yield app
    app.close()


def test_bad_requests_table_is_large_enough():
    assert len(BAD) >= 30


@pytest.mark.parametrize("name,method,path,body,headers,status,err_path", BAD,
                         ids=[b[0] for b in BAD])
def test_bad_request(api, name, method, path, body, headers, status, err_path):
    before = call(api.base, "GET", "/sweeps?limit=1000")[2]["items"]
    raw = body if isinstance(body, bytes) else None
    got, _, data = call(api.base, method, path, None if raw is not None else body, headers,
                        raw=raw)
    assert got == status, data
    assert set(data) == {"error"}
    err = data["error"]
    assert set(err) == {"code", "message", "details"}
    assert isinstance(err["code"], str) and err["message"]
    assert all(set(d) == {"path", "message"} for d in err["details"])
    assert err_path in [d["path"] for d in err["details"]], err
    assert "Traceback" not in json.dumps(data)
    after = call(api.base, "GET", "/sweeps?limit=1000")[2]["items"]
    assert after == before  # never a half-created sweep


def test_malformed_request_line_answers_json(api):
    host, port = api.base.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as s:
        s.sendall(b"GARBAGE\r\n\r\n")
        reply = s.recv(65536).decode()
    head, _, body = reply.partition("\r\n\r\n")
    assert head.startswith("HTTP/1.1 400")
    assert json.loads(body)["error"]["code"] == "bad_request"


def test_keepalive_survives_an_error(api):
    import http.client

    host, port = api.base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=10)
    for _ in range(3):
        conn.request("GET", "/nope")
        resp = conn.getresponse()
        assert resp.status == 404 and json.loads(resp.read())["error"]["code"] == "not_found"
        conn.request("GET", "/healthz")
        resp = conn.getresponse()
        assert resp.status == 200 and json.loads(resp.read())["status"] == "ok"
    conn.close()


def test_create_get_list_and_paginate(api):
    status, headers, created = call(api.base, "POST", "/sweeps", GOOD)
    assert status == 201
    assert headers["Location"] == f"/sweeps/{created['id']}"
    assert (created["runs_total"], created["runs_new"], created["runs_reused"]) == (4, 4, 0)
    assert created["status"] == "queued"
    s = call(api.base, "GET", headers["Location"])[2]
    assert s["counts"]["queued"] == 4 and s["progress"] == 0.0 and s["eta_s"] is None
    runs = call(api.base, "GET", f"/sweeps/{created['id']}/runs?limit=3")[2]
    assert len(runs["items"]) == 3 and runs["next_cursor"]
    rest = call(api.base, "GET", f"/sweeps/{created['id']}/runs?limit=3&cursor="
                                 f"{runs['next_cursor']}")[2]
    assert len(rest["items"]) == 1 and rest["next_cursor"] is None
    ids = {r["id"] for r in runs["items"] + rest["items"]}
    assert len(ids) == 4
    run = call(api.base, "GET", f"/runs/{rest['items'][0]['id']}")[2]
    assert run["status"] == "queued" and run["spec"]["task"] == "synthetic"
    assert call(api.base, "GET", "/sweeps?status=queued")[2]["items"][0]["id"] == created["id"]
    assert created["id"] not in [x["id"] for x in
                                 call(api.base, "GET", "/sweeps?status=failed")[2]["items"]]
    # cancel a queued sweep: everything cancelled at once; retry re-queues it
    s = call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})[2]
    assert s["status"] == "cancelled" and s["counts"]["cancelled"] == 4
    s = call(api.base, "POST", f"/sweeps/{created['id']}/retry", {})[2]
    assert s["status"] == "queued" and s["counts"]["queued"] == 4
    call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})


@pytest.mark.parametrize("body", [{}, {"priority": 101}, {"priority": "5"}, {"priority": True},
                                  {"priority": 1.0}, {"priority": 1, "x": 2}, [1], None])
def test_priority_refuses_anything_but_an_integer_in_range(api, body):
    sweep = call(api.base, "POST", "/sweeps", _with(name="prio-bad"))[2]
    raw = b"" if body is None else json.dumps(body).encode()
    status, _, err = call(api.base, "POST", f"/sweeps/{sweep['id']}/priority", None, J, raw=raw)
    assert status in (400, 422) and err["error"]["details"][0]["path"] in ("priority", "(body)")
    assert call(api.base, "GET", f"/sweeps/{sweep['id']}")[2]["priority"] == 0  # unchanged
    call(api.base, "POST", f"/sweeps/{sweep['id']}/cancel", {})


def test_priority_is_posted_changed_and_kept_by_its_runs(api):
    sweep = call(api.base, "POST", "/sweeps", _with(name="prio", priority=-3))[2]
    assert call(api.base, "GET", f"/sweeps/{sweep['id']}")[2]["priority"] == -3
    status, _, s = call(api.base, "POST", f"/sweeps/{sweep['id']}/priority", {"priority": 7})
    assert status == 200 and s["priority"] == 7 and s["counts"]["queued"] == 4
    rows = api.store.all("SELECT priority FROM runs WHERE sweep_id = ?", (sweep["id"],))
    assert [r["priority"] for r in rows] == [7] * 4
    call(api.base, "POST", f"/sweeps/{sweep['id']}/cancel", {})
    call(api.base, "POST", f"/sweeps/{sweep['id']}/retry", {})  # re-queued, still first
    rows = api.store.all("SELECT priority, status FROM runs WHERE sweep_id = ?", (sweep["id"],))
    assert {(r["priority"], r["status"]) for r in rows} == {(7, "queued")}
    call(api.base, "POST", f"/sweeps/{sweep['id']}/cancel", {})


def test_idempotent_post(api):
    key = {"Idempotency-Key": "submit-42"}
    a = call(api.base, "POST", "/sweeps", _with(name="idem"), key)
    b = call(api.base, "POST", "/sweeps", _with(name="idem"), key)
    assert a[0] == b[0] == 201
    assert a[2]["id"] == b[2]["id"] and b[1].get("Idempotent-Replayed") == "true"
    names = [s["name"] for s in call(api.base, "GET", "/sweeps?limit=1000")[2]["items"]]
    assert names.count("idem") == 1
    c = call(api.base, "POST", "/sweeps", _with(name="other"), key)
    assert c[0] == 409 and c[2]["error"]["details"][0]["path"] == "headers.Idempotency-Key"
    call(api.base, "POST", f"/sweeps/{a[2]['id']}/cancel", {})


def test_collapse_and_dedupe_in_one_sweep(api):
    body = {"name": "collapse", "base": TINY,
            "grid": {"method": ["c3dm", "conv-mlp"], "drift": [True, False]},
            "include": [{"method": "conv-mlp"}], "seeds": [0]}
    status, _, created = call(api.base, "POST", "/sweeps", body)
    assert status == 201 and created["runs_total"] == 3  # conv-mlp x drift collapses
    call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})


def test_events_route_for_remote_executors(api):
    _, _, created = call(api.base, "POST", "/sweeps", _with(name="events", seeds=[7]))
    run_id = call(api.base, "GET", f"/sweeps/{created['id']}/runs")[2]["items"][0]["id"]
    ev = {"events": [{"event": "progress", "stage": "train", "epoch": 1, "epochs": 4}]}
    status, _, data = call(api.base, "POST", f"/runs/{run_id}/events", ev)
    assert status == 409 and data["error"]["code"] == "run_not_running"
    with api.store.tx() as c:  # as an executor would have started it
        c.execute("UPDATE runs SET status = 'running' WHERE id = ?", (run_id,))
    assert call(api.base, "POST", f"/runs/{run_id}/events", ev)[0] == 202
    bad = call(api.base, "POST", f"/runs/{run_id}/events", {"events": [{"stage": 1}]})
    assert bad[0] == 422 and bad[2]["error"]["details"][0]["path"] == "events[0].event"
    run = call(api.base, "GET", f"/runs/{run_id}")[2]
    assert run["progress"]["epoch"] == 1 and 0 < run["progress"]["fraction"] < 1
    items = call(api.base, "GET", f"/runs/{run_id}/events")[2]["items"]
    assert [e["event"] for e in items] == ["progress"]
    call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})


def test_sweep_summary_follows_every_commit(api):
    """GET /sweeps/{id} keeps its derived summary per reader until any connection commits:
    an event posted, or another process's write, shows on the next read of the same
    keep-alive connection (the same reader); the running pace still moves with the clock."""
    import http.client
    import sqlite3
    import time

    from service.store import refresh_sweep

    _, _, created = call(api.base, "POST", "/sweeps", _with(name="cache", seeds=[11, 12]))
    run_id = call(api.base, "GET", f"/sweeps/{created['id']}/runs")[2]["items"][0]["id"]
    host, port = api.base.removeprefix("http://").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=30)

    def get() -> dict:
        conn.request("GET", f"/sweeps/{created['id']}")
        return json.loads(conn.getresponse().read())

    first = get()
    assert get() == first and first["progress"] == 0.0
    with api.store.tx() as c:  # as the dispatcher starts it, 10 s ago
        c.execute("UPDATE runs SET status = 'running', started_at = ? WHERE id = ?",
                  (time.time() - 10, run_id))
        refresh_sweep(c, created["id"])
    ev = {"events": [{"event": "progress", "stage": "train", "epoch": 2, "epochs": 4}]}
    assert call(api.base, "POST", f"/runs/{run_id}/events", ev)[0] == 202
    n = created["runs_total"]
    s = get()  # fraction 0.15 + 0.7 * 2 / 4 = 0.5 of one run
    assert s["counts"]["running"] == 1 and s["progress"] == round(0.5 / n, 4)
    # pace: 10 s for half the run, so about 20 s a run, n - 0.5 runs left on one lane
    assert 0.9 * 20 * (n - 0.5) < s["eta_s"] < 1.3 * 20 * (n - 0.5)
    time.sleep(1.1)  # nothing committed: the cached pace grows with the clock (2 s a second)
    assert get()["eta_s"] >= s["eta_s"] + 2.5
    db = sqlite3.connect(api.data_dir / "coordinator.db", timeout=30)
    with db:  # another process's write
        db.execute("UPDATE runs SET progress = ? WHERE id = ?", ('{"fraction": 1.0}', run_id))
    db.close()
    assert get()["progress"] == round(1 / n, 4)
    conn.close()
    call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})


def test_token(app_server):
    app = app_server(token="s3cret-token")
    assert call(app.base, "POST", "/sweeps", GOOD)[0] == 401
    status, headers, data = call(app.base, "POST", "/sweeps", GOOD,
                                 {"Authorization": "Bearer wrong"})
    assert status == 401 and data["error"]["details"][0]["path"] == "headers.Authorization"
    assert headers["WWW-Authenticate"].startswith("Bearer")
    assert call(app.base, "POST", "/sweeps", GOOD, {"Authorization": "Basic s3cret-token"})[0] \
        == 401
    status, _, created = call(app.base, "POST", "/sweeps", GOOD,
                              {"Authorization": "Bearer s3cret-token"})
    assert status == 201
    for route in ROUTES:  # every state-changing route is guarded; reads are not
        path = route.pattern.replace("{id}", created["id"]).replace("{path+}", "log.txt")
        status = call(app.base, route.method, path, {} if route.method == "POST" else None)[0]
        assert (status == 401) == (route.method in ("POST", "PATCH", "DELETE")), \
            (route.name, status)
        assert (status == 401) == bool(route.auth), (route.name, status)
    assert call(app.base, "POST", f"/sweeps/{created['id']}/cancel", {},
                {"Authorization": "Bearer s3cret-token"})[0] == 200


def test_openapi_lists_every_route(api):
    doc = call(api.base, "GET", "/openapi.json")[2]
    assert doc["openapi"].startswith("3.1")
    for route in ROUTES:
        path = route.pattern.replace("{path+}", "{path}")
        assert route.method.lower() in doc["paths"][path], route.name
    documented = {(m.upper(), p) for p, ops in doc["paths"].items() for m in ops}
    assert documented == {(r.method, r.pattern.replace("{path+}", "{path}")) for r in ROUTES}
    refs = json.dumps(doc).count("#/components/schemas/")
    assert refs and "SweepSpec" in doc["components"]["schemas"]
    for ops in doc["paths"].values():
        for op in ops.values():
            for body in op["responses"].values():
                for media in body["content"].values():
                    ref = media["schema"].get("$ref")
                    if ref:
                        assert ref.split("/")[-1] in doc["components"]["schemas"]


def test_metrics_and_health(api):
    call(api.base, "GET", "/healthz")
    status, headers, text = call(api.base, "GET", "/metrics")
    assert status == 200 and headers["Content-Type"].startswith("text/plain")
    text = text.decode()
    for name in ("c3dm_runs{status=\"queued\"}", "c3dm_queue_depth", "c3dm_workers_busy",
                 "c3dm_worker_utilisation", "c3dm_http_requests_total{",
                 "c3dm_http_request_duration_seconds_bucket{"):
        assert name in text, name
    for line in text.splitlines():  # every sample line is `name{labels} number`
        if not line.startswith("#"):
            float(line.rsplit(" ", 1)[1])
    from service.store import MIGRATIONS

    health = call(api.base, "GET", "/healthz")[2]

    assert health == {"status": "ok", "schema_version": len(MIGRATIONS), "workers": 0,
                      "busy": 0}


def test_migrations_recorded_and_idempotent(tmp_path):
    from service.store import MIGRATIONS, Store

    store = Store(tmp_path / "c.db")
    rows = store.all("SELECT version, name FROM schema_migrations")
    assert [r["version"] for r in rows] == list(range(1, len(MIGRATIONS) + 1))
    assert store.migrate() == []
    tables = {r["name"] for r in store.all("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"sweeps", "runs", "attempts", "events", "schedules", "results"} <= tables
    assert store.one("PRAGMA journal_mode")["journal_mode"] == "wal"
    store.close()


def test_service_never_imports_torch():
    code = ("import sys, service.app, service.cli, service.bench, service.bench_sweep, "
            "service.openapi; "
            "service.openapi.document(); assert 'torch' not in sys.modules, 'torch imported'")
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 0, out.stderr


def test_bench_sweep_idle_time_and_bad_flags():
    from service.bench_sweep import _idle

    # 2 slots over [0, 10]: runs (0, 4) (0, 5) (4.5, 9); the last one spawned at 4.5
    gaps, tail = _idle([(0, 4), (0, 5), (4.5, 9)], 2, 0, 10, 4.5)
    assert gaps == 0.5 and tail == 4 + 2  # one slot idle 5-9, both 9-10
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    for flags in (["--runs", "0"], ["--task", "nope"], ["--epochs", "-1"]):
        out = subprocess.run([sys.executable, "-m", "c3dm_cli", "bench", "sweep", *flags],
                             capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1


TRAVERSALS = [
    ("../../coordinator.db", 400), ("%2e%2e/%2e%2e/coordinator.db", 400),
    ("..%2f..%2fcoordinator.db", 400), ("%2Fetc%2Fpasswd", 400), ("/etc/passwd", 400),
    ("sub/../log.txt", 400), ("./log.txt", 400), ("log.txt%00.png", 400),
    ("..%5c..%5ccoordinator.db", 400), ("outside.txt", 400), ("updir/coordinator.db", 400),
    ("sub/link.txt", 400), ("missing.txt", 404), ("sub", 400), ("%ff", 400),
]


@pytest.mark.parametrize("path,status", TRAVERSALS, ids=[t[0] for t in TRAVERSALS])
def test_artifact_paths_stay_in_the_run_folder(api, tmp_path, path, status):
    _, _, created = call(api.base, "POST", "/sweeps", _with(name="files", seeds=[9]))
    call(api.base, "POST", f"/sweeps/{created['id']}/cancel", {})
    run = call(api.base, "GET", f"/sweeps/{created['id']}/runs")[2]["items"][0]
    folder = api.data_dir / "runs" / run["id"]
    (folder / "sub").mkdir(parents=True)
    (folder / "log.txt").write_text("hello\n")
    (folder / "sub" / "ok.txt").write_text("nested\n")
    secret = tmp_path / "secret.txt"
    secret.write_text("secret\n")
    (folder / "outside.txt").symlink_to(secret)
    (folder / "updir").symlink_to(api.data_dir)
    (folder / "sub" / "link.txt").symlink_to(folder / "log.txt")
    base = f"/runs/{run['id']}/artifacts/"
    assert call(api.base, "GET", base + "log.txt")[2] == b"hello\n"
    assert call(api.base, "GET", base + "sub/ok.txt")[2] == b"nested\n"
    assert call(api.base, "GET", f"/runs/{run['id']}/log")[2] == b"hello\n"
    got, _, data = call(api.base, "GET", base + path)
    assert got == status, data
    assert set(data["error"]) == {"code", "message", "details"}
    assert b"secret" not in json.dumps(data).encode()


def test_serve_refuses_a_public_address_without_a_token(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "C3DM_API_TOKEN"}
    out = subprocess.run([sys.executable, "-m", "c3dm_cli", "serve", "--host", "0.0.0.0",
                          "--port", "0", "--data-dir", str(tmp_path)], capture_output=True,
                         text=True, env=env, timeout=60)
    assert out.returncode == 2 and "C3DM_API_TOKEN" in out.stderr
    assert "Traceback" not in out.stderr
