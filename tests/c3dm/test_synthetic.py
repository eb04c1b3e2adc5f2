import json
import subprocess
import sys

import numpy as np

from c3dm.synthetic import RED, make_demos, score


def test_same_seed_same_scene_and_disjoint_seeds_differ():
    a, b = make_demos([3, 4], size=32), make_demos([3, 4], size=32)
    assert np.array_equal(a.image_hr, b.image_hr) and np.array_equal(a.action, b.action)
    assert not np.array_equal(a.image_hr[0], a.image_hr[1])


def test_label_is_where_the_red_t_is():
    demos = make_demos(range(10), size=64)
    for hr, action in zip(demos.image_hr, demos.action, strict=True):
        u, v = demos.frame.world_to_pixel(action[:2], hr=True)
        r = 8
        patch = hr[int(v) - r:int(v) + r, int(u) - r:int(u) + r].astype(int)
        red = np.abs(patch - np.array(RED)).sum(-1) < 60
        ys, xs = np.nonzero(red)
        assert len(xs) > 20
        # the T's bounding-box centre is the label (within a high-res pixel or two)
        cx, cy = (xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2
        assert abs(cx - r - (u - int(u))) < 2.5 and abs(cy - r - (v - int(v))) < 2.5


def test_score_counts_position_and_wrapped_yaw():
    demos = make_demos(range(3), size=32)
    pred = demos.action.copy()
    pred[0, 0] += 0.05  # 2.5 % of the side: position fails
    pred[1, 3] += np.radians(20)  # yaw fails
    pred[2, 3] = pred[2, 3] + 2 * np.pi - np.radians(5)  # wraps round: yaw passes
    s = score(demos.space, demos.space.wrap(pred), demos.action)
    assert s["pos_ok"].tolist() == [False, True, True]
    assert s["yaw_ok"].tolist() == [True, False, True]
    assert s["success"].tolist() == [False, False, True]


def _c3dm(*args):
    return subprocess.run([sys.executable, "-m", "c3dm.cli", *args], capture_output=True,
                          text=True, timeout=600)


def test_bench_synthetic_cli_runs_end_to_end():
    r = _c3dm("bench", "synthetic", "--methods", "c3dm", "conv-mlp", "--train", "4",
              "--eval", "3", "--steps", "2", "--batch", "4", "--size", "32", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["methods"]) == {"c3dm", "conv-mlp"}
    row = out["methods"]["c3dm"]
    for key in ("success", "pos_success", "yaw_success", "median_pos_err_px",
                "median_yaw_err_deg", "train_seconds", "train_images_per_s",
                "infer_ms_per_action"):
        assert isinstance(row[key], float)
    assert 0 <= row["success"] <= 1 and out["meta"]["eval_images"] == 3


def test_bench_synthetic_cli_help_and_bad_input():
    r = _c3dm("bench", "synthetic", "--help")
    assert r.returncode == 0 and "--quick" in r.stdout and "--json" in r.stdout
    r = _c3dm("bench", "synthetic", "--train", "0")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == "c3dm: error: --train must be >= 1, got 0"
    r = _c3dm("bench", "synthetic", "--methods", "transporter")
    assert r.returncode == 2 and "invalid choice" in r.stderr and "Traceback" not in r.stderr
