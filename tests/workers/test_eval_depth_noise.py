"""``eval_depth_noise`` through the evaluation's own code: the resolved spec builds the
evaluation episodes (:func:`workers.evaluate.make_env`) and :func:`workers.evaluate.run_episode`
hands the policy the noisy observation (a real simulator; the policy is the oracle, which
records what it was given)."""

import numpy as np

from c3dm.spec import resolve
from workers.evaluate import make_env, run_episode

SPEC = {"task": "kitting-part", "method": "conv-mlp", "observation": "depth",
        "image_size": 32, "eval_distractors": "none"}


def seen_by_policy(spec: dict, seed: int) -> tuple[dict, np.ndarray, dict]:
    env, seen = make_env(resolve(spec)), []

    def predict(obs):
        seen.append((obs, env.oracle_action()))
        return seen[-1][1], None, 0.0

    try:
        row, _ = run_episode(env, seed, predict, 1.0, ())
    finally:
        env.close()
    return *seen[0], row


def test_the_policy_sees_noisy_depth_in_evaluation_and_clean_depth_by_default():
    clean, act_clean, row_clean = seen_by_policy(SPEC, 10**15)
    noisy, act_noisy, row_noisy = seen_by_policy({**SPEC, "eval_depth_noise": "camera"},
                                                 10**15)
    assert resolve(SPEC)["eval_depth_noise"] == "none"
    for key in ("image", "image_hr"):
        assert not np.array_equal(clean[key], noisy[key])
        assert np.allclose(np.round(noisy[key] * 1000), noisy[key] * 1000, atol=1e-3)
    assert not np.allclose(np.round(clean["image_hr"] * 1000), clean["image_hr"] * 1000,
                           atol=1e-3)  # the clean render is not on a millimetre grid
    np.testing.assert_array_equal(act_clean, act_noisy)  # the same scene, only seen noisier
    assert row_clean["success"] == row_noisy["success"]
