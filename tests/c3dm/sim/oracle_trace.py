"""Oracle traces: what the oracle did, step by step, for fixed seeds -- the regression record
that speed work must not change (``test_sim_oracle_trace.py``).

A trace per (task, backend, seed): the oracle's action at each step, the score, reward and
success after it, and a fingerprint of each observation (per-channel means of the high-res RGB
image and height map, plus SHA-1 digests of their bytes for the strict check).

Record (from the code whose results are the reference; the fixture came from main at
c4d16c8, its kitting-part entries re-recorded at that task's version 2) and compare the current
code against it (all recorded seeds; ``--strict`` also wants identical image bytes)::

    cd tests/c3dm/sim
    MUJOCO_GL=egl python oracle_trace.py record fixtures/oracle_traces.json
    MUJOCO_GL=egl python oracle_trace.py check fixtures/oracle_traces.json --strict
"""

from __future__ import annotations

import hashlib
import json
import sys
import time

import numpy as np

# (task, seeds, task options); both backends each
CASES = [
    ("place-red-in-green", list(range(20)), {}),
    ("place-red-in-green", list(range(100, 105)), {"distractors": "unseen"}),
    ("sweeping-piles", list(range(4)), {}),
    ("kitting-part", list(range(8)), {}),
    ("hang-cup", list(range(8)), {}),
    ("two-part-assembly", list(range(8)), {}),
]
BACKENDS = ("pybullet", "mujoco")
ACTION_ATOL = 1e-9
IMAGE_ATOL = 1e-6  # on channel means (0..255 RGB, metres height)


def _fingerprint(obs: dict) -> dict:
    rgb, h = obs["image_hr"], obs["depth_hr"]
    return {
        "rgb_mean": [float(v) for v in np.asarray(rgb, np.float64).mean(axis=(0, 1))],
        "height_mean": float(np.asarray(h, np.float64).mean()),
        "rgb_sha1": hashlib.sha1(np.ascontiguousarray(rgb).tobytes()).hexdigest(),
        "height_sha1": hashlib.sha1(np.ascontiguousarray(h).tobytes()).hexdigest(),
    }


def trace_episode(env, seed: int, observe: bool = True) -> dict:
    """One oracle episode from ``reset(seed)``; ``observe=False`` skips the fingerprints."""
    obs, info = env.reset(seed=seed)
    steps, done = [], False
    first = _fingerprint(obs) if observe else None
    while not done:
        action = env.oracle_action()
        obs, reward, term, trunc, info = env.step(action)
        steps.append(
            {
                "action": [float(v) for v in action],
                "reward": float(reward),
                "score": float(info["score"]),
                "success": bool(info["success"]),
                **({"obs": _fingerprint(obs)} if observe else {}),
            }
        )
        done = term or trunc
    return {"seed": seed, "reset_obs": first, "steps": steps, "success": bool(info["success"])}


def record(tasks=None, backends=BACKENDS, observe: bool = True) -> list[dict]:
    from c3dm.sim.env import SimEnv

    out = []
    for task, seeds, options in CASES:
        if tasks is not None and task not in tasks:
            continue
        for backend in backends:
            env = SimEnv(task=task, backend=backend, **options)
            t0 = time.perf_counter()
            try:
                eps = [trace_episode(env, s, observe) for s in seeds]
            finally:
                env.close()
            wall = time.perf_counter() - t0
            out.append(
                {"task": task, "backend": backend, "options": options, "episodes": eps,
                 "wall_s": wall}
            )
            print(f"{task} {options} {backend}: {len(seeds)} episodes in {wall:.1f} s, "
                  f"success {np.mean([e['success'] for e in eps]):.2f}", file=sys.stderr)
    return out


def compare(ref: dict, got: dict, strict: bool = False) -> list[str]:
    """Differences between two episode traces (empty when they agree)."""
    where = f"seed {ref['seed']}"
    errs = []
    if len(ref["steps"]) != len(got["steps"]):
        errs.append(f"{where}: {len(got['steps'])} steps, expected {len(ref['steps'])}")
    if ref["success"] != got["success"]:
        errs.append(f"{where}: success {got['success']}, expected {ref['success']}")
    pairs = list(zip(ref["steps"], got["steps"], strict=False))
    obs_pairs = [(ref["reset_obs"], got.get("reset_obs"))] + [
        (a.get("obs"), b.get("obs")) for a, b in pairs
    ]
    for k, (a, b) in enumerate(pairs):
        if not np.allclose(a["action"], b["action"], rtol=0, atol=ACTION_ATOL):
            d = np.max(np.abs(np.subtract(a["action"], b["action"])))
            errs.append(f"{where} step {k}: action differs by up to {d:.3g}")
        for key in ("reward", "score"):
            if abs(a[key] - b[key]) > ACTION_ATOL:
                errs.append(f"{where} step {k}: {key} {b[key]}, expected {a[key]}")
    for k, (a, b) in enumerate(obs_pairs):
        if a is None or b is None:
            continue
        if not np.allclose(a["rgb_mean"], b["rgb_mean"], rtol=0, atol=IMAGE_ATOL) or not (
            abs(a["height_mean"] - b["height_mean"]) <= IMAGE_ATOL
        ):
            errs.append(f"{where} observation {k}: image means differ")
        if strict and (a["rgb_sha1"] != b["rgb_sha1"] or a["height_sha1"] != b["height_sha1"]):
            errs.append(f"{where} observation {k}: image bytes differ")
    return errs


def main(argv: list[str]) -> int:
    cmd, path = argv[0], argv[1]
    if cmd == "record":
        with open(path, "w") as f:
            json.dump({"cases": record()}, f, separators=(",", ":"))
        return 0
    strict = "--strict" in argv
    from c3dm.sim.env import SimEnv

    with open(path) as f:
        cases = json.load(f)["cases"]
    bad = 0
    for case in cases:
        env = SimEnv(task=case["task"], backend=case["backend"], **case["options"])
        try:
            for ep in case["episodes"]:
                errs = compare(ep, trace_episode(env, ep["seed"]), strict)
                bad += bool(errs)
                for e in errs:
                    print(f"{case['task']} {case['options']} {case['backend']}: {e}")
        finally:
            env.close()
    n = sum(len(c["episodes"]) for c in cases)
    print(f"{n - bad}/{n} episodes identical to the record")
    return int(bad > 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
