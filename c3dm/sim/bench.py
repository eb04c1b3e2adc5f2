"""``c3dm bench sim``: oracle episodes/s and rendered frames/s, per task and backend."""

from __future__ import annotations

import time

from c3dm.sim.check import run_episode
from c3dm.sim.env import SimEnv


def bench_one(
    task: str,
    backend: str,
    episodes: int,
    frames: int,
    image_size: int = 64,
    hr_factor: int = 4,
    seed: int = 0,
) -> dict:
    env = SimEnv(task=task, backend=backend, image_size=image_size, hr_factor=hr_factor)
    try:
        env.reset(seed=seed)
        env.render_views(image_size)  # warm-up (MuJoCo creates its GL context here)
        out = {"task": task, "backend": backend}
        for key, size in (("low", image_size), ("high", image_size * hr_factor)):
            env.render_views(size)
            t0 = time.perf_counter()
            for _ in range(frames):
                env.render_views(size)
            out[f"frames_per_s_{key}"] = frames / (time.perf_counter() - t0)
            out[f"size_{key}"] = size
        t0 = time.perf_counter()
        steps = sum(run_episode(env, seed + i)["steps"] for i in range(episodes))
        wall = time.perf_counter() - t0
        out.update(
            oracle_episodes=episodes,
            oracle_steps=steps,
            oracle_episodes_per_s=episodes / wall,
            oracle_steps_per_s=steps / wall,
        )
        return out
    finally:
        env.close()


def bench_sim(
    tasks,
    backends,
    episodes: int = 2,
    frames: int = 20,
    image_size: int = 64,
    hr_factor: int = 4,
    progress=None,
) -> dict:
    rows = []
    for task in tasks:
        for backend in backends:
            rows.append(bench_one(task, backend, episodes, frames, image_size, hr_factor))
            if progress is not None:
                progress(rows[-1])
    return {
        "benchmark": "sim",
        "episodes": episodes,
        "frames": frames,
        "image_size": image_size,
        "hr_factor": hr_factor,
        "results": rows,
    }
