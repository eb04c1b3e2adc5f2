"""Results that travel: export a sweep's rows from one coordinator, import them into another
(``POST /results``, ``--import-dir``), post the same sweep there: everything is reused."""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import sqlite3
import subprocess
import sys
import time

import pytest
from svc_helpers import TINY, call

from reports.results import read_rows
from service.sweeps import expand, validate

SWEEP = {"name": "travel", "base": TINY, "grid": {"method": ["c3dm", "conv-mlp"]}}
NDJSON = {"Content-Type": "application/x-ndjson"}


def _cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "c3dm_cli", *map(str, args)],
                         capture_output=True, timeout=120)
    if check:
        assert out.returncode == 0, out.stderr.decode()
    return out


def _attempts(data_dir) -> int:
    with contextlib.closing(sqlite3.connect(data_dir / "coordinator.db")) as c:
        return c.execute("SELECT count(*) FROM attempts").fetchone()[0]


def _fake_rows(body: dict, success: float = 0.5) -> str:
    """Rows for the runs ``body`` expands into, as if they had run (2 episodes each)."""
    lines = []
    for key, resolved in expand(validate(body)):
        metrics = {"run_key": key, "success_rate": success, "successes": int(2 * success),
                   "episodes": 2, "cache_keys": {"eval": key}}
        lines.append({"kind": "run", "run_key": key, "spec": resolved, "metrics": metrics,
                      "episodes": 2, "created_at": 1765890000.5})
        lines += [{"kind": "episode", "run_key": key, "index": i,
                   "episode": {"seed": i, "success": i < 2 * success, "reward": 1.0}}
                  for i in range(2)]
    return "".join(json.dumps(line) + "\n" for line in lines)


@pytest.mark.slow
def test_export_import_reuse_and_report_from_rows(server, tmp_path):
    a = server(workers=2, data_dir=tmp_path / "a")
    _, _, sweep = a.post("/sweeps", SWEEP, expect=201)
    assert a.wait_sweep(sweep["id"])["status"] == "succeeded"
    exported = _cli("results", "export", sweep["id"], "--url", a.base)
    assert b"2 runs, 4 episode rows" in exported.stderr
    rows = tmp_path / "rows.jsonl"
    rows.write_bytes(exported.stdout)
    kinds = [json.loads(line)["kind"] for line in exported.stdout.splitlines()]
    assert kinds == ["run"] * 2 + ["episode"] * 4  # run rows, then episode rows
    results = read_rows(rows.read_text())
    a_runs = {r["key"]: r for r in a.runs(sweep["id"])}
    assert {r.key for r in results} == set(a_runs)
    for res in results:
        run = res.run
        assert run.metrics == a_runs[res.key]["metrics"] and run.episodes == 2
        assert run.stage_keys == run.metrics["cache_keys"] and set(run.stage_keys) == {
            "demos", "model", "eval"}
        assert run.code_version.package == "0.1.0" and len(run.code_version.commit) == 40
        assert run.method_version == run.metrics["method_version"] is not None
        assert run.spec == a_runs[res.key]["spec"]

    home = _cli("results", "import", rows, "--server", a.base)  # the rows of runs made here
    assert b"0 imported, 2 already there, 0 conflicting" in home.stderr, home.stderr
    assert not (a.data_dir / "results").exists()  # no second copy of them

    b = server(workers=1, data_dir=tmp_path / "b")  # another machine: a fresh data folder
    first = json.loads(_cli("results", "import", rows, "--server", b.base, "--json").stdout)
    assert (first["runs"], first["episodes"], first["imported"]) == (2, 4, 2)
    assert first["conflicts"] == [] and first["not_reusable"] == []
    again = _cli("results", "import", rows, "--server", b.base)
    assert b"0 imported, 2 already there" in again.stderr  # the same rows again: a no-op
    _, _, posted = b.post("/sweeps", SWEEP, expect=201)
    assert posted["runs_reused"] == posted["runs_total"] == 2 and posted["runs_new"] == 0
    assert posted["status"] == "succeeded"
    for r in b.runs(posted["id"]):
        assert r["status"] == "succeeded" and r["attempts"] == 0
        assert r["reused_from"] == f"imported:{r['key']}"
        assert r["metrics"] == a_runs[r["key"]]["metrics"]
        names = {u.rsplit("/", 1)[1] for u in b.get(f"/runs/{r['id']}")["artifacts"]}
        assert {"spec.json", "metrics.json", "episodes.jsonl"} <= names
    assert _attempts(b.data_dir) == 0  # nothing was dispatched
    status, headers, again_rows = call(b.base, "GET", f"/sweeps/{posted['id']}/rows")
    assert status == 200 and headers["Content-Type"] == "application/x-ndjson"
    assert again_rows == exported.stdout  # exported from the second machine: the same rows
    report = b.get(f"/sweeps/{posted['id']}/report.json")
    assert sum(c["n_episodes"] for t in report["tables"] for c in t["cells"]) == 4

    # c3dm report from the rows alone equals the report from the run folders
    _cli("report", rows, "--out", tmp_path / "from-rows", "--name", "travel")
    _cli("report", a.data_dir / "runs", "--out", tmp_path / "from-folders", "--name", "travel")
    for name in ("report.md", "report.csv", "report.tex"):
        assert (tmp_path / "from-rows" / name).read_text() == \
            (tmp_path / "from-folders" / name).read_text(), name
    as_json = [json.loads((tmp_path / d / "report.json").read_text())
               for d in ("from-rows", "from-folders")]
    for doc in as_json:
        doc["sweep"].pop("created")
    assert as_json[0] == as_json[1]

    _, _, forced = b.post("/sweeps", {**SWEEP, "force": True}, expect=201)
    assert forced["runs_new"] == 2 and forced["runs_reused"] == 0  # force still recomputes
    b.post(f"/sweeps/{forced['id']}/cancel", expect=200)


def _timed_rows(body: dict, seconds: float, version: int | None = None, **over) -> str:
    """Run rows (no episodes) for the runs ``body`` expands into, each ``seconds`` of wall
    time with its own model; ``over`` changes their specs (and so their keys); ``version``
    makes them rows of that method version (another key for the same settings)."""
    from c3dm.spec import resolve, run_key

    lines = []
    for _, resolved in expand(validate(body)):
        spec = resolve({**resolved, **over})
        key = run_key(spec) if version is None else f"{version:02x}{run_key(spec)}"
        lines.append({"kind": "run", "run_key": key, "spec": spec, "episodes": 0,
                      "method_version": version,
                      "metrics": {"run_key": key, "success_rate": 1.0, "wall_seconds": seconds,
                                  "model_reused": False}, "created_at": 1765890000.5})
    return "".join(json.dumps(line) + "\n" for line in lines)


def test_plan_charges_a_model_that_several_runs_evaluate_once(tmp_path):
    """An evaluation-only axis (here ``timesteps``): each seed's model trains once, and its
    other runs cost what the rows' runs that reused a model took."""
    body = {"name": "steps", "base": {**TINY, "method": "c3dm"},
            "grid": {"timesteps": [2, 4, 8]}, "seeds": [0, 1]}
    rows = tmp_path / "rows.jsonl"
    trained = json.loads(_timed_rows({**body, "grid": {"timesteps": [2]}}, 600.0,
                                     seed=5).splitlines()[0])
    reused = json.loads(_timed_rows({**body, "grid": {"timesteps": [4]}}, 20.0,
                                    seed=5).splitlines()[0])
    reused["metrics"]["model_reused"] = True
    rows.write_text("".join(json.dumps(r) + "\n" for r in (trained, reused)))
    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps(body))
    plan = json.loads(_cli("sweep", "plan", sweep, "--rows", rows, "--json").stdout)
    assert plan["to_run"] == 6
    by = {g["settings"]["timesteps"]: g for g in plan["groups"]}
    assert by[2]["evaluations"] == 0 and by[2]["seconds"] == pytest.approx(2 * 600.0)
    assert by[2]["training_seconds"] == by[2]["seconds"] and by[8]["training_seconds"] == 0
    assert by[8]["evaluation_seconds"] == pytest.approx(2 * 20.0)
    assert by[4]["evaluations"] == by[8]["evaluations"] == 2
    assert by[8]["seconds"] == pytest.approx(2 * 20.0)
    assert plan["estimate_cpu_hours"] == round((2 * 600 + 4 * 20) / 3600, 2)
    text = _cli("sweep", "plan", sweep, "--rows", rows).stdout.decode()
    assert "timesteps=2  (seeds 0, 1; like runs 10 min each, 1 rows)" in text
    assert "timesteps=8  (seeds 0, 1; 2 evaluate a model trained here, 20 s each)" in text

    # several files: a line each and the total (one plain C3DM run more in the second)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"name": "one", "base": {**TINY, "method": "c3dm"}}))
    both = json.loads(_cli("sweep", "plan", sweep, other, "--rows", rows, "--json").stdout)
    assert [f["to_run"] for f in both["files"]] == [6, 1] and both["total"]["to_run"] == 7
    assert both["total"]["estimate_cpu_hours"] == round(
        plan["estimate_cpu_hours"] + both["files"][1]["estimate_cpu_hours"], 2)
    text = _cli("sweep", "plan", sweep, other, "--rows", rows).stdout.decode()
    assert text.splitlines()[-1].startswith("total: 7 runs, 0 in the rows, 7 to run, about ")
    refused = _cli("sweep", "plan", sweep, other, "--missing", tmp_path / "m.json",
                   check=False)
    assert refused.returncode == 2 and b"take one sweep file" in refused.stderr

    # without rows of a reused model, every run costs a like run (a training)
    rows.write_text(json.dumps(trained) + "\n")
    plan = json.loads(_cli("sweep", "plan", sweep, "--rows", rows, "--json").stdout)
    assert plan["estimate_cpu_hours"] == round(6 * 600 / 3600, 2)


def test_plan_says_what_the_rows_hold_and_writes_the_rest(tmp_path):
    body = {"name": "plan", "base": TINY, "grid": {"method": ["c3dm", "conv-mlp"]},
            "seeds": [0, 1], "report": {"rows": ["method"]}, "priority": 3}
    conv = {**body, "grid": {"method": ["conv-mlp"]}}
    rows = tmp_path / "rows"
    rows.mkdir()
    (rows / "done.jsonl").write_text(_timed_rows(conv, 60.0))  # conv-mlp's two runs are held
    # C3DM at twice the epochs: the estimate for the missing C3DM runs is scaled from it
    (rows / "longer.jsonl").write_text(_timed_rows({**body, "grid": {"method": ["c3dm"]}},
                                                   600.0, epochs=2 * TINY["epochs"]))
    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps(body))
    rest = tmp_path / "rest.json"
    out = _cli("sweep", "plan", sweep, "--rows", rows, "--missing", rest, "--json")
    plan = json.loads(out.stdout)
    assert (plan["runs"], plan["held"], plan["to_run"]) == (4, 2, 2)
    [group] = plan["groups"]
    assert group["settings"] == {"method": "c3dm"} and group["seeds"] == [0, 1]
    assert group["scaled_from"] == {"epochs": 2 * TINY["epochs"]} and group["like_rows"] == 2
    assert group["seconds"] == pytest.approx(2 * 300.0)  # 600 s at twice the epochs, per run
    assert plan["estimate_cpu_hours"] == round(600.0 / 3600, 2)
    missing = json.loads(rest.read_text())
    assert missing["priority"] == 3 and missing["report"] == {"rows": ["method"]}
    want = {k for k, s in expand(validate(body)) if s["method"] == "c3dm"}
    assert {k for k, _ in expand(validate(missing))} == want  # exactly the runs left

    assert group["held_as"] == []
    text = _cli("sweep", "plan", sweep, "--rows", rows / "done.jsonl").stdout.decode()
    assert "4 runs; 2 in the rows" in text and "2 to run" in text
    assert "method=c3dm  (seeds 0, 1; no like runs in the rows)" in text
    # no C3DM run of this task, one of another task with four times the demonstrations: that,
    # scaled by training steps (at the sweep's batch) and by how much slower a step of another
    # method (Conv-MLP: 60 s here, 120 s there) is there; without such a method, no estimate
    other_task = "kitting-part" if TINY["task"] != "kitting-part" else "hang-cup"
    elsewhere = tmp_path / "elsewhere.jsonl"
    elsewhere.write_text(_timed_rows({**body, "grid": {"method": ["c3dm"]}}, 800.0,
                                     task=other_task, demos=4 * TINY["demos"]))
    args = ("sweep", "plan", sweep, "--rows", elsewhere, "--rows", rows / "done.jsonl")
    assert "method=c3dm  (seeds 0, 1; no like runs in the rows)" in _cli(*args).stdout.decode()
    conv_there = tmp_path / "conv-there.jsonl"
    conv_there.write_text(_timed_rows(conv, 120.0, task=other_task))
    [group] = json.loads(_cli(*args, "--rows", conv_there, "--json").stdout)["groups"]
    assert group["scaled_from"]["task"] == other_task  # (and its observation, if it differs)
    assert group["scaled_from"]["demos"] == 4 * TINY["demos"]
    assert group["task_factor"] == pytest.approx(0.5)
    ratio = math.ceil(TINY["demos"] / TINY["batch_size"]) \
        / math.ceil(4 * TINY["demos"] / TINY["batch_size"])
    assert group["seconds"] == pytest.approx(2 * 800.0 * ratio * 0.5)
    text = _cli(*args, "--rows", conv_there).stdout.decode()
    assert f"at task={other_task}" in text and "x 0.5 for the task" in text

    only = tmp_path / "only.json"  # a part of the rest, at another priority
    out = _cli("sweep", "plan", sweep, "--rows", rows, "--where", "method=c3dm", "--where",
               "seed=1", "--missing", only, "--priority", 7, "--json")
    assert (json.loads(out.stdout)["runs"], json.loads(out.stdout)["to_run"]) == (1, 1)
    part = json.loads(only.read_text())
    assert part["priority"] == 7 and "method=c3dm, seed=1" in part["name"]
    assert [s["seed"] for _, s in expand(validate(part))] == [1]

    # the same C3DM settings computed by an earlier method version: the plan says so
    (rows / "older.jsonl").write_text(_timed_rows({**body, "grid": {"method": ["c3dm"]}},
                                                  60.0, version=1))
    [group] = json.loads(_cli("sweep", "plan", sweep, "--rows", rows, "--json").stdout)["groups"]
    assert group["runs"] == 2 and group["held_as"] == ["method version 1"]

    read, write = os.pipe()  # `c3dm sweep plan ... | head`, the reader gone before a line
    os.close(read)
    try:
        gone = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "plan", sweep,
                               "--rows", rows], stdout=write, stderr=subprocess.PIPE,
                              timeout=120)
    finally:
        os.close(write)
    assert gone.returncode == 141 and gone.stderr == b"", gone.stderr  # quiet, no traceback

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**body, "grid": {"method": ["c3dm", "nope"]}}))
    for args, says in (((bad,), b"grid.method"),
                       ((sweep, "--rows", tmp_path / "none"), b"no such file or folder"),
                       ((sweep, "--where", "nope=1"), b"no run of the sweep has that setting"),
                       ((sweep, "--where", "method"), b"expected FIELD=VALUE"),
                       ((sweep, "--missing", rest, "--priority", 101), b"-100 to 100")):
        got = _cli("sweep", "plan", *args, check=False)
        assert got.returncode == 2 and says in got.stderr and b"Traceback" not in got.stderr


def test_import_dir_at_start_up(server, tmp_path):
    rows = tmp_path / "rows"
    (rows / "colleague").mkdir(parents=True)
    (rows / "a.jsonl").write_text(_fake_rows(SWEEP, 0.5))
    (rows / "colleague" / "b.jsonl").write_text(_fake_rows(SWEEP, 1.0))  # same keys, other
    data = tmp_path / "data"                                              # results: conflicts
    srv = server(workers=1, data_dir=data, args=("--import-dir", str(rows)))
    log = srv.log.read_text()
    assert "4 runs in 2 row files" in log and "2 imported, 0 already here, 2 conflicting" in log
    assert log.count("keeping the first") == 2  # one warning per conflicting run
    _, _, posted = srv.post("/sweeps", SWEEP, expect=201)
    assert posted["runs_reused"] == posted["runs_total"] == 2 and posted["status"] == "succeeded"
    assert {r["metrics"]["success_rate"] for r in srv.runs(posted["id"])} == {0.5}  # the first
    assert _attempts(data) == 0
    srv.stop()
    again = server(workers=1, data_dir=data, args=("--import-dir", str(rows)))
    assert "0 imported, 2 already here, 2 conflicting" in again.log.read_text()  # idempotent
    again.stop()

    (rows / "c.jsonl").write_text('{"kind": "run"}\n')  # a bad file: start-up refuses it
    out = _cli("serve", "--port", "0", "--data-dir", data, "--import-dir", rows, check=False)
    assert out.returncode == 2
    assert b"c.jsonl: lines[0].run_key" in out.stderr


# (name, body, headers, status, error path)
_GOOD = _fake_rows(SWEEP)
_LINES = _GOOD.splitlines()
_RUN = json.loads(_LINES[0])
_EP = json.loads(_LINES[1])
BAD_ROWS = [
    ("empty body", b"", NDJSON, 400, "(body)"),
    ("not JSON", b"{\"kind\": \n", NDJSON, 400, "lines[0]"),
    ("NaN literal", (_LINES[0] + "\n" + _LINES[1].replace("1.0", "NaN") + "\n").encode(),
     NDJSON, 400, "lines[1]"),
    ("wrong content type", _GOOD.encode(), {"Content-Type": "text/plain"}, 415,
     "headers.Content-Type"),
    ("infinite metric", json.dumps({**_RUN, "episodes": 0}).replace(
        '"success_rate": 0.5', '"success_rate": 1e999').encode(), NDJSON, 422,
     "lines[0].metrics.success_rate"),
    ("unknown kind", b'{"kind": "cell"}\n', NDJSON, 422, "lines[0].kind"),
    ("unknown field", json.dumps({**_RUN, "colour": 1}).encode(), NDJSON, 422,
     "lines[0].colour"),
    ("bad run key", json.dumps({**_RUN, "run_key": "../../etc"}).encode(), NDJSON, 422,
     "lines[0].run_key"),
    ("episodes not an integer", json.dumps({**_RUN, "episodes": "2"}).encode(), NDJSON, 422,
     "lines[0].episodes"),
    ("missing episode rows", (_LINES[0] + "\n").encode(), NDJSON, 422, "lines[0].episodes"),
    ("episode without its run", ("\n\n" + _LINES[1] + "\n").encode(), NDJSON, 422,
     "lines[2].run_key"),
    ("metrics of another run", json.dumps({**_RUN, "episodes": 0, "metrics": {
        **_RUN["metrics"], "run_key": "0" * 16}}).encode(), NDJSON, 422,
     "lines[0].metrics.run_key"),
    ("a bad line in an array", json.dumps([_RUN, _EP, {**_EP, "index": -1}]).encode(),
     {"Content-Type": "application/json"}, 422, "lines[2].index"),
    ("oversized body", b"[" + b" " * (1 << 20) + b"]", NDJSON, 413, "(body)"),
]


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    from service.app import App, Config

    app = App(Config(port=0, data_dir=tmp_path_factory.mktemp("results"), workers=0))
    host, port = app.start()
    app.base = f"http://{host}:{port}"
    yield app
    app.close()


@pytest.mark.parametrize("name,body,headers,status,err_path", BAD_ROWS,
                         ids=[b[0] for b in BAD_ROWS])
def test_bad_rows_name_the_line(api, name, body, headers, status, err_path):
    count = "SELECT count(*) AS n FROM results"
    before = api.store.one(count)["n"]
    got, _, data = call(api.base, "POST", "/results", headers=headers, raw=body)
    assert got == status, data
    assert set(data["error"]) == {"code", "message", "details"}
    assert err_path in [d["path"] for d in data["error"]["details"]], data
    assert api.store.one(count)["n"] == before  # all or nothing


def test_rows_as_a_json_array_and_an_unknown_sweep(api):
    rows = [json.loads(line) for line in _fake_rows({**SWEEP, "seeds": [7]}, 0.0).splitlines()]
    got, _, summary = call(api.base, "POST", "/results", rows)
    assert got == 200 and (summary["runs"], summary["imported"]) == (2, 2), summary
    folder = api.data_dir / "results" / rows[0]["run_key"]
    assert json.loads((folder / "metrics.json").read_text()) == rows[0]["metrics"]
    assert abs((folder / "metrics.json").stat().st_mtime - 1765890000.5) < 1e-3
    assert len((folder / "episodes.jsonl").read_text().splitlines()) == 2
    status, _, err = call(api.base, "GET", "/sweeps/sw_000000000000/rows")
    assert status == 404 and err["error"]["details"][0]["path"] == "id"


def test_export_follow_keeps_the_file_up_to_date_until_the_sweep_ends(server, tmp_path):
    """``--follow --out FILE`` rewrites FILE as each run succeeds and returns when the sweep
    has ended, the file then holding every run's rows."""
    srv = server(workers=1)
    _, _, sweep = srv.post("/sweeps", SWEEP, expect=201)
    out = tmp_path / "study" / "rows.jsonl"
    out.parent.mkdir()
    follow = _cli("results", "export", sweep["id"], "--url", srv.base, "--out", out,
                  "--follow", "--every", "0.2")
    lines = [x for x in follow.stderr.decode().splitlines() if x.startswith("sweep ")]
    assert len(lines) >= 2 and "2 runs, 4 episode rows" in lines[-1], lines
    assert srv.get(f"/sweeps/{sweep['id']}")["status"] == "succeeded"
    assert len(read_rows(out.read_text())) == 2
    assert list(out.parent.iterdir()) == [out]  # no temporary file left beside it
    bad = _cli("results", "export", sweep["id"], "--url", srv.base, "--follow", check=False)
    assert bad.returncode == 2 and b"--follow needs --out" in bad.stderr


def test_export_follow_rides_over_a_coordinator_restart(server, tmp_path):
    """A follower keeps retrying while the coordinator is down (``--patience``), then goes on;
    with nothing listening past its patience it ends with the reason, not a traceback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = server(workers=0, args=("--port", str(port)))
    _, _, sweep = srv.post("/sweeps", SWEEP, expect=201)
    srv.post(f"/sweeps/{sweep['id']}/cancel", {}, expect=200)
    srv.stop()
    out = tmp_path / "rows.jsonl"
    follow = subprocess.Popen([sys.executable, "-m", "c3dm_cli", "results", "export",
                               sweep["id"], "--url", srv.base, "--out", str(out), "--follow",
                               "--every", "0.2"], stderr=subprocess.PIPE)
    time.sleep(2.0)
    assert follow.poll() is None  # still waiting for the coordinator
    server(workers=0, data_dir=srv.data_dir, args=("--port", str(port)))  # the restart
    assert follow.wait(60) == 0
    err = follow.stderr.read().decode()
    assert "cannot reach the coordinator" in err and "retrying for up to 600 s" in err, err
    assert out.exists() and read_rows(out.read_text()) == []  # cancelled before any run
    gone = _cli("results", "export", sweep["id"], "--url", "http://127.0.0.1:9", "--out", out,
                "--follow", "--patience", "1", check=False)
    assert gone.returncode == 2 and b"cannot reach the coordinator" in gone.stderr
    assert b"Traceback" not in gone.stderr
