"""The coordinator on Ray (a private multi-node Cluster): real HTTP, real SQLite, real runs.

A sweep with a cancelled run and a Ray worker killed under a run, every run recorded once; a
restarted coordinator re-attaching to a run still going on the cluster; a node lost under a
run, which the coordinator retries on the node left; a Ray task gone silent (its worker
stopped: no event, no heartbeat) cancelled past ``--heartbeat-timeout`` and retried.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
from pathlib import Path

import pytest
from svc_helpers import TINY, call, wait_for

pytestmark = pytest.mark.slow
ray = pytest.importorskip("ray")


@pytest.fixture
def ray_app(app_server, ray_cluster, tmp_path):
    """conftest's ``app_server`` on ``tmp_path/data`` with a Ray executor on the test cluster
    (its teardown closes the executor, keeping this process's Ray connection)."""
    from service.ray_executor import RayExecutor

    def make(workers=2, heartbeat_timeout_s=300.0):
        ex = RayExecutor(tmp_path / "data" / "cache", workers, ray_cluster.address,
                         heartbeat_s=heartbeat_timeout_s / 5)
        return app_server(workers, name="data", executor=ex, schedules=False,
                          heartbeat_timeout_s=heartbeat_timeout_s,
                          teardown=lambda app: app.executor.close(disconnect=False))

    return make


def _get(app, path):
    status, _, body = call(app.base, "GET", path)
    assert status == 200, (path, body)
    return body


def _post(app, path, body=None):
    status, _, data = call(app.base, "POST", path, {} if body is None else body)
    assert status in (200, 201), (path, data)
    return data


def _wait(app, sweep_id, timeout=240):
    return wait_for(lambda: (s := _get(app, f"/sweeps/{sweep_id}"))["status"] in
                    ("succeeded", "failed", "cancelled") and s, timeout, 0.25, sweep_id)


def _training_run(app, sweep_id):
    """A run of the sweep in training, with its live attempt's token (else None)."""
    for r in _get(app, f"/sweeps/{sweep_id}/runs")["items"]:
        prog = r["progress"] or {}
        if r["status"] == "running" and prog.get("stage") == "train" and prog.get("epoch"):
            row = app.store.one("SELECT token FROM attempts WHERE run_id = ? AND status = "
                                "'running'", (r["id"],))
            if row:
                return r, row["token"]
    return None


def _where(app, token):
    return ray.get(app.executor.supervisor.poll.remote(token, 0))


def _attempts(app, run_id):
    return [a["status"] for a in _get(app, f"/runs/{run_id}")["attempt_list"]]


def test_sweep_on_ray_with_a_cancel_and_a_killed_worker(ray_app):
    app = ray_app()
    long = _post(app, "/sweeps", {"name": "to-cancel", "base": {**TINY, "epochs": 3000}})
    sweep = _post(app, "/sweeps", {"name": "on-ray", "base": {**TINY, "epochs": 30},
                                   "seeds": [0, 1, 2]})
    # a Ray worker killed under a training run: the attempt is lost, the run retried
    run, token = wait_for(lambda: _training_run(app, sweep["id"]), 180, 0.2, "a run training")
    pid = _where(app, token)["pid"]
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        assert b"ray::" in f.read()  # one of the test cluster's workers, nothing else
    os.kill(pid, signal.SIGKILL)
    wait_for(lambda: _training_run(app, long["id"]), 180, 0.2, "the long run training")
    cancelled = _post(app, f"/sweeps/{long['id']}/cancel")
    assert cancelled["status"] == "cancelled"
    done = _wait(app, sweep["id"])
    assert done["status"] == "succeeded" and done["counts"]["succeeded"] == 3
    runs = _get(app, f"/sweeps/{sweep['id']}/runs")["items"]
    killed = next(r for r in runs if r["id"] == run["id"])
    assert _attempts(app, killed["id"])[-1] == "succeeded"
    assert _attempts(app, killed["id"])[0] in ("lost", "crashed") and killed["attempts"] == 2
    for r in runs:  # each recorded once: one succeeded attempt, one done event, metrics
        assert _attempts(app, r["id"]).count("succeeded") == 1
        events = _get(app, f"/runs/{r['id']}/events?limit=1000")["items"]
        assert [e["event"] for e in events].count("done") == 1, r["id"]
        assert r["metrics"]["run_key"] == r["key"]
    [lr] = _get(app, f"/sweeps/{long['id']}/runs")["items"]
    wait_for(lambda: _attempts(app, lr["id"])[-1] == "cancelled", 30, 0.2, "the cancel")
    assert lr["status"] == "cancelled" and lr["metrics"] is None
    with sqlite3.connect(app.data_dir / "coordinator.db") as db:
        assert db.execute("SELECT count(*) FROM runs").fetchone()[0] == 4
        assert db.execute("SELECT count(*) FROM attempts WHERE status = 'running'")\
            .fetchone()[0] == 0


def test_a_restarted_coordinator_reattaches_to_a_ray_run(ray_app, ray_cluster):
    app = ray_app()
    # long enough to be still training after the close and the poll below on a fast machine
    # (40 epochs finished in between there)
    sweep = _post(app, "/sweeps", {"name": "reattach", "base": {**TINY, "epochs": 400}})
    run, token = wait_for(lambda: _training_run(app, sweep["id"]), 180, 0.2, "training")
    app.close(kill_workers=False)  # the coordinator goes; the run goes on on the cluster
    app.executor.close()
    from service.ray_executor import NAMESPACE, SUPERVISOR

    ray.init(address=ray_cluster.address, namespace=NAMESPACE, log_to_driver=False)
    sup = ray.get_actor(SUPERVISOR, namespace=NAMESPACE)
    assert ray.get(sup.poll.remote(token, 0))["result"] is None  # still running, unowned
    again = ray_app()
    assert again.dispatcher.stats["adopted"] == 1
    done = _wait(again, sweep["id"])
    assert done["status"] == "succeeded"
    r = _get(again, f"/runs/{run['id']}")
    assert r["attempts"] == 1 and _attempts(again, run["id"]) == ["succeeded"]
    # none lost, none twice across the restart: the run folder's events.jsonl holds every
    # event of the attempt once, in order; the stored ones are those but the heartbeats
    # (proof of life only: a run slower than heartbeat_s sends some, and they take a seq)
    on_disk = [json.loads(line) for line in (again.data_dir / "runs" / run["id"] /
                                             "events.jsonl").read_text().splitlines()]
    assert [e["seq"] for e in on_disk] == list(range(len(on_disk)))
    events = _get(again, f"/runs/{run['id']}/events?limit=1000")["items"]
    assert [e["seq"] for e in events] == [e["seq"] for e in on_disk
                                          if e["event"] != "heartbeat"]


def test_a_lost_node_sends_its_run_to_the_retry_path(ray_app, ray_cluster):
    app = ray_app(workers=1)
    sweep = _post(app, "/sweeps", {"name": "node-loss", "base": {**TINY, "epochs": 40}})
    run, token = wait_for(lambda: _training_run(app, sweep["id"]), 180, 0.2, "training")
    node_id = _where(app, token)["node"]
    [node] = [n for n in ray_cluster.worker_nodes if n.node_id == node_id]
    ray_cluster.remove_node(node, allow_graceful=False)
    try:
        done = _wait(app, sweep["id"])
        assert done["status"] == "succeeded", _get(app, f"/runs/{run['id']}")
        attempts = _attempts(app, run["id"])
        assert attempts[0] in ("lost", "crashed") and attempts[-1] == "succeeded"
        assert _get(app, f"/runs/{run['id']}")["attempts"] == 2
        retry = app.store.one("SELECT token FROM attempts WHERE run_id = ? AND number = 2",
                              (run["id"],))
        assert _where(app, retry["token"])["node"] != node_id  # on the node left
    finally:
        ray_cluster.add_node(**ray_cluster.workers_args)  # the next tests get two nodes


def test_a_silent_ray_task_is_cancelled_and_retried(ray_app):
    """The local workers' heartbeat rule covers Ray: a task that sends nothing (its worker
    stopped with SIGSTOP: no event, no heartbeat) for the timeout is cancelled
    (``ray.cancel(force=True)``) and goes to the retry path; a healthy one, beating, is not."""
    app = ray_app(workers=1, heartbeat_timeout_s=5)
    sweep = _post(app, "/sweeps", {"name": "silent", "base": {**TINY, "epochs": 40}})
    run, token = wait_for(lambda: _training_run(app, sweep["id"]), 180, 0.2, "training")
    pid = _where(app, token)["pid"]
    assert b"ray::" in Path(f"/proc/{pid}/cmdline").read_bytes()  # the test cluster's worker
    os.kill(pid, signal.SIGSTOP)
    try:
        done = _wait(app, sweep["id"])
    finally:  # never leave a stopped worker behind (only if it is still that Ray worker)
        with contextlib.suppress(OSError):
            if b"ray::" in Path(f"/proc/{pid}/cmdline").read_bytes():
                os.kill(pid, signal.SIGKILL)
    assert done["status"] == "succeeded", _get(app, f"/runs/{run['id']}")
    first, last = _get(app, f"/runs/{run['id']}")["attempt_list"]
    assert first["status"] == "crashed" and "sent nothing" in first["reason"], first
    assert last["status"] == "succeeded"
    heartbeats = [e for e in _get(app, f"/runs/{run['id']}/events?limit=1000")["items"]
                  if e["event"] == "heartbeat"]
    assert heartbeats == []  # proof of life only, never stored
    beats = [json.loads(line) for line in (app.data_dir / "runs" / run["id"] / "events.jsonl")
             .read_text().splitlines()]
    assert any(e["event"] == "heartbeat" for e in beats)  # they came through Ray
