"""Oracle evaluation: run the expert for N seeded episodes and report success and score."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from c3dm.sim.env import SimEnv


def run_episode(
    env: SimEnv,
    seed: int,
    policy: Callable[[dict, SimEnv], np.ndarray] | None = None,
    on_step: Callable | None = None,
) -> dict:
    """One episode from ``reset(seed)``; ``policy(obs, env)`` defaults to the oracle.

    ``on_step(obs, action, env)`` sees each observation with the action taken from it.
    Returns ``{"seed", "score", "success", "steps", "return"}``.
    """
    obs, info = env.reset(seed=seed)
    total, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):
        action = env.oracle_action() if policy is None else np.asarray(policy(obs, env))
        if on_step is not None:
            on_step(obs, action, env)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
    return {
        "seed": seed,
        "score": info["score"],
        "success": info["success"],
        "steps": info["steps"],
        "return": total,
    }


def oracle_check(
    task: str, backend: str, episodes: int, seed: int = 0, progress=None, **env_kwargs
) -> dict:
    """Seeds ``seed .. seed + episodes - 1``; success rate, mean score, episodes/s.

    No observation is rendered (``views=()``): the oracle reads the simulator's state, and the
    results are the same either way."""
    env = SimEnv(task=task, backend=backend, **{"views": (), **env_kwargs})
    rows, t0 = [], time.perf_counter()
    try:
        for i in range(episodes):
            rows.append(run_episode(env, seed + i))
            if progress is not None:
                progress(rows[-1])
    finally:
        env.close()
    wall = time.perf_counter() - t0
    scores = np.array([r["score"] for r in rows])
    return {
        "task": task,
        "backend": backend,
        "episodes": episodes,
        "seed": seed,
        "options": {**env.task.options, "observation": env.observation, "physics": env.physics},
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "mean_reward": float(scores.mean()),
        "mean_steps": float(np.mean([r["steps"] for r in rows])),
        "failed_seeds": [r["seed"] for r in rows if not r["success"]],
        "episodes_per_s": episodes / wall if wall > 0 else 0.0,
        "wall_s": wall,
    }


GRIPPER_AXES = ("x", "y", "z")  # gripper frame (c3dm.sim.gripper): pads, closing, approach


def offset_action(action: np.ndarray, stage: str, axis: str, d: float) -> np.ndarray:
    """``action`` with its ``stage`` pose (``pick`` | ``place``) moved ``d`` metres along
    ``axis`` of the gripper's frame at that pose (``x``: the pads' width, ``y``: the closing
    axis, ``z``: the approach axis), or along the world's vertical (``up``: the pose's
    height)."""
    from c3dm.sim.geometry import euler_zxy_to_quat, rotate

    if stage not in ("pick", "place") or axis not in (*GRIPPER_AXES, "up"):
        raise ValueError(f"stage must be pick or place and axis one of x, y, z, up; got "
                         f"{stage!r}, {axis!r}")
    a = np.array(action, np.float64)
    k = 0 if stage == "pick" else 6
    if axis == "up":
        a[k + 2] += d
        return a
    unit = np.eye(3)[GRIPPER_AXES.index(axis)]
    a[k:k + 3] += d * rotate(euler_zxy_to_quat(*a[k + 3:k + 6]), unit)
    return a


def offset_check(task: str, backend: str, seeds, stage: str, axis: str, offsets,
                 progress=None, **env_kwargs) -> dict:
    """A task's positional tolerance, measured with the oracle: each seed's oracle action with
    its pick or place moved by each of ``offsets`` (metres, signed) along one gripper axis
    (:func:`offset_action`). ``passes[d]`` = successes over ``len(seeds)``; ``tolerance_m``:
    the largest ``|d|`` up to which every offset (both signs, where measured) succeeded on every
    seed; ``fails_m``: the smallest ``|d|`` with a failure (None: none failed)."""
    env = SimEnv(task=task, backend=backend, **{"views": (), **env_kwargs})
    seeds, offsets = [int(s) for s in seeds], sorted(float(d) for d in offsets)
    passes = {d: 0 for d in offsets}
    try:
        for seed in seeds:
            for d in offsets:
                env.reset(seed=seed)
                a = offset_action(env.oracle_action(), stage, axis, d)
                ok = bool(env.step(a)[4]["success"])
                passes[d] += ok
                if progress is not None:
                    progress({"seed": seed, "offset": d, "success": ok})
    finally:
        env.close()
    n = len(seeds)
    bad = sorted(abs(d) for d in offsets if passes[d] < n)
    fails = bad[0] if bad else None
    good = [abs(d) for d in offsets if passes[d] == n and (fails is None or abs(d) < fails)]
    return {
        "task": task, "backend": backend, "stage": stage, "axis": axis, "seeds": seeds,
        "options": {**env.task.options, "physics": env.physics},
        "passes": {f"{d:+.4f}": passes[d] for d in offsets},
        "tolerance_m": max(good) if good else 0.0, "fails_m": fails,
    }
