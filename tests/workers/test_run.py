"""``c3dm run`` end to end, as a user runs it: a real subprocess, real training, real files."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

TINY = {"task": "synthetic", "method": "c3dm", "demos": 6, "epochs": 12, "batch_size": 6,
        "eval_episodes": 4, "image_size": 32, "encoder_width": 8, "timesteps": 4}
ENV = {**os.environ, "C3DM_THREADS": "1", "MUJOCO_GL": "egl"}


def c3dm_run(tmp: Path, spec: dict, out: str, *extra: str, check: bool = True):
    path = tmp / f"{out}.json"
    path.write_text(json.dumps(spec))
    proc = subprocess.run([sys.executable, "-m", "c3dm_cli", "run", str(path), "--out",
                           str(tmp / out), "--cache", str(tmp / "cache"), *extra],
                          capture_output=True, text=True, env=ENV, timeout=600)
    if check:
        assert proc.returncode == 0, proc.stderr
    events = [json.loads(line) for line in proc.stdout.splitlines()]
    return proc, events


def stage_status(events, stage):
    return [e["status"] for e in events if e["event"] == "stage" and e["stage"] == stage]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runs")
    proc, events = c3dm_run(tmp, TINY, "a")
    return tmp, proc, events


def test_a_run_writes_its_folder_and_reports_progress(first_run):
    tmp, proc, events = first_run
    out = tmp / "a"
    for name in ("spec.json", "metrics.json", "episodes.jsonl", "train.jsonl", "log.txt",
                 "fixation.rrd", "fixation.png", "rollouts.mcap"):
        assert (out / name).is_file(), name
    assert json.loads((out / "spec.json").read_text())["timesteps"] == 4
    m = json.loads((out / "metrics.json").read_text())
    lo, hi = m["success_ci95"]
    assert 0 <= lo <= m["success_rate"] <= hi <= 1 and m["episodes"] == 4
    for key in ("mean_reward", "pick_pos_err_cm", "pick_rot_err_deg", "place_pos_err_cm",
                "place_rot_err_deg", "infer_ms_per_action", "train_seconds", "final_loss"):
        assert np.isfinite(m[key]), key
    assert set(m["cache_keys"]) == {"demos", "model", "eval"}
    rows = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and {"seed", "success", "reward", "pick_pos_err_cm"} <= set(rows[0])
    epochs = [json.loads(x)["epoch"] for x in (out / "train.jsonl").read_text().splitlines()]
    assert epochs == list(range(1, 13))
    # progress: stages in order, every epoch and episode, then done
    train = [e for e in events if e["event"] == "progress" and e["stage"] == "train"]
    assert [e["epoch"] for e in train] == list(range(1, 13)) and train[0]["epochs"] == 12
    evals = [e for e in events if e["event"] == "progress" and e["stage"] == "eval"]
    assert [e["episode"] for e in evals] == [1, 2, 3, 4]
    assert events[-1]["event"] == "done" and events[-1]["metrics"]["success_rate"] == \
        m["success_rate"]
    assert "success" in proc.stderr


def test_fixation_trace_reads_back_and_the_window_shrinks_around_the_fixation(first_run):
    from rerun.chunk import RrdReader

    tmp, _, _ = first_run
    chunks = list(RrdReader(tmp / "a" / "fixation.rrd").stream().to_chunks())
    paths = {c.entity_path for c in chunks}
    for chain in ("pick", "place"):
        assert f"/episode_0/step_0/{chain}/view" in paths
        windows = [c.to_record_batch() for c in chunks
                   if c.entity_path == f"/episode_0/step_0/global/{chain}/window"]
        fix = [c.to_record_batch() for c in chunks
               if c.entity_path == f"/episode_0/step_0/global/{chain}/fixation"]
        steps = [s for b in windows for s in b.column("denoise_step").to_pylist()]
        half = [h[0][0] for b in windows for h in b.column("Boxes2D:half_sizes").to_pylist()]
        centre = [c[0] for b in windows for c in b.column("Boxes2D:centers").to_pylist()]
        point = [p[0] for b in fix for p in b.column("Points2D:positions").to_pylist()]
        assert steps == [0, 1, 2, 3]
        assert all(a > b for a, b in zip(half, half[1:], strict=False))  # shrinking
        for h, c, p in zip(half, centre, point, strict=True):  # around the fixation point
            assert abs(p[0] - c[0]) <= h + 1e-3 and abs(p[1] - c[1]) <= h + 1e-3
    assert "/episode_2/step_0/global" in paths and "/episode_3/step_0/global" not in paths
    png = cv2.imread(str(tmp / "a" / "fixation.png"))
    assert png is not None and png.shape[1] > 4 * png.shape[0] // 2  # 1 + 4 panels a row


def test_changing_only_timesteps_reuses_the_model(first_run):
    tmp, _, _ = first_run
    _, events = c3dm_run(tmp, {**TINY, "timesteps": 2}, "b")
    m = json.loads((tmp / "b" / "metrics.json").read_text())
    first = json.loads((tmp / "a" / "metrics.json").read_text())
    assert stage_status(events, "train") == ["cached"] and m["model_reused"]
    assert m["cache_keys"]["model"] == first["cache_keys"]["model"]
    assert m["cache_keys"]["eval"] != first["cache_keys"]["eval"]
    assert not [e for e in events if e["event"] == "progress" and e["stage"] == "train"]
    # the same spec again, into another folder: the evaluation itself is reused
    _, events = c3dm_run(tmp, TINY, "c")
    assert stage_status(events, "eval") == ["cached"]
    assert json.loads((tmp / "c" / "metrics.json").read_text())["success_rate"] == \
        first["success_rate"]


def test_a_run_killed_in_training_resumes_from_its_checkpoint(tmp_path):
    spec = {**TINY, "epochs": 400, "eval_episodes": 1}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(spec))
    cmd = [sys.executable, "-m", "c3dm_cli", "run", str(path), "--out", str(tmp_path / "r"),
           "--cache", str(tmp_path / "cache")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=ENV)
    killed_at = None
    deadline = time.time() + 300
    for line in proc.stdout:
        ev = json.loads(line)
        if ev["event"] == "progress" and ev["stage"] == "train" and ev["epoch"] >= 50:
            killed_at = ev["epoch"]
            os.kill(proc.pid, signal.SIGKILL)
            break
        assert time.time() < deadline
    proc.wait(30)
    assert killed_at is not None and proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "r" / "metrics.json").exists()
    done = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert done.returncode == 0, done.stderr
    events = [json.loads(x) for x in done.stdout.splitlines()]
    resumed = [e for e in events if e["event"] == "stage" and e.get("status") == "resumed"]
    # checkpoints every 20 epochs: the last one at or after epoch 40
    assert resumed and resumed[0]["epoch"] >= 40 and resumed[0]["epoch"] % 20 == 0
    first = [e["epoch"] for e in events if e["event"] == "progress" and e["stage"] == "train"]
    assert first[0] == resumed[0]["epoch"] + 1
    rows = (tmp_path / "r" / "train.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in rows] == list(range(1, 401))


def test_a_tiny_run_on_a_simulated_task(tmp_path):
    spec = {"task": "place-red-in-green", "method": "conv-mlp", "demos": 2, "epochs": 2,
            "batch_size": 2, "eval_episodes": 2, "image_size": 32, "encoder_width": 4}
    _, events = c3dm_run(tmp_path, spec, "sim")
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["episodes"] == 2 and m["demos_used"] == 2
    assert stage_status(events, "demos") == ["start", "done"]
    from mcap.reader import make_reader

    with open(tmp_path / "sim" / "rollouts.mcap", "rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
    assert topics.count("/c3dm/demo") == 2 and topics.count("/camera/rgb") == 2
    # the demonstrations are cached: a second method on the same demos records none
    _, events = c3dm_run(tmp_path, {**spec, "method": "ibc"}, "sim2")
    assert stage_status(events, "demos") == ["cached"]


def test_bad_spec_is_one_line_naming_the_field(tmp_path):
    proc, events = c3dm_run(tmp_path, {**TINY, "constrain": "mask", "method": "ibc"}, "bad",
                            check=False)
    assert proc.returncode == 2 and "constrain" in proc.stderr and "Traceback" not in proc.stderr
    # stdout is not a terminal: the reason is an event too, the one a coordinator reads
    [error] = events
    assert error["event"] == "error" and error["reason"] == "invalid_spec", error
    assert "constrain" in error["message"]
    assert not (tmp_path / "bad").exists()


def test_an_inference_only_setting_reuses_the_model_and_evaluates_with_its_value(tmp_path):
    """IBC's search (``samples``, ``iters``, ...) is inference-only: a run that changes only
    it trains nothing, and its evaluation runs with its own value, not the trainer's."""
    ibc = {**{k: v for k, v in TINY.items() if k != "timesteps"}, "method": "ibc",
           "policy": {"samples": 16, "negatives": 8}}
    c3dm_run(tmp_path, ibc, "a")
    _, events = c3dm_run(tmp_path, {**ibc, "policy": {"samples": 64, "iters": 1,
                                                     "negatives": 8}}, "b")
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in "ab")
    assert stage_status(events, "train") == ["cached"] and b["model_reused"]
    assert a["cache_keys"]["model"] == b["cache_keys"]["model"]
    assert a["cache_keys"]["eval"] != b["cache_keys"]["eval"] and not b["evaluation_reused"]
    spec = json.loads((tmp_path / "b" / "spec.json").read_text())
    assert (spec["policy"]["samples"], spec["policy"]["iters"]) == (64, 1)
