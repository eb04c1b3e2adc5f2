"""Speed work changes nothing a task computes: the oracle's actions, scores, successes and
observations for fixed seeds match the record made from main before it (``oracle_trace.py``);
the named options (``views``, ``physics="fast"``) do what they say; ``c3dm.sim.read_demos``
passes ``observation`` on."""

import json
from pathlib import Path

import numpy as np
import pytest
from oracle_trace import compare, trace_episode

from c3dm.sim import read_demos
from c3dm.sim.bench import bench_one
from c3dm.sim.demos import DemoWriter
from c3dm.sim.env import VIEWS, SimEnv
from c3dm.sim.tasks import make_task

FIXTURE = Path(__file__).parent / "fixtures" / "oracle_traces.json"
# (task, options, seeds) replayed here; `python tests/c3dm/sim/oracle_trace.py check` replays all
SUBSET = [
    ("place-red-in-green", {}, (0, 1, 2, 3)),
    ("place-red-in-green", {"distractors": "unseen"}, (100,)),
    ("kitting-part", {}, (0,)),
    ("hang-cup", {}, (0,)),
    ("two-part-assembly", {}, (0,)),
]


def _recorded(task, options, backend):
    for case in json.loads(FIXTURE.read_text())["cases"]:
        if (case["task"], case["options"], case["backend"]) == (task, options, backend):
            return {ep["seed"]: ep for ep in case["episodes"]}
    raise KeyError((task, options, backend))


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_oracle_traces_match_the_record(backend):
    cases = SUBSET + ([("sweeping-piles", {}, (3,))] if backend == "pybullet" else [])
    for task, options, seeds in cases:
        ref = _recorded(task, options, backend)
        env = SimEnv(task=task, backend=backend, **options)
        try:
            for seed in seeds:
                errs = compare(ref[seed], trace_episode(env, seed))
                assert not errs, f"{task} {options} {backend}: {errs}"
        finally:
            env.close()


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_unrendered_episodes_compute_the_same(backend):
    ref = _recorded("kitting-part", {}, backend)[1]
    env = SimEnv(task="kitting-part", backend=backend, views=())
    try:
        assert env.observation_space.spaces == {}
        got = trace_episode(env, 1, observe=False)
        assert not compare({**ref, "reset_obs": None}, got)
    finally:
        env.close()


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_views_pick_observation_keys(backend):
    kw = dict(task="place-red-in-green", backend=backend, image_size=16, distractors="none")
    full = SimEnv(**kw, observation="depth")
    part = SimEnv(**kw, observation="depth", views=("image", "depth_hr"))
    try:
        a, _ = full.reset(seed=4)
        b, _ = part.reset(seed=4)
        assert tuple(a) == VIEWS and tuple(b) == ("image", "depth_hr")
        assert set(part.observation_space.spaces) == {"image", "depth_hr"}
        np.testing.assert_array_equal(a["image"], b["image"])
        np.testing.assert_array_equal(a["depth"], a["image"])
        np.testing.assert_array_equal(a["depth_hr"], b["depth_hr"])
        assert part.observation_space.contains(b)
    finally:
        full.close()
        part.close()
    with pytest.raises(ValueError, match="valid views: image, image_hr, depth, depth_hr"):
        SimEnv(task="place-red-in-green", views=("rgb",))


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
def test_fast_physics_option(backend):
    env = SimEnv(task="place-red-in-green", backend=backend, physics="fast", views=())
    try:
        for seed in (0, 1):
            env.reset(seed=seed)
            _, reward, terminated, _, info = env.step(env.oracle_action())
            assert info["grasped"] == "red_block" and info["success"] and terminated
    finally:
        env.close()
    with pytest.raises(ValueError, match="valid physics settings: reference, fast"):
        SimEnv(task="place-red-in-green", backend=backend, physics="quick")


def test_bench_runs_variants_side_by_side():
    row = bench_one(
        "place-red-in-green",
        "mujoco",
        episodes=1,
        frames=1,
        image_size=16,
        physics=("reference", "fast"),
        renders=("rendered", "unrendered"),
    )
    assert list(row["variants"]) == [
        "reference",
        "reference-unrendered",
        "fast",
        "fast-unrendered",
    ]
    assert row["variants"]["reference"]["ratio"] == 1.0
    for v in row["variants"].values():
        assert v["episodes_per_s"] > 0 and v["success_rate"] == 1.0


def test_package_read_demos_passes_observation(tmp_path):
    """Issue 13: ``c3dm.sim.read_demos`` dropped its documented ``observation`` argument."""
    task = make_task("place-red-in-green")
    frame = task.workspace.frame(16, 4)
    meta = {
        "task": task.name,
        "backend": "pybullet",
        "observation": "rgb",
        "seed": 0,
        "options": task.options,
        "space": task.space.to_dict(),
        "frame": frame.to_dict(),
    }
    rng = np.random.default_rng(0)
    obs = {
        "image": rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
        "image_hr": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
        "depth": rng.random((16, 16, 1), dtype=np.float32),
        "depth_hr": rng.random((64, 64, 1), dtype=np.float32),
    }
    with DemoWriter(tmp_path / "x.mcap", meta) as w:
        w.add(obs, np.zeros(12), episode=0, step=0, seed=0, score=1.0, oracle_success=True,
              frame=frame)
    depth = read_demos(tmp_path / "x.mcap", observation="depth")
    assert depth.meta["observation"] == "depth" and depth.image.dtype == np.float32
    np.testing.assert_array_equal(depth.image[0], obs["depth"])
    np.testing.assert_array_equal(depth.image_hr[0], obs["depth_hr"])
    rgb = read_demos(tmp_path / "x.mcap")
    np.testing.assert_array_equal(rgb.image[0], obs["image"])
    with pytest.raises(ValueError, match="valid observations: rgb, depth"):
        read_demos(tmp_path / "x.mcap", observation="ir")


@pytest.mark.parametrize("backend", ["pybullet", "mujoco"])
@pytest.mark.parametrize("task", ["place-red-in-green", "kitting-part"])  # suction, gripper
def test_fast_physics_jumps_the_free_space_moves(backend, task):
    """``physics="fast"``: the effector jumps from its parking pose to the first hover (it
    touches nothing on the way), and only the effector moves when it does; the oracle still
    succeeds, in fewer steps than with ``reference``."""
    import numpy as np

    steps = {}
    for physics in ("reference", "fast"):
        env = SimEnv(task=task, backend=backend, physics=physics, views=())
        try:
            env.reset(seed=3)
            sim, n = env.sim, [0]
            step = sim.step

            def counted(k=1, step=step, n=n):
                n[0] += k
                step(k)

            sim.step = counted
            if physics == "fast":
                before = sim.poses()
                goal = (np.array([0.45, 0.05, 0.3]), np.array([0.0, 0.0, 1.0, 0.0]))
                sim.teleport_effector(*goal)
                pos, quat = sim.pose("effector")
                assert np.allclose(pos, goal[0], atol=1e-9) and abs(abs(quat @ goal[1]) - 1) < 1e-9
                after = sim.poses()
                moved = max(float(np.abs(before[k][0] - after[k][0]).max()) for k in before)
                assert moved < 1e-4, moved  # MuJoCo: the poses catch up with the last step
                sim.teleport_effector(*env.sim.target)  # back where it was parked
            _, _, terminated, _, info = env.step(env.oracle_action())
            assert info["success"] and terminated, (physics, info)
            steps[physics] = n[0]
        finally:
            env.close()
    assert steps["fast"] < steps["reference"]


def test_observe_last_false_skips_only_the_last_render():
    """``observe_last=False``: the terminal observation is zeros (not rendered); the episode's
    scores, successes and earlier observations are the same as with the default."""
    import numpy as np

    out = {}
    for last in (True, False):
        env = SimEnv(task="place-red-in-green", backend="mujoco", observe_last=last)
        try:
            obs0, _ = env.reset(seed=5)
            calls = [0]
            render = env.sim.render

            def counted(*a, render=render, calls=calls, **k):
                calls[0] += 1
                return render(*a, **k)

            env.sim.render = counted
            obs1, reward, terminated, _, info = env.step(env.oracle_action())
            out[last] = (obs0, obs1, reward, info, calls[0])
        finally:
            env.close()
    assert out[True][4] == 1 and out[False][4] == 0
    assert all(np.array_equal(out[True][0][k], out[False][0][k]) for k in out[True][0])
    assert out[True][2:4] == out[False][2:4] and out[False][3]["success"]
    assert all(not v.any() and v.shape == out[True][1][k].shape for k, v in out[False][1].items())
