"""``c3dm bench speed``: the JSON shape the speed issue asks for, from real training steps."""

import json
import subprocess
import sys


def _c3dm(*args):
    return subprocess.run([sys.executable, "-m", "c3dm_cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_bench_speed_prints_train_inference_and_share_per_method_and_precision():
    r = _c3dm("bench", "speed", "--methods", "conv-mlp", "--rounds", "1", "--steps", "1",
              "--timesteps", "2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["peak"]["fp32_matmul_gflop_per_s"] > 0
    for precision in ("fp32", "bf16"):
        train = out["train"]["conv-mlp"][precision]
        assert train["images_per_s"] > 0 and train["gflop_per_image"] > 0
        assert 0 < train["fraction_of_peak"] < 10
        infer = out["inference"]["conv-mlp"][precision]
        assert infer["ms_batch1"] > 0 and infer["ms_batch50"] > 0
        assert out["evaluation_share"]["conv-mlp"][precision] > 0


def test_bench_speed_help_and_bad_input():
    r = _c3dm("bench", "speed", "--help")
    assert r.returncode == 0 and "--precision" in r.stdout and "fraction" in r.stdout
    r = _c3dm("bench", "speed", "--rounds", "0")
    assert r.returncode == 2 and "--rounds must be >= 1" in r.stderr and "Traceback" not in r.stderr
