"""``c3dm bench synthetic``: a thin front end over the one pipeline (RunSpecs, the worker)."""

import json
import subprocess
import sys

from c3dm.vocab import TASKS


def _c3dm(*args):
    return subprocess.run([sys.executable, "-m", "c3dm_cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_bench_synthetic_runs_runspecs_through_the_worker(tmp_path):
    r = _c3dm("bench", "synthetic", "--methods", "c3dm", "conv-mlp", "--train", "4",
              "--eval", "3", "--steps", "2", "--batch", "4", "--size", "32", "--json",
              "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["methods"]) == {"c3dm", "conv-mlp"}
    row = out["methods"]["c3dm"]
    for key in ("success", "pos_success", "yaw_success", "place_pos_success", "train_success",
                "median_pos_err_px", "median_yaw_err_deg", "train_seconds",
                "train_images_per_s", "infer_ms_per_action_batch1"):
        assert isinstance(row[key], float), key
    assert 0 <= row["success"] <= 1 and out["meta"]["eval_images"] == 3
    # each (method, seed) is a run folder like the coordinator's, on the task's seed splits
    spec = json.loads((tmp_path / "c3dm-s0" / "spec.json").read_text())
    assert spec["task"] == "synthetic" and spec["policy"]["preset"] is None
    assert spec["epochs"] == 2 and spec["eval_episodes"] == 3
    seeds = [json.loads(x)["seed"] for x in (tmp_path / "c3dm-s0" / "episodes.jsonl")
             .read_text().splitlines()]
    assert seeds == TASKS["synthetic"].splits.seeds("test", 0, 3)
    assert out["meta"]["settings"]["c3dm"]["yaw_noise"] == 3.0


def test_bench_synthetic_cli_help_and_bad_input():
    r = _c3dm("bench", "synthetic", "--help")
    assert r.returncode == 0 and "--quick" in r.stdout and "--json" in r.stdout
    r = _c3dm("bench", "synthetic", "--train", "0")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == "c3dm: error: --train must be >= 1, got 0"
    r = _c3dm("bench", "synthetic", "--methods", "transporter")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "Traceback" not in r.stderr
