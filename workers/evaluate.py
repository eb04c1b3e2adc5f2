"""Evaluation of a trained policy on held-out episodes, with its recordings.

Per episode (``episodes.jsonl``): seed, success, reward (the task's score), steps, and the
errors of the policy's action against the oracle's on the same observation: pick and place
position error in cm (x, y, z) and rotation error in degrees (the norm of the wrapped Euler
differences), inference ms per action. ``metrics`` aggregates them: success rate with its
Wilson 95 % interval and the episode count, mean reward, mean errors, median inference ms.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from workers.recording import FixationRecorder, strip_png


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
    for name, off in (("pick", 0), ("place", 6)):
        out[f"{name}_pos_err_cm"] = float(np.linalg.norm(err[off:off + 3]) * metres_per_unit
                                          * 100)
        out[f"{name}_rot_err_deg"] = float(np.degrees(np.linalg.norm(err[off + 3:off + 6])))
    return out


def _predict(policy, obs: dict, r: dict, gen, views: bool):
    kwargs = {}
    if r["timesteps"] is not None:
        kwargs["timesteps"] = r["timesteps"]
    if views and r["method"] == "c3dm":
        kwargs["views"] = True
    t0 = time.perf_counter()
    action, trace = policy.predict(obs, generator=gen, **kwargs)
    return action[0], trace, 1000 * (time.perf_counter() - t0)


def evaluate(policy, r: dict, out: Path, seed0: int, recorded: int, synthetic_mpu: float,
             log) -> dict:
    """Run ``r["eval_episodes"]`` episodes; writes episodes.jsonl, the recordings; metrics."""
    import torch

    from c3dm.sim.demos import DemoWriter

    gen = torch.Generator().manual_seed(r["seed"])
    n = r["eval_episodes"]
    recorder = FixationRecorder(out / "fixation.rrd", policy.frame, policy.space)
    sim = r["task"] != "synthetic"
    writer = DemoWriter(out / "rollouts.mcap", {
        "task": r["task"], "backend": r["eval_backend"] or "none", "kind": "rollout",
        "method": r["method"], "observation": r["observation"] or "rgb",
        "space": policy.space.to_dict(), "frame": policy.frame.to_dict()})
    rows, first_trace = [], None
    episodes = _sim_episodes(r, seed0) if sim else _synthetic_episodes(r, seed0, synthetic_mpu)
    try:
        for i, episode in enumerate(episodes):
            row, steps = episode(lambda obs, views=i < recorded: _predict(policy, obs, r, gen,
                                                                          views))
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
    finally:
        writer.meta["episodes"] = len(rows)
        writer.close()
        recorder.close()
    if first_trace is not None:
        strip_png(out / "fixation.png", policy.frame, r, *first_trace)
    (out / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))
    return aggregate(rows)


def _rollout_obs(obs: dict) -> dict:
    """The low-resolution views of an observation, as the MCAP writer takes them."""
    out = {"depth": obs["depth"]} if "depth" in obs else {}
    if obs["image"].dtype == np.uint8:
        out["image"] = obs["image"]
    return out


def aggregate(rows: list[dict]) -> dict:
    n = len(rows)
    ok = sum(bool(x["success"]) for x in rows)
    lo, hi = wilson(ok, n)
    mean = lambda key: float(np.mean([x[key] for x in rows])) if rows else None  # noqa: E731
    return {
        "success_rate": ok / n if n else 0.0, "success_ci95": [lo, hi], "successes": ok,
        "episodes": n, "mean_reward": mean("reward"),
        **{k: mean(k) for k in ("pick_pos_err_cm", "pick_rot_err_deg", "place_pos_err_cm",
                                "place_rot_err_deg")},
        "infer_ms_per_action": float(np.median([x["infer_ms"] for x in rows])) if rows else None,
    }


def _synthetic_episodes(r: dict, seed0: int, mpu: float):
    """One image per episode; success as the synthetic benchmark scores it."""
    from c3dm.synthetic import make_demos, score

    for i in range(r["eval_episodes"]):
        def episode(predict, seed=seed0 + i):
            d = make_demos([seed], size=r["image_size"])
            obs = {"image": d.image[0], "image_hr": d.image_hr[0]}
            action, trace, ms = predict(obs)
            s = score(d.space, action[None], d.action)
            ok = bool(s["success"][0])
            row = {"seed": seed, "success": ok, "reward": float(ok), "steps": 1,
                   **action_errors(d.space, action, d.action[0], mpu), "infer_ms": ms}
            return row, [(obs, action, trace)]
        yield episode


def _sim_episodes(r: dict, seed0: int):
    """Episodes in the evaluation simulator; one shot for pick-and-place tasks."""
    from c3dm.sim.env import SimEnv

    options = {"distractors": r["eval_distractors"]} if r["eval_distractors"] else {}
    env = SimEnv(task=r["task"], backend=r["eval_backend"], observation=r["observation"],
                 image_size=r["image_size"], **options)
    if env.task.primitive == "pick_place":
        env.max_steps = 1
    try:
        for i in range(r["eval_episodes"]):
            def episode(predict, seed=seed0 + i):
                obs, info = env.reset(seed=seed)
                steps, errs, ms_all, done = [], [], [], False
                reward = 0.0
                while not done:
                    oracle = env.oracle_action()
                    action, trace, ms = predict(obs)
                    errs.append(action_errors(env.space, action, oracle, 1.0))
                    ms_all.append(ms)
                    steps.append((obs, action, trace))
                    obs, rew, term, trunc, info = env.step(action)
                    reward += rew
                    done = term or trunc
                row = {"seed": seed, "success": bool(info["success"]),
                       "reward": float(info["score"]), "steps": info["steps"],
                       **{k: float(np.mean([e[k] for e in errs])) for k in errs[0]},
                       "infer_ms": float(np.mean(ms_all))}
                return row, steps
            yield episode
    finally:
        env.close()
