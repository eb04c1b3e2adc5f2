"""Does drift cost C3DM's zoom most where the target lies far from the image's centre?

For every test episode of the drift study (seeds 10**15 + i, the same 50 scenes in every run)
the oracle's pick and place positions are read back from the task (a reset, no physics step),
normalised to the action space, and each run's per-episode pick and place errors are grouped
by the target's distance from the workspace's centre (normalised units; 1 = the edge).

    MUJOCO_GL=egl .venv/bin/python docs/experiments/2026-12-24-drift-zoom/where.py \
        docs/results/2026-12-18-drift/rows.jsonl
"""

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from c3dm.frames import LAYOUT
from c3dm.sim.env import make_env

rows = [json.loads(line) for line in Path(sys.argv[1]).read_text().splitlines()]
runs = {r["run_key"]: r["spec"] for r in rows if r["kind"] == "run"}
episodes = [r for r in rows if r["kind"] == "episode" and r["run_key"] in runs]
seeds = sorted({r["episode"]["seed"] for r in episodes})

env = make_env("place-red-in-green", "pybullet", views=())
space = env.space
radius = {}
for seed in seeds:
    env.reset(seed=seed)
    a = space.normalize(np.asarray(env.oracle_action(), np.float64)[None])[0]
    radius[seed] = {chain: float(np.hypot(*a[LAYOUT.pose(k)][:2]))
                    for k, chain in enumerate(("pick", "place"))}
env.close()

edges = (0.0, 0.3, 0.5, 0.7, 1.5)
out = defaultdict(lambda: defaultdict(list))
for r in episodes:
    s = runs[r["run_key"]]
    if s.get("eval_split") != "test":
        continue
    name = f"{s.get('constrain') or 'zoom'}, drift={s.get('drift')}"
    for chain in ("pick", "place"):
        rad = radius[r["episode"]["seed"]][chain]
        band = next(i for i in range(len(edges) - 1) if edges[i] <= rad < edges[i + 1])
        out[name, chain][band].append(r["episode"][f"{chain}_pos_err_cm"])
        if chain == "pick":
            out[name, "success (%, by the pick's band)"][band].append(
                100.0 * r["episode"]["success"])

head = " | ".join(f"{edges[i]}-{edges[i + 1]}" for i in range(len(edges) - 1))
print(f"| variant | pose | median error (cm) by the target's distance from the centre: {head} |")
print("|---|---|" + "---|" * (len(edges) - 1))
for (name, chain), bands in sorted(out.items()):
    stat = statistics.mean if chain.startswith("success") else statistics.median
    cells = [f"{stat(bands[i]):.2f} (n={len(bands[i])})" if bands[i] else "-"
             for i in range(len(edges) - 1)]
    print(f"| {name} | {chain} | " + " | ".join(cells) + " |")
