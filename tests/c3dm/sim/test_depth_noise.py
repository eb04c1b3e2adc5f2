"""The depth-sensor noise model: its documented statistics, determinism, and where it applies
(synthetic height maps for the statistics, real simulated scenes for the env)."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from c3dm.sim import make_env
from c3dm.sim.depth_noise import MODELS, add_noise, edge_mask, episode_rng, noisy_views
from c3dm.vocab import DEPTH_NOISE

CAM = MODELS["camera"]
MPP = 0.5 / 256  # the default high-resolution pixel (1.95 mm)


def on_grid(h, q=1e-3):
    return np.allclose(np.round(h / q) * q, h, atol=1e-6)


def test_the_catalogue_names_every_model():
    assert DEPTH_NOISE[0] == "none" and set(MODELS) == set(DEPTH_NOISE[1:])


def test_sigma_on_a_flat_plane_grows_with_distance_and_nothing_drops():
    for height in (0.05, 0.15):  # 0.95 m and 0.85 m from the camera
        plane = np.full((256, 256), height, np.float32)
        noisy = add_noise(plane, episode_rng(1), "camera", metres_per_px=MPP)
        dist = 1.0 - height
        # Gaussian sigma (d / 1 m)^2 * 1.5 mm, plus the 1 mm quantum's q^2 / 12 variance
        expect = np.sqrt((CAM.sigma_1m * dist**2) ** 2 + CAM.quantum_m**2 / 12)
        err = noisy.astype(np.float64) - height
        assert abs(err.std() - expect) < 0.05 * expect
        assert abs(err.mean()) < 5e-5  # unbiased
        assert on_grid(noisy) and noisy.dtype == np.float32 and noisy.shape == plane.shape
        assert not (noisy == CAM.fill_m).any()  # no edge, no hole


def test_dropout_is_confined_to_the_band_around_depth_edges():
    h = np.full((256, 256), 0.05, np.float32)
    h[80:160, 100:180] = 0.09  # a 4 cm block on a 5 cm plinth: one step, four edges
    noisy = add_noise(h, episode_rng(2), "camera", metres_per_px=MPP)
    dropped = noisy == CAM.fill_m
    band = edge_mask(h, CAM.edge_step_m, 1)
    assert dropped.any() and not (dropped & ~band).any()
    assert abs(dropped[band].mean() - CAM.edge_dropout) < 0.05
    # the band: the step line (columns 99, 100) plus 1 px (2 mm at 1.95 mm a pixel) each side
    assert band[120, 97:103].tolist() == [False, True, True, True, True, False]


def test_the_low_resolution_table_stays_at_the_table():
    """The low-res map averages the measurement before the clip at the table: no bias."""
    table = np.zeros((256, 256), np.float32)
    low, high = noisy_views(table, 64, episode_rng(3), "camera", metres_per_px=MPP)
    assert low.min() == high.min() == 0.0 and low.mean() < 2e-4  # clipped first: ~1 mm
    assert 4e-4 < high.mean() < 8e-4  # E[max(0, N(0, 1.5 mm))] on the 1 mm grid


def test_noise_is_a_function_of_the_seed_and_none_is_the_identity():
    h = np.random.default_rng(0).uniform(0, 0.1, (64, 64)).astype(np.float32)
    a = noisy_views(h, 16, episode_rng(7), "camera", metres_per_px=MPP)
    b = noisy_views(h, 16, episode_rng(7), "camera", metres_per_px=MPP)
    c = noisy_views(h, 16, episode_rng(8), "camera", metres_per_px=MPP)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])
    assert a[0].shape == (16, 16) and on_grid(a[0]) and on_grid(a[1])
    assert add_noise(h, episode_rng(7), "none", metres_per_px=MPP) is h
    with pytest.raises(ValueError, match="valid depth noise models: none, camera"):
        add_noise(h, episode_rng(7), "kinect", metres_per_px=MPP)


def test_noisy_depth_reaches_every_height_view_of_the_env_and_only_of_depth_envs():
    with pytest.raises(ValueError, match="applies only to observation='depth'"):
        make_env("kitting-part", backend="pybullet", observation="rgb", depth_noise="camera")
    kw = {"backend": "pybullet", "observation": "depth", "image_size": 32, "distractors": "none"}
    clean, noisy = make_env("kitting-part", **kw), make_env("kitting-part", depth_noise="camera",
                                                             **kw)
    try:
        c, _ = clean.reset(seed=11)
        n, _ = noisy.reset(seed=11)
        for key in ("image", "image_hr", "depth", "depth_hr"):
            assert n[key].shape == c[key].shape and n[key].dtype == np.float32
            assert not np.array_equal(n[key], c[key]) and on_grid(n[key]), key
            assert noisy.observation_space[key].contains(n[key]), key
        np.testing.assert_array_equal(n["image_hr"], n["depth_hr"])
        np.testing.assert_array_equal(n["image"], n["depth"])
        # the same scene under the noise (its stream is its own), and the same noise again
        np.testing.assert_array_equal(clean.oracle_action(), noisy.oracle_action())
        again, _ = noisy.reset(seed=11)
        np.testing.assert_array_equal(again["depth_hr"], n["depth_hr"])
        # near the clean map: a few mm off except in the holes
        diff = np.abs(n["depth_hr"] - c["depth_hr"])[..., 0]
        assert np.median(diff) <= 1e-3 and np.percentile(diff, 90) < 4e-3
    finally:
        clean.close()
        noisy.close()


def test_a_noisy_depth_env_passes_the_gymnasium_checker():
    # (place-red-in-green: the single-shot tasks truncate after one step, which the checker
    # refuses; tests/c3dm/sim/test_sim_envs.py checks the same two tasks)
    env = make_env("place-red-in-green", backend="mujoco", observation="depth", image_size=16,
                   n_distractors=(2, 3), depth_noise="camera")
    try:
        check_env(env, skip_render_check=True)  # seeded resets equal, observations in space
    finally:
        env.close()
