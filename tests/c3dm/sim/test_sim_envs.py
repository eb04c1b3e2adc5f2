"""Gymnasium contract, determinism and the success test, on both backends (real physics)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import c3dm.sim  # noqa: F401  (registers the env ids)
from c3dm.sim import make_env

BACKENDS = ["pybullet", "mujoco"]
SMALL = {
    "place-red-in-green": {"distractors": "seen", "n_distractors": (2, 3)},
    "sweeping-piles": {"n_cubes": 8},
}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("task", list(SMALL))
def test_check_env(task, backend):
    env = make_env(task, backend=backend, image_size=16, **SMALL[task])
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("env_id", ["c3dm/PlaceRedInGreen-v0", "c3dm/SweepingPiles-v0"])
def test_registered(env_id):
    env = gym.make(env_id, backend="mujoco", image_size=16, max_steps=3)
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (16, 16, 3) and obs["depth_hr"].shape == (64, 64, 1)
    assert env.unwrapped.max_steps == 3
    env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_determinism_per_seed(backend):
    env = make_env("place-red-in-green", backend=backend, image_size=16)
    try:
        outs = []
        for seed in (7, 7, 8):
            obs, _ = env.reset(seed=seed)
            action = env.oracle_action()
            obs2, reward, *_ = env.step(action)
            outs.append(
                (obs["image_hr"], action, obs2["depth_hr"], reward, env.sim.pose("red_block")[0])
            )
        a, b, c = outs
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        assert not np.array_equal(a[0], c[0])
    finally:
        env.close()


def test_same_scene_in_both_backends():
    acts = []
    for backend in BACKENDS:
        env = make_env("sweeping-piles", backend=backend, image_size=16, n_cubes=10)
        env.reset(seed=3)
        acts.append(env.oracle_action())
        env.close()
    np.testing.assert_allclose(acts[0], acts[1], atol=2e-3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_success_test_in_and_off_bowl(backend):
    env = make_env("place-red-in-green", backend=backend, image_size=16, distractors="none")
    try:
        env.reset(seed=2)
        sim = env.sim
        bowl, _ = sim.pose("green_bowl")
        q = np.array([1.0, 0, 0, 0])
        sim.set_pose("red_block", bowl + [0.01, -0.01, 0.006], q)
        sim.settle(1.0)
        assert env.task.score(sim) == 1.0
        (x0, x1), (y0, y1) = env.task.workspace.x_range, env.task.workspace.y_range
        off = np.array(
            [
                x0 + 0.04 if bowl[0] > (x0 + x1) / 2 else x1 - 0.04,
                y0 + 0.04 if bowl[1] > (y0 + y1) / 2 else y1 - 0.04,
                0.0,
            ]
        )
        sim.set_pose("red_block", off, q)
        sim.settle(1.0)
        assert env.task.score(sim) == 0.0
        sim.set_pose("red_block", bowl + [0.0, 0.0, 0.03], q)  # resting on the rim: not "in"
        assert not env.task.block_in_bowl(sim)
    finally:
        env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_oracle_solves_place(backend):
    env = make_env("place-red-in-green", backend=backend, image_size=16, distractors="mix")
    try:
        for seed in (0, 1):
            env.reset(seed=seed)
            _, reward, terminated, _, info = env.step(env.oracle_action())
            assert info["grasped"] == "red_block" and info["success"] and terminated
            assert reward == 1.0
    finally:
        env.close()


def test_bad_names_list_valid_values():
    with pytest.raises(ValueError, match="valid tasks: place-red-in-green, sweeping-piles"):
        make_env("stack-blocks")
    with pytest.raises(ValueError, match="valid backends: pybullet, mujoco"):
        make_env("place-red-in-green", backend="isaac")
    with pytest.raises(ValueError, match="valid distractor sets: seen, unseen, mix, none"):
        make_env("place-red-in-green", distractors="some")
    with pytest.raises(ValueError, match="valid observations: rgb, depth"):
        make_env("place-red-in-green", observation="ir")
    env = make_env("place-red-in-green", image_size=16)
    for bad in (-1, 1.5, "3"):
        with pytest.raises(ValueError, match="valid seeds: integers >= 0"):
            env.reset(seed=bad)
    env.close()
