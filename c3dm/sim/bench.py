"""``c3dm bench sim``: oracle episodes/s and rendered frames/s, per task and backend.

Variants run side by side in one process: each of ``rounds`` rounds runs the same seeds
(``seed .. seed + episodes - 1``) once per variant, in turn, so a noisy machine slows them
alike; a variant's figure is the median over rounds of its episodes/s, and ``ratio`` is that
median over the first variant's. A variant is a physics setting (``c3dm.sim.backend.PHYSICS``)
and whether observations are rendered (``rendered``: every view, as the demonstrations'
recording and the evaluation render them, which skip the observation after the last step
that no pipeline reads, ``observe_last=False``; ``unrendered``: ``views=()``, what an oracle
check needs).
"""

from __future__ import annotations

import statistics
import time

from c3dm.sim.check import run_episode
from c3dm.sim.env import SimEnv

RENDERS = {"rendered": None, "unrendered": ()}


def variant_name(physics: str, render: str) -> str:
    return physics if render == "rendered" else f"{physics}-{render}"


def _frames(env: SimEnv, image_size: int, hr_factor: int, frames: int) -> dict:
    out = {}
    env.render_views(image_size)  # warm-up (MuJoCo creates its GL context here)
    for key, size in (("low", image_size), ("high", image_size * hr_factor)):
        env.render_views(size)
        t0 = time.perf_counter()
        for _ in range(frames):
            env.render_views(size)
        out[f"frames_per_s_{key}"] = frames / (time.perf_counter() - t0)
        out[f"size_{key}"] = size
    return out


def bench_one(
    task: str,
    backend: str,
    episodes: int,
    frames: int,
    image_size: int = 64,
    hr_factor: int = 4,
    seed: int = 0,
    physics=("reference",),
    renders=("rendered",),
    rounds: int = 1,
) -> dict:
    """One task and backend: frames/s, and per variant the median episodes/s over rounds."""
    variants = [(ph, rd) for ph in physics for rd in renders]
    envs = {
        (ph, rd): SimEnv(
            task=task,
            backend=backend,
            image_size=image_size,
            hr_factor=hr_factor,
            physics=ph,
            views=RENDERS[rd],
            observe_last=False,
        )
        for ph, rd in variants
    }
    try:
        first = envs[variants[0]]
        first.reset(seed=seed)
        out = {"task": task, "backend": backend, **_frames(first, image_size, hr_factor, frames)}
        for env in envs.values():  # warm-up: GL contexts, imports, caches
            env.reset(seed=seed)
        per_round = {v: [] for v in variants}
        results = {v: [] for v in variants}
        steps = {v: 0 for v in variants}
        for _ in range(rounds):
            for v in variants:
                t0 = time.perf_counter()
                rows = [run_episode(envs[v], seed + i) for i in range(episodes)]
                per_round[v].append(episodes / (time.perf_counter() - t0))
                results[v] = rows
                steps[v] = sum(r["steps"] for r in rows)
        ref = statistics.median(per_round[variants[0]])
        out["variants"] = {}
        for v in variants:
            med = statistics.median(per_round[v])
            rows = results[v]
            out["variants"][variant_name(*v)] = {
                "physics": v[0],
                "render": v[1],
                "episodes_per_s": med,
                "episodes_per_s_rounds": per_round[v],
                "ratio": med / ref,
                "success_rate": sum(r["success"] for r in rows) / len(rows),
                "mean_score": sum(r["score"] for r in rows) / len(rows),
                "mean_steps": steps[v] / len(rows),
            }
        head = out["variants"][variant_name(*variants[0])]
        out.update(
            oracle_episodes=episodes,
            oracle_steps=steps[variants[0]],
            oracle_episodes_per_s=head["episodes_per_s"],
            oracle_steps_per_s=head["episodes_per_s"] * head["mean_steps"],
        )
        return out
    finally:
        for env in envs.values():
            env.close()


def bench_sim(
    tasks,
    backends,
    episodes: int = 2,
    frames: int = 20,
    image_size: int = 64,
    hr_factor: int = 4,
    progress=None,
    physics=("reference",),
    renders=("rendered",),
    rounds: int = 1,
    seed: int = 0,
) -> dict:
    rows = []
    for task in tasks:
        for backend in backends:
            rows.append(
                bench_one(
                    task,
                    backend,
                    episodes,
                    frames,
                    image_size,
                    hr_factor,
                    seed=seed,
                    physics=physics,
                    renders=renders,
                    rounds=rounds,
                )
            )
            if progress is not None:
                progress(rows[-1])
    return {
        "benchmark": "sim",
        "episodes": episodes,
        "frames": frames,
        "image_size": image_size,
        "hr_factor": hr_factor,
        "rounds": rounds,
        "seed": seed,
        "variants": [variant_name(ph, rd) for ph in physics for rd in renders],
        "sim": {
            r["task"]: {
                b["backend"]: {
                    name: {"episodes_per_s": v["episodes_per_s"], "ratio": v["ratio"]}
                    for name, v in b["variants"].items()
                }
                for b in rows
                if b["task"] == r["task"]
            }
            for r in rows
        },
        "results": rows,
    }
