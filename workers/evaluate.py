"""Evaluation of a trained policy on a task's validation or test episodes, with recordings.

Per episode (``episodes.jsonl``): seed, success, reward (the task's score), steps, the task's
own metrics (:attr:`c3dm.vocab.TaskInfo.metrics`), and the errors of the policy's action
against the oracle's on the same observation: pick and place position error in cm (x, y, z)
and rotation error in degrees (the norm of the wrapped Euler differences), inference ms per
action. ``metrics`` aggregates them: success rate with its Wilson 95 % interval and the
episode count, mean reward, mean errors, median inference ms, and per task metric its mean
(a rate for a flag) and, for a number, its median (``median_<name>``).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from c3dm.frames import LAYOUT
from c3dm.vocab import task_info
from workers.recording import FixationRecorder, strip_png

ERROR_KEYS = tuple(f"{chain}_{kind}" for chain in LAYOUT.chains
                   for kind in ("pos_err_cm", "rot_err_deg"))


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def action_errors(space, pred: np.ndarray, true: np.ndarray, metres_per_unit: float) -> dict:
    """Position (cm) and rotation (deg) errors of pick and place, one action ``(12,)``."""
    err = space.error(pred[None], true[None])[0]
    out = {}
    for k, name in enumerate(LAYOUT.chains):
        out[f"{name}_pos_err_cm"] = float(np.linalg.norm(err[LAYOUT.position(k)])
                                          * metres_per_unit * 100)
        out[f"{name}_rot_err_deg"] = float(np.degrees(np.linalg.norm(err[LAYOUT.rotation(k)])))
    return out


def make_env(r: dict):
    """The evaluation episodes of a resolved spec (one shot for pick-and-place tasks), with
    its depth-sensor noise model (``eval_depth_noise``) on depth observations and its
    ``physics``."""
    from c3dm.episodes import make_episodes

    env = make_episodes(r["task"], backend=r["eval_backend"], observation=r["observation"],
                        image_size=r["image_size"], distractors=r["eval_distractors"],
                        depth_noise=r.get("eval_depth_noise"), form=r.get("task_form"),
                        physics=r.get("physics"), observe_last=False)
    if env.task.primitive == "pick_place":
        env.max_steps = 1
    return env


def run_episode(env, seed: int, predict, metres_per_unit: float, metrics: tuple[str, ...]):
    """One episode with ``predict(obs) -> (action (12,), trace, ms)``; ``(row, steps)``."""
    obs, info = env.reset(seed=seed)
    steps, errs, ms_all, done, reward = [], [], [], False, 0.0
    while not done:
        oracle = env.oracle_action()
        action, trace, ms = predict(obs)
        errs.append(action_errors(env.space, action, oracle, metres_per_unit))
        ms_all.append(ms)
        steps.append((obs, action, trace))
        obs, rew, term, trunc, info = env.step(action)
        reward += rew
        done = term or trunc
    row = {"seed": seed, "success": bool(info["success"]), "reward": float(info["score"]),
           "steps": info["steps"], **{k: info[k] for k in metrics},
           **{k: float(np.mean([e[k] for e in errs])) for k in ERROR_KEYS},
           "infer_ms": float(np.mean(ms_all))}
    return row, steps


def evaluate(policy, r: dict, out: Path, seeds: list[int], recorded: int, log,
             train_seeds: list[int] = ()) -> dict:
    """Run one episode per seed; writes episodes.jsonl and the recordings; returns metrics.
    ``train_seeds``: training episodes to score too (``train_success_rate``), unrecorded."""
    import torch

    from c3dm.sim.demos import DemoWriter

    info = task_info(r["task"])
    gen = torch.Generator().manual_seed(r["seed"])

    def predict(obs, views=False):
        t0 = time.perf_counter()
        action, trace = policy.predict(obs, generator=gen, options={
            "timesteps": r["timesteps"], "views": views})
        return action[0], trace, 1000 * (time.perf_counter() - t0)

    n = len(seeds)
    recorder = FixationRecorder(out / "fixation.rrd", policy.frame, policy.space)
    writer = DemoWriter(out / "rollouts.mcap", {
        "task": r["task"], "backend": r["eval_backend"] or "none", "kind": "rollout",
        "method": r["method"], "observation": r["observation"] or "rgb",
        "space": policy.space.to_dict(), "frame": policy.frame.to_dict()})
    rows, first_trace = [], None
    env = make_env(r)
    try:
        for i, seed in enumerate(seeds):
            row, steps = run_episode(env, seed, lambda obs, v=i < recorded: predict(obs, v),
                                     info.metres_per_unit, info.metrics)
            for k, (obs, action, trace) in enumerate(steps):
                writer.add(_rollout_obs(obs), action,
                           episode=i, step=k, seed=row["seed"], score=row["reward"],
                           oracle_success=row["success"], frame=policy.frame)
                if i < recorded:
                    recorder.log_step(i, k, obs, action, trace)
                    if first_trace is None:
                        first_trace = (obs, action, trace)
            rows.append(row)
            ok = sum(x["success"] for x in rows)
            log.event(event="progress", stage="eval", episode=i + 1, episodes=n,
                      success_rate=ok / len(rows))
            if n < 10 or (i + 1) % max(1, n // 10) == 0:
                log.line(f"eval {i + 1}/{n}: success {ok}/{i + 1}")
        train_rows = [run_episode(env, seed, predict, info.metres_per_unit, ())[0]
                      for seed in train_seeds]
    finally:
        env.close()
        writer.meta["episodes"] = len(rows)
        writer.close()
        recorder.close()
    if first_trace is not None:
        strip_png(out / "fixation.png", policy.frame, r, *first_trace)
    (out / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))
    metrics = aggregate(rows, info.metrics)
    if train_rows:
        metrics["train_success_rate"] = float(np.mean([x["success"] for x in train_rows]))
    return metrics


def _rollout_obs(obs: dict) -> dict:
    """The low-resolution views of an observation, as the MCAP writer takes them."""
    out = {"depth": obs["depth"]} if "depth" in obs else {}
    if obs["image"].dtype == np.uint8:
        out["image"] = obs["image"]
    return out


def aggregate(rows: list[dict], task_metrics: tuple[str, ...] = ()) -> dict:
    n = len(rows)
    ok = sum(bool(x["success"]) for x in rows)
    lo, hi = wilson(ok, n)
    mean = lambda key: float(np.mean([x[key] for x in rows])) if rows else None  # noqa: E731
    out = {
        "success_rate": ok / n if n else 0.0, "success_ci95": [lo, hi], "successes": ok,
        "episodes": n, "mean_reward": mean("reward"), **{k: mean(k) for k in ERROR_KEYS},
        "infer_ms_per_action": float(np.median([x["infer_ms"] for x in rows])) if rows else None,
    }
    for key in task_metrics:
        out[key] = mean(key)
        if rows and not isinstance(rows[0][key], bool):
            out[f"median_{key}"] = float(np.median([x[key] for x in rows]))
    return out
