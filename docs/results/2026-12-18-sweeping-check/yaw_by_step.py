"""The push's yaw at each denoising step of C3DM's pick chain, against the oracle's first push.

For each validation episode of a finished run: reset the episode, take the oracle's first
action, predict once with the run's model (a fresh draw) and convert every step's estimate
a0_hat of the pick chain (with the final place) to the world action; the yaw error is taken
modulo the yaw's period in the action space (the spatula's, 180 deg). Prints the median
|error| per step, the episodes grouped by the run's stored outcome (success: score >= 0.75).

    .venv/bin/python docs/results/2026-12-18-sweeping-check/yaw_by_step.py DATA_DIR RUN_ID...

DATA_DIR is the coordinator's data folder (the runs' folders and the model cache).
"""

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
import torch

from c3dm.frames import LAYOUT
from c3dm.policies import load_policy
from workers.evaluate import make_env

_ap = argparse.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
_ap.add_argument("data", help="the coordinator's data folder")
_ap.add_argument("run_ids", nargs="+", metavar="RUN_ID")
_args = _ap.parse_args()
data, run_ids = _args.data, _args.run_ids
for run_id in run_ids:
    run = Path(data) / "runs" / run_id
    r = json.loads((run / "spec.json").read_text())
    key = json.loads((run / "metrics.json").read_text())["cache_keys"]["model"]
    policy = load_policy(Path(data) / "cache" / "models" / key / "model.pt")
    yaw = LAYOUT.yaw(0)
    period = policy.space.high[yaw] - policy.space.low[yaw]  # the spatula's: 180 deg
    env, gen, groups = make_env(r), torch.Generator().manual_seed(r["seed"]), {}
    try:
        for line in (run / "episodes.jsonl").read_text().splitlines():
            episode = json.loads(line)
            obs, _ = env.reset(seed=episode["seed"])
            oracle = np.asarray(env.oracle_action())
            _, trace = policy.predict({k: v[None] for k, v in obs.items()}, generator=gen)
            pick = torch.as_tensor(trace["pick"]["a0_hat"])  # (steps, 1, d)
            place = torch.as_tensor(trace["place"]["a0_hat"])[-1]
            errs = []
            for step in pick:
                world = policy.to_world(policy.action_from_latent(torch.cat([step, place], 1)))[0]
                d = (world[yaw] - oracle[yaw] + period / 2) % period - period / 2
                errs.append(abs(float(np.degrees(d))))
            groups.setdefault("success" if episode["success"] else "failure", []).append(errs)
    finally:
        env.close()
    t = [round(float(x), 2) for x in trace["pick"]["t"]]
    print(f"{run_id} ({r['method']}, seed {r['seed']}), t per step: {t}")
    for name, rows in sorted(groups.items(), reverse=True):
        med = [round(statistics.median(e[i] for e in rows)) for i in range(len(t))]
        print(f"  {name} ({len(rows)} episodes): median |yaw error| per step, deg: {med}")
