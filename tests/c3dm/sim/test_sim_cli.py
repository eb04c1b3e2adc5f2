"""The CLI: bad input is one line and exit 2; small real runs print JSON."""

import json
import os
import subprocess
import sys

import pytest


def _run(*args):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run(
        [sys.executable, "-m", "c3dm_cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


@pytest.mark.parametrize(
    "args,valid",
    [
        (["sim", "check", "--task", "stack"], "valid tasks: place-red-in-green, sweeping-piles"),
        (
            ["sim", "check", "--task", "sweeping-piles", "--backend", "gazebo"],
            "valid backends: pybullet, mujoco",
        ),
        (
            [
                "demos",
                "--task",
                "place-red-in-green",
                "--distractors",
                "odd",
                "--n",
                "1",
                "--out",
                "x.mcap",
            ],
            "valid distractor sets: seen, unseen, mix, none",
        ),
        (["sim", "check", "--task", "place-red-in-green", "--seed", "-2"], "valid seeds"),
        (["bench", "sim", "--backend", "nope"], "valid backends"),
        (
            ["sim", "check", "--task", "hang-cup", "--distractors", "lots"],
            "valid distractor sets: seen, unseen, mix, none",
        ),
        (
            ["sim", "check", "--task", "sweeping-piles", "--distractors", "none"],
            "--distractors applies only to place-red-in-green, kitting-part, hang-cup",
        ),
        (["bench", "sim", "--task", "hang-mug"], "hang-cup, two-part-assembly"),
        (["sim", "tolerance", "--task", "sweeping-piles", "--stage", "pick", "--axis", "y",
          "--offsets-mm", "4"], "applies to the pick-and-place tasks: place-red-in-green, "),
        (["sim", "tolerance", "--task", "hang-cup", "--stage", "lift", "--axis", "y",
          "--offsets-mm", "4"], "valid stages: pick, place"),
        (["sim", "tolerance", "--task", "hang-cup", "--stage", "pick", "--axis", "w",
          "--offsets-mm", "4"], "valid axes: x, y, z, up"),
        (["sim", "tolerance", "--task", "hang-cup", "--stage", "pick", "--axis", "y",
          "--offsets-mm", "4,-1"], "invalid --offsets-mm '4,-1'"),
        (["bench", "sim-gap", "--tasks", "kitting-part,synthetic"], "valid tasks: place-red"),
        (["bench", "sim-gap", "--noise", "none"], "valid depth noise models: camera"),
        (["bench", "sim-gap", "--episodes", "0"], "valid episode counts: integers >= 1"),
    ],
)
def test_bad_input_one_line_exit_2(args, valid):
    r = _run(*args)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and "build time" not in ln]
    assert len(lines) == 1 and valid in lines[0] and "Traceback" not in r.stderr


def test_check_demos_and_bench_json(tmp_path):
    r = _run(
        "sim",
        "check",
        "--task",
        "place-red-in-green",
        "--backend",
        "mujoco",
        "--episodes",
        "2",
        "--image-size",
        "16",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["success_rate"] == 1.0 and res["episodes"] == 2
    out = tmp_path / "d.mcap"
    r = _run(
        "demos",
        "--task",
        "place-red-in-green",
        "--backend",
        "pybullet",
        "--n",
        "1",
        "--image-size",
        "16",
        "--out",
        str(out),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["successful_episodes"] == 1 and out.is_file()
    r = _run(
        "bench", "sim", "--task", "place-red-in-green", "--episodes", "1", "--frames", "2", "--json"
    )
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["results"]
    assert {row["backend"] for row in rows} == {"pybullet", "mujoco"}
    assert all(row["frames_per_s_high"] > 0 and row["oracle_episodes_per_s"] > 0 for row in rows)


def test_bench_sim_gap_json():
    r = _run("bench", "sim-gap", "--tasks", "kitting-part", "--episodes", "1", "--image-size",
             "32", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["episodes"] == 1 and list(res["tasks"]) == ["kitting-part"]
    t = res["tasks"]["kitting-part"]
    assert set(t) == {"pybullet_vs_mujoco", "noise_camera", "seeds"}
    sims, noise = t["pybullet_vs_mujoco"], t["noise_camera"]
    assert sims["poses"]["initial_poses_equal"] is True  # one scene, sampled once per seed
    for view in ("depth", "depth_hr"):
        for part in (sims[view], sims[view]["edge"], sims[view]["flat"], noise[view]):
            assert {"median_mm", "p95_mm", "frac_gt_1mm", "frac_gt_5mm"} <= set(part)
        assert sims[view]["pixels"] == sims[view]["edge"]["pixels"] + sims[view]["flat"][
            "pixels"]
        assert 0 < sims[view]["edge_fraction"] < 0.5
    assert noise["backend"] == "pybullet" and noise["depth_hr"]["hole_fraction"] > 0


def test_mujoco_renders_without_mujoco_gl_in_the_environment():
    """A coordinator started without ``MUJOCO_GL`` (``c3dm serve`` by hand, not ``make
    serve``) used to fail every MuJoCo evaluation at its first render; the backend now picks
    the headless EGL platform itself unless told otherwise."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = ("from c3dm.sim.env import SimEnv; e = SimEnv(task='place-red-in-green', "
            "backend='mujoco'); obs, _ = e.reset(seed=0); print(obs['image_hr'].shape, "
            "int(obs['image_hr'].max() > 0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["(256,", "256,", "3)", "1"]


def test_tolerance_measures_the_paper_assembly_with_the_oracle():
    """``docs/tasks.md``'s measured tolerance, one seed: two-part-assembly's paper form holds
    the place 4 mm off along the closing axis at both signs, not +8 mm."""
    r = _run("sim", "tolerance", "--task", "two-part-assembly", "--form", "paper",
             "--distractors", "none", "--stage", "place", "--axis", "y", "--offsets-mm", "8,4",
             "--episodes", "1", "--seed", "7", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["passes"] == {"-0.0080": 1, "-0.0040": 1, "+0.0040": 1, "+0.0080": 0}
    assert res["tolerance_m"] == pytest.approx(0.004) and res["fails_m"] == pytest.approx(0.008)
    assert res["options"]["form"] == "paper" and res["seeds"] == [7]
