"""Schedules over real HTTP, real SQLite and real worker processes, on a clock the test holds.

The scheduler reads time from ``Config.clock``; these tests move that clock and call
``scheduler.tick()`` (its background pass is set to an hour, so only the test decides when a
pass happens). Runs are the tiny synthetic task through real ``workers.cli`` processes.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from datetime import datetime
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from zoneinfo import ZoneInfo

import pytest
from svc_helpers import TINY, call, wait_for

PARIS = ZoneInfo("Europe/Paris")
SWEEP = {"name": "nightly-tiny", "base": TINY, "seeds": [0]}


class Clock:
    def __init__(self, t: datetime):
        self.t = t.timestamp()

    def __call__(self) -> float:
        return self.t

    def set(self, t: datetime) -> None:
        self.t = t.timestamp()


@pytest.fixture
def coordinator(app_server):
    """``make(clock, name, workers, dispatch, sweeps_dir)``: conftest's ``app_server`` on
    ``tmp_path/name`` with the test's clock and the scheduler's own pass set to an hour."""

    def make(clock, name="data", workers=1, **kw):
        return app_server(workers, name=name, clock=clock, schedule_tick_s=3600, **kw)

    return make


def _ok(app, method, path, body=None, expect=200):
    status, _, data = call(app.base, method, path, body)
    assert status == expect, (method, path, status, data)
    return data


def _wait_sweep(app, sweep_id):
    return wait_for(lambda: (s := _ok(app, "GET", f"/sweeps/{sweep_id}"))["status"] in
                    ("succeeded", "failed", "cancelled") and s, 120, 0.2, f"sweep {sweep_id}")


# -- validation -----------------------------------------------------------------------------
BAD = [
    ("cron-fields", {"cron": "0 3 * *"}, 400, "cron"),
    ("cron-range", {"cron": "61 3 * * *"}, 400, "cron"),
    ("cron-words", {"cron": "every night"}, 400, "cron"),
    ("timezone", {"timezone": "Mars/Olympus_Mons"}, 400, "timezone"),
    ("sweep-file", {"sweep": None, "sweep_file": "no-such-ablation.json"}, 400, "sweep_file"),
    ("sweep-file-escape", {"sweep": None, "sweep_file": "../pyproject.json"}, 400,
     "sweep_file"),
    ("both", {"sweep_file": "quickstart.json"}, 400, "sweep"),
    ("webhook", {"webhook": "ftp://example.invalid/x"}, 400, "webhook"),
    ("unknown-field", {"every": "day"}, 400, "every"),
    ("bad-sweep", {"sweep": {"name": "x", "base": {"epochs": -1}}}, 422, "sweep.base.epochs"),
]


@pytest.mark.parametrize("name,change,status,path", BAD, ids=[b[0] for b in BAD])
def test_bad_schedules_answer_the_one_error_shape(coordinator, name, change, status, path):
    app = coordinator(Clock(datetime(2027, 3, 1, tzinfo=PARIS)), workers=0)
    body = {"cron": "0 3 * * *", "timezone": "Europe/Paris", "sweep": SWEEP, **change}
    body = {k: v for k, v in body.items() if v is not None}
    got, _, data = call(app.base, "POST", "/schedules", body)
    assert got == status, data
    assert set(data) == {"error"} and set(data["error"]) == {"code", "message", "details"}
    assert data["error"]["details"] and all(set(d) == {"path", "message"}
                                            for d in data["error"]["details"])
    assert path in [d["path"] for d in data["error"]["details"]], data
    assert _ok(app, "GET", "/schedules")["items"] == []  # nothing was written


# -- firing on time, two coordinators, restart ----------------------------------------------
def test_fires_on_time_once_across_coordinators_and_restarts(coordinator, tmp_path):
    clock = Clock(datetime(2027, 3, 1, 2, 59, 30, tzinfo=PARIS))
    app = coordinator(clock)
    created = _ok(app, "POST", "/schedules", {"cron": "0 3 * * *", "timezone": "Europe/Paris",
                                               "sweep": SWEEP}, expect=201)
    sid = created["id"]
    slot = datetime(2027, 3, 1, 3, 0, tzinfo=PARIS).timestamp()
    assert created["next_at"] == slot and created["next_at_local"].startswith("2027-03-01T03:00")
    assert app.scheduler.tick() == []  # 02:59:30: not yet
    clock.set(datetime(2027, 3, 1, 3, 0, 0, tzinfo=PARIS))
    [first] = app.scheduler.tick()
    assert first["sweep_id"] and first["error"] is None, first["error"]
    assert (first["trigger"], first["slot_at"], first["missed"]) == ("cron", slot, 0)
    assert app.scheduler.tick() == []  # the same instant again: no second firing
    view = _ok(app, "GET", f"/schedules/{sid}")
    assert view["next_at"] == datetime(2027, 3, 2, 3, 0, tzinfo=PARIS).timestamp()
    assert [f["id"] for f in view["firings"]] == [first["id"]]
    done = _wait_sweep(app, first["sweep_id"])
    assert done["status"] == "succeeded" and done["runs_new"] == 1

    # a second coordinator on the same data folder, both passing at the next slot: one firing
    other = coordinator(clock, dispatch=False)
    clock.set(datetime(2027, 3, 2, 3, 0, 1, tzinfo=PARIS))
    results: list = []
    ticks = [threading.Thread(target=lambda a=a: results.append(a.scheduler.tick()))
             for a in (app, other, app, other)]
    for t in ticks:
        t.start()
    for t in ticks:
        t.join()
    fired = [f for r in results for f in r]
    assert len(fired) == 1 and fired[0]["trigger"] == "cron"
    other.close()
    second = _wait_sweep(app, fired[0]["sweep_id"])
    assert second["runs_reused"] == 1 and second["runs_new"] == 0  # nothing changed: reused

    # down for three days and a bit: one catch-up firing at start-up, not one per slot
    app.close()
    clock.set(datetime(2027, 3, 5, 9, 30, tzinfo=PARIS))
    app = coordinator(clock)  # start() passes once before answering
    firings = _ok(app, "GET", f"/schedules/{sid}")["firings"]
    assert [f["trigger"] for f in firings] == ["catch-up", "cron", "cron"]
    assert firings[0]["missed"] == 2  # 3, 4 and 5 March passed: one fired, two skipped
    assert firings[0]["slot_at"] == datetime(2027, 3, 3, 3, 0, tzinfo=PARIS).timestamp()
    assert app.scheduler.tick() == []
    # a restart between two slots loses nothing: the next slot fires once, on time
    app.close()
    clock.set(datetime(2027, 3, 6, 3, 0, 5, tzinfo=PARIS))
    app = coordinator(clock)
    firings = _ok(app, "GET", f"/schedules/{sid}")["firings"]
    assert [f["trigger"] for f in firings[:2]] == ["cron", "catch-up"] and len(firings) == 4
    assert firings[0]["slot_at"] == datetime(2027, 3, 6, 3, 0, tzinfo=PARIS).timestamp()
    with sqlite3.connect(tmp_path / "data" / "coordinator.db") as db:
        dupes = db.execute("SELECT count(*) FROM firings GROUP BY schedule_id, slot_at HAVING "
                           "count(*) > 1").fetchall()
        linked = db.execute("SELECT count(*) FROM firings f JOIN sweeps s ON s.id = f.sweep_id")\
            .fetchone()[0]
    assert dupes == [] and linked == 4
    # pause: the slot passes without a firing; resume starts from the next slot after now
    _ok(app, "PATCH", f"/schedules/{sid}", {"enabled": False})
    clock.set(datetime(2027, 3, 7, 3, 0, 5, tzinfo=PARIS))
    assert app.scheduler.tick() == []
    resumed = _ok(app, "PATCH", f"/schedules/{sid}", {"enabled": True})
    assert resumed["next_at"] == datetime(2027, 3, 8, 3, 0, tzinfo=PARIS).timestamp()
    # the CLI lists it; DELETE retires it
    from c3dm_cli import main as c3dm_main

    assert c3dm_main(["schedule", "list", "--server", app.base]) == 0
    assert _ok(app, "DELETE", f"/schedules/{sid}")["deleted"] is True
    assert call(app.base, "GET", f"/schedules/{sid}")[0] == 404


# -- regression flags -----------------------------------------------------------------------
class Hook(BaseHTTPRequestHandler):
    """A webhook receiver on loopback: answers 500 to the first POST, 200 after."""

    got: list = []

    def do_POST(self):  # noqa: N802 - http.server's name
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        Hook.got.append(body)
        self.send_response(500 if len(Hook.got) == 1 else 200)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def log_message(self, *args):
        pass


def test_regression_flagged_and_a_rerun_within_its_interval_is_not(coordinator, tmp_path):
    hook = ThreadingHTTPServer(("127.0.0.1", 0), Hook)
    Hook.got = []
    threading.Thread(target=hook.serve_forever, daemon=True).start()
    clock = Clock(datetime(2027, 3, 1, 12, 0, tzinfo=PARIS))
    sweeps = tmp_path / "sweeps"
    sweeps.mkdir()
    (sweeps / "nightly.json").write_text(json.dumps(SWEEP))
    app = coordinator(clock, sweeps_dir=sweeps)
    try:
        sid = _ok(app, "POST", "/schedules", {
            "cron": "0 3 * * *", "timezone": "Europe/Paris", "sweep_file": "nightly.json",
            "webhook": f"http://127.0.0.1:{hook.server_address[1]}/hook"}, expect=201)["id"]

        def fire(force=None):
            if force is not None:
                _ok(app, "PATCH", f"/schedules/{sid}", {"force": force})
            f = _ok(app, "POST", f"/schedules/{sid}/run", expect=201)
            _wait_sweep(app, f["sweep_id"])
            app.scheduler.tick()
            return next(x for x in _ok(app, "GET", f"/schedules/{sid}")["firings"]
                        if x["id"] == f["id"])

        first = fire()
        assert first["comparison"]["previous"] is None and first["regressions"] == 0
        reused = fire()  # nothing changed: the run is reused, equal by construction
        [cell] = reused["comparison"]["cells"]
        assert cell["verdict"] == "within interval" and not cell["regression"]
        rerun = fire(force=True)  # a fresh run of the same spec: stays within its interval
        [cell] = rerun["comparison"]["cells"]
        assert cell["verdict"] == "within interval" and cell["ci95"][0] <= 0 <= cell["ci95"][1]
        sweep = _ok(app, "GET", f"/sweeps/{rerun['sweep_id']}")
        assert sweep["runs_new"] == 1 and sweep["runs_reused"] == 0
        # inject the regression: the previous firing's run is recorded as 18 of 20 episodes
        # won (a policy that worked before a change broke it); the next firing really runs
        run = _ok(app, "GET", f"/sweeps/{rerun['sweep_id']}/runs")["items"][0]
        assert run["metrics"]["successes"] == 0, "the tiny run was expected to fail"
        with sqlite3.connect(app.data_dir / "coordinator.db") as db:
            db.execute("UPDATE runs SET metrics = json_set(metrics, '$.successes', 18, "
                       "'$.episodes', 20, '$.success_rate', 0.9) WHERE id = ?", (run["id"],))
        # the next firing (reusing the first run's real 0/2) against the injected 18/20
        broken = fire(force=False)
        [cell] = broken["comparison"]["cells"]
        assert cell["regression"] and cell["verdict"] == "regression", cell
        assert cell["reference"]["mean"] == 0.9 and cell["ci95"][1] < 0
        assert broken["regressions"] == 1
        view = _ok(app, "GET", f"/schedules/{sid}")
        assert view["regressions_total"] == 1
        status, _, page = call(app.base, "GET", f"/schedules/{sid}",
                               headers={"Accept": "text/html"})
        assert status == 200 and b"REGRESSION success_rate" in page
        metrics = call(app.base, "GET", "/metrics")[2].decode()
        assert f'c3dm_schedule_regressions_total{{schedule="{sid}"}} 1' in metrics
        # the webhook: the first POST gets a 500 and is retried after its backoff
        assert app.scheduler.webhooks.deliver_due() == 0 and len(Hook.got) == 1
        clock.t += 4
        assert app.scheduler.webhooks.deliver_due() == 0 and len(Hook.got) == 1  # backoff
        clock.t += 2
        assert app.scheduler.webhooks.deliver_due() == 1 and len(Hook.got) == 2
        assert Hook.got[1]["firing"]["id"] == broken["id"]
        assert Hook.got[1]["regressions"][0]["cell"] == cell["cell"]
        assert 'c3dm_webhook_deliveries{status="delivered"} 1' in \
            call(app.base, "GET", "/metrics")[2].decode()
        # a pinned baseline is compared too (the first firing: equal, not flagged)
        _ok(app, "PATCH", f"/schedules/{sid}", {"baseline": first["id"]})
        again = fire()
        against = {c["against"]: c for c in again["comparison"]["cells"]}
        assert set(against) == {"previous", "baseline"}
        assert not against["baseline"]["regression"]
        bad = call(app.base, "PATCH", f"/schedules/{sid}", {"baseline": "fi_nope"})
        assert bad[0] == 400 and bad[2]["error"]["details"][0]["path"] == "baseline"
    finally:
        hook.shutdown()
        hook.server_close()
