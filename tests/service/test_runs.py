"""Real sweeps: a coordinator subprocess, real worker processes running tiny synthetic runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from svc_helpers import TINY, wait_for

from service.executor import same_process

pytestmark = pytest.mark.slow


def _sweep(name: str, epochs: int = 5, **extra) -> dict:
    return {"name": name, "base": {**TINY, "epochs": epochs}, **extra}


def _running_attempt(srv, run_id: str, min_epoch: int = 1):
    """The run's live attempt once it is training past ``min_epoch``, else None."""
    run = srv.get(f"/runs/{run_id}")
    prog = run["progress"] or {}
    if run["status"] != "running" or prog.get("stage") != "train" \
            or prog.get("epoch", 0) < min_epoch:
        return None
    live = [a for a in run["attempt_list"] if a["status"] == "running" and a["pid"]]
    return live[-1] if live else None


def _events(srv, run_id: str) -> list[dict]:
    return srv.get(f"/runs/{run_id}/events?limit=1000")["items"]


def _model_done(srv, run_id: str) -> float:
    """When the run's training ended (its ``stage`` event ``train``: ``done``)."""
    return next(e["t"] for e in _events(srv, run_id) if e.get("event") == "stage"
                and e.get("stage") == "train" and e.get("status") == "done")


def test_sweep_completes_duplicates_are_reused_and_cli_waits(server, tmp_path):
    srv = server(workers=2)
    body = _sweep("grid", grid={"method": ["c3dm", "conv-mlp"], "drift": [True, False]})
    _, _, first = srv.post("/sweeps", body, expect=201)
    assert first["runs_total"] == 3  # conv-mlp x drift collapses into one run
    spec_file = tmp_path / "sweep.json"
    spec_file.write_text(json.dumps(body))
    # the same sweep again while the first is still running: its runs must not run twice
    out = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "submit", str(spec_file),
                          "--wait", "--json", "--server", srv.base], capture_output=True,
                         text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    second = json.loads(out.stdout)
    assert second["status"] == "succeeded" and second["counts"]["succeeded"] == 3
    assert "runs" in out.stderr and "ETA" in out.stderr  # the progress bar
    done = srv.wait_sweep(first["id"])
    assert done["status"] == "succeeded" and done["progress"] == 1.0 and done["eta_s"] == 0
    originals = {r["key"]: r for r in srv.runs(first["id"])}
    for r in originals.values():
        assert r["status"] == "succeeded" and r["attempts"] == 1
        assert r["metrics"]["run_key"] == r["key"]
        assert [e["event"] for e in _events(srv, r["id"])].count("done") == 1
        full = srv.get(f"/runs/{r['id']}")
        assert f"/runs/{r['id']}/artifacts/metrics.json" in full["artifacts"]
        metrics = srv.get(f"/runs/{r['id']}/artifacts/metrics.json")
        assert metrics["run_key"] == r["key"]
        assert b"torch threads: 1" in srv.get(f"/runs/{r['id']}/log")
    for r in srv.runs(second["id"]):  # linked at dispatch time, never started
        assert r["reused_from"] == originals[r["key"]]["id"] and r["attempts"] == 0
    _, _, third = srv.post("/sweeps", body, expect=201)  # linked at submission
    assert (third["runs_new"], third["runs_reused"], third["status"]) == (0, 3, "succeeded")
    reused = srv.runs(third["id"])[0]
    assert srv.get(f"/runs/{reused['id']}/artifacts/spec.json")["seed"] == 0
    status = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "status", third["id"],
                             "--server", srv.base], capture_output=True, text=True, timeout=60)
    assert status.returncode == 0 and "succeeded" in status.stdout
    listed = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "list", "--limit", "2",
                             "--server", srv.base], capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0, listed.stderr
    lines = listed.stdout.splitlines()  # newest first, then the hint that there are more
    assert [ln.split()[0] for ln in lines[:2]] == [third["id"], second["id"]], lines
    assert "3 runs (3 reused)" in lines[0] and "--limit 4" in lines[2], lines
    _, _, forced = srv.post("/sweeps", {**body, "force": True}, expect=201)
    assert forced["runs_new"] == 3
    srv.post(f"/sweeps/{forced['id']}/cancel", expect=200)


def test_cancel_kills_the_process_group_and_retry_requeues(server):
    srv = server(workers=1)
    _, _, sweep = srv.post("/sweeps", _sweep("cancel", epochs=2000), expect=201)
    run_id = srv.runs(sweep["id"])[0]["id"]
    attempt = wait_for(lambda: _running_attempt(srv, run_id), 60, 0.1, "training")
    s = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "cancel", sweep["id"],
                        "--server", srv.base], capture_output=True, text=True, timeout=60)
    assert s.returncode == 0 and "cancelled" in s.stdout, s.stderr
    wait_for(lambda: not same_process(attempt["pid"], attempt["proc_start"]), 5, 0.05,
             "the worker to die")
    run = wait_for(lambda: (r := srv.get(f"/runs/{run_id}"))["attempt_list"][0]["status"]
                   == "cancelled" and r, 10, 0.1, "the attempt to be recorded")
    assert run["status"] == "cancelled" and run["error"]["code"] == "cancelled"
    assert srv.get(f"/sweeps/{sweep['id']}")["status"] == "cancelled"
    again = srv.post(f"/sweeps/{sweep['id']}/retry", expect=200)[2]
    assert again["counts"]["cancelled"] == 0 and again["status"] in ("queued", "running")
    second = wait_for(lambda: _running_attempt(srv, run_id), 60, 0.1, "the retried run")
    assert second["number"] == 2
    # cancel and retry at once, before the worker is reaped: one attempt at a time still
    srv.post(f"/sweeps/{sweep['id']}/cancel", expect=200)
    srv.post(f"/sweeps/{sweep['id']}/retry", expect=200)
    third = wait_for(lambda: _running_attempt(srv, run_id), 60, 0.1, "the third attempt")
    assert third["number"] == 3
    assert not same_process(second["pid"], second["proc_start"])
    run = srv.get(f"/runs/{run_id}")
    assert [a["status"] for a in run["attempt_list"]] == ["cancelled", "cancelled", "running"]
    srv.post(f"/sweeps/{sweep['id']}/cancel", expect=200)
    wait_for(lambda: not same_process(third["pid"], third["proc_start"]), 5, 0.05,
             "the last worker to die")


def test_worker_killed_with_sigkill_is_retried_and_resumes(server):
    srv = server(workers=1)
    _, _, sweep = srv.post("/sweeps", _sweep("kill-worker", epochs=30), expect=201)
    run_id = srv.runs(sweep["id"])[0]["id"]
    attempt = wait_for(lambda: _running_attempt(srv, run_id, min_epoch=4), 90, 0.05,
                       "training past a checkpoint")
    assert same_process(attempt["pid"], attempt["proc_start"])
    os.kill(attempt["pid"], signal.SIGKILL)  # exactly the worker this sweep started
    done = srv.wait_sweep(sweep["id"], 120)
    assert done["status"] == "succeeded"
    run = srv.get(f"/runs/{run_id}")
    assert [a["status"] for a in run["attempt_list"]] == ["crashed", "succeeded"]
    assert run["attempt_list"][0]["exit_code"] == -signal.SIGKILL
    assert run["attempts"] == 2 and run["metrics"]["run_key"] == run["key"]
    assert run["metrics"]["episodes"] == TINY["eval_episodes"]
    assert b"resumed training from epoch" in srv.get(f"/runs/{run_id}/log")
    # the resumed training continued the first attempt's: every epoch once, in order
    train = srv.get(f"/runs/{run_id}/artifacts/train.jsonl").decode().splitlines()
    assert [json.loads(line)["epoch"] for line in train] == list(range(1, 31))


def test_coordinator_killed_with_sigkill_restarts_and_finishes(server, tmp_path):
    data = tmp_path / "data"
    srv = server(workers=1, data_dir=data)
    body = _sweep("kill-coordinator", epochs=25, grid={"demos": [4, 5]})
    _, _, sweep = srv.post("/sweeps", body, expect=201)
    runs = srv.runs(sweep["id"])
    assert len(runs) == 2
    live = wait_for(lambda: _running_attempt(srv, runs[0]["id"], 3), 90, 0.05, "training")
    srv.kill9()
    assert same_process(live["pid"], live["proc_start"])  # the worker outlives it
    srv2 = server(workers=1, data_dir=data)  # a new coordinator on the same data folder
    done = srv2.wait_sweep(sweep["id"], 150)
    assert done["status"] == "succeeded" and done["counts"]["succeeded"] == 2
    for r in srv2.runs(sweep["id"]):
        full = srv2.get(f"/runs/{r['id']}")
        statuses = [a["status"] for a in full["attempt_list"]]
        assert statuses.count("succeeded") == 1, statuses  # exactly one result per run
        assert r["metrics"]["run_key"] == r["key"]
        assert [e["event"] for e in _events(srv2, r["id"])].count("done") == 1
    first = srv2.get(f"/runs/{runs[0]['id']}")
    assert first["attempt_list"][0]["pid"] == live["pid"]  # adopted, not started again
    assert first["attempts"] == 1
    metrics = srv2.get("/metrics").decode()
    assert "c3dm_worker_adopted_total" in metrics


def test_a_run_interrupted_by_a_shutdown_resumes_first_after_the_restart(server, tmp_path):
    """SIGTERM re-queues the running run; it was not a failure, so it keeps its place ahead
    of the runs queued behind it and resumes from its checkpoint."""
    data = tmp_path / "data"
    srv = server(workers=1, data_dir=data)
    _, _, sweep = srv.post("/sweeps", _sweep("shutdown", epochs=25, grid={"demos": [4, 5]}),
                           expect=201)
    first, second = srv.runs(sweep["id"])
    wait_for(lambda: _running_attempt(srv, first["id"], 3), 90, 0.05, "training")
    srv.stop()
    srv2 = server(workers=1, data_dir=data)
    srv2.wait_sweep(sweep["id"], 150)
    resumed = srv2.get(f"/runs/{first['id']}")["attempt_list"]
    behind = srv2.get(f"/runs/{second['id']}")["attempt_list"]
    assert [a["status"] for a in resumed][-1] == "succeeded" and len(resumed) == 2
    assert resumed[1]["started_at"] < behind[0]["started_at"]


def test_time_limit_stops_the_run(server):
    srv = server(workers=1)
    _, _, sweep = srv.post("/sweeps", _sweep("slow", epochs=2000, time_limit_s=4), expect=201)
    done = srv.wait_sweep(sweep["id"], 60)
    assert done["status"] == "failed"
    run = srv.runs(sweep["id"])[0]
    assert run["error"]["code"] == "time_limit"
    full = srv.get(f"/runs/{run['id']}")
    attempt = full["attempt_list"][0]
    assert attempt["status"] == "timeout" and len(full["attempt_list"]) == 1
    assert not same_process(attempt["pid"], attempt["proc_start"])


def test_a_forced_rerun_recomputes_its_stages_and_replaces_the_cache(server):
    """``force``: real workers run demos, training and evaluation again instead of reading
    the stage cache; each stage the forced sweep's runs share is computed once, afresh; the
    fresh entries replace the old ones, and the earlier run's folder keeps its own files."""
    srv = server(workers=2)
    _, _, first = srv.post("/sweeps", _sweep("once"), expect=201)
    srv.wait_sweep(first["id"])
    [old] = srv.runs(first["id"])
    keys = old["metrics"]["cache_keys"]
    model = srv.data_dir / "cache" / "models" / keys["model"] / "model.pt"
    before = model.stat()
    old_dir = srv.data_dir / "runs" / old["id"]
    old_metrics = (old_dir / "metrics.json").read_text()
    # the same run forced, and an evaluation-only variant beside it: one training, afresh
    _, _, forced = srv.post("/sweeps", _sweep("forced", grid={"timesteps": [1, 3]},
                                              force=True), expect=201)
    assert forced["runs_new"] == 2 and forced["runs_reused"] == 0
    assert srv.wait_sweep(forced["id"])["status"] == "succeeded"
    runs = {r["spec"]["timesteps"]: r for r in srv.runs(forced["id"])}
    assert runs[1]["key"] == old["key"] and runs[1]["reused_from"] is None
    for r in runs.values():  # the run row records it: forced, every stage since its creation
        m = r["metrics"]
        assert r["force"] and r["attempts"] == 1 and not m["evaluation_reused"]
        assert m["fresh_after"] == forced["created_at"] > before.st_mtime
    assert sorted(r["metrics"]["model_reused"] for r in runs.values()) == [False, True]
    assert sorted(r["metrics"]["demos_reused"] for r in runs.values()) == [False, True]
    trained = [r for r in runs.values() if not r["metrics"]["model_reused"]]
    statuses = [(e["stage"], e["status"]) for e in _events(srv, trained[0]["id"])
                if e["event"] == "stage"]
    assert ("demos", "start") in statuses and ("train", "start") in statuses
    assert ("train", "done") in statuses and ("eval", "done") in statuses
    assert not [s for s in statuses if s[1] == "cached"]
    after = model.stat()  # the fresh model replaced the cached one
    assert after.st_ino != before.st_ino and after.st_mtime > before.st_mtime
    assert (old_dir / "metrics.json").read_text() == old_metrics
    assert (old_dir / "train.jsonl").stat().st_size > 0  # its hard links outlive the entry
    # an unforced sweep reuses the fresh result: linked at submission, nothing runs
    _, _, later = srv.post("/sweeps", _sweep("later"), expect=201)
    assert (later["runs_new"], later["runs_reused"]) == (0, 1)


def test_one_run_cancelled_the_sweep_goes_on(server):
    """``POST /runs/{id}/cancel`` (and ``c3dm sweep cancel run_...``) kills one running run
    and drops a queued one; the sweep's other runs go on; a finished run cannot be cancelled;
    the sweep's retry re-queues the cancelled runs."""
    srv = server(workers=1)
    _, _, sweep = srv.post("/sweeps", {**_sweep("one-run", epochs=2000), "seeds": [0, 1, 2]},
                           expect=201)
    first, second, third = (r["id"] for r in srv.runs(sweep["id"]))
    attempt = wait_for(lambda: _running_attempt(srv, first), 60, 0.1, "training")
    s = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "cancel", first,
                        "--server", srv.base], capture_output=True, text=True, timeout=60)
    assert s.returncode == 0 and f"{first}: cancelled" in s.stdout, s.stderr
    wait_for(lambda: not same_process(attempt["pid"], attempt["proc_start"]), 5, 0.05,
             "the worker to die")
    queued = srv.post(f"/runs/{third}/cancel", expect=200)[2]
    assert queued["status"] == "cancelled" and queued["error"]["code"] == "cancelled"
    nxt = wait_for(lambda: _running_attempt(srv, second), 60, 0.1, "the next run")
    assert nxt["number"] == 1  # the sweep went on with its remaining run
    counts = srv.get(f"/sweeps/{sweep['id']}")["counts"]
    assert (counts["cancelled"], counts["running"]) == (2, 1)
    again = srv.post(f"/runs/{third}/cancel", expect=409)[2]
    assert again["error"]["code"] == "not_cancellable" and "cancelled" in again["error"]["message"]
    srv.post("/runs/run_000000000000/cancel", expect=404)
    retried = srv.post(f"/sweeps/{sweep['id']}/retry", expect=200)[2]
    assert retried["counts"]["cancelled"] == 0
    srv.post(f"/sweeps/{sweep['id']}/cancel", expect=200)
    wait_for(lambda: not same_process(nxt["pid"], nxt["proc_start"]), 5, 0.05,
             "the last worker to die")


def test_a_sweep_of_higher_priority_starts_before_the_runs_queued_ahead_of_it(server):
    """One worker: while the first run trains, a later sweep posted at priority 5 and one
    raised to 9 afterwards (``c3dm sweep priority``) start before the first sweep's other
    runs, the higher first; equal priorities keep the order queued."""
    srv = server(workers=1)
    _, _, first = srv.post("/sweeps", _sweep("first", epochs=25, grid={"demos": [4, 5, 6]}),
                           expect=201)
    head = srv.runs(first["id"])[0]
    wait_for(lambda: _running_attempt(srv, head["id"]), 90, 0.05, "training")
    _, _, urgent = srv.post("/sweeps", _sweep("urgent", grid={"demos": [7]}, priority=5),
                            expect=201)
    _, _, later = srv.post("/sweeps", _sweep("later", grid={"demos": [8]}), expect=201)
    out = subprocess.run([sys.executable, "-m", "c3dm_cli", "sweep", "priority", later["id"],
                          "9", "--server", srv.base], capture_output=True, text=True,
                         env={**os.environ, **srv.env}, timeout=60)
    assert out.returncode == 0 and "priority 9" in out.stdout, out.stderr
    for sweep in (first, urgent, later):
        srv.wait_sweep(sweep["id"], 240)
    started = {r["spec"]["demos"]: srv.get(f"/runs/{r['id']}")["attempt_list"][0]["started_at"]
               for s in (first, urgent, later) for r in srv.runs(s["id"])}
    assert sorted(started, key=started.get) == [4, 8, 7, 5, 6]


def test_a_run_whose_model_is_training_elsewhere_gives_its_slot_to_the_next(server):
    """Two workers: a sweep evaluates one model two ways (``eval_episodes`` 2 and 3: one
    training), posted before a second sweep's run on other demonstrations. While the model
    trains, the second evaluation does not take the free slot to wait on the cache's lock
    (it starts once the model is in the cache, and reuses it); the other sweep's run does."""
    srv = server(workers=2)
    _, _, shared = srv.post("/sweeps", _sweep("shared", epochs=25,
                                              grid={"eval_episodes": [2, 3]}), expect=201)
    _, _, other = srv.post("/sweeps", _sweep("other", grid={"demos": [7]}), expect=201)
    for sweep in (shared, other):
        srv.wait_sweep(sweep["id"], 240)
    runs = {r["spec"]["eval_episodes"]: srv.get(f"/runs/{r['id']}")
            for r in srv.runs(shared["id"])}
    alone = srv.get(f"/runs/{srv.runs(other['id'])[0]['id']}")

    def started(run):
        return run["attempt_list"][0]["started_at"]

    assert started(runs[2]) < started(alone) < started(runs[3])
    assert started(runs[3]) >= _model_done(srv, runs[2]["id"])
    train = [e for e in _events(srv, runs[3]["id"])
             if e.get("event") == "stage" and e.get("stage") == "train"]
    assert [e["status"] for e in train] == ["cached"], train
