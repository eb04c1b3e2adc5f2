"""The ladder's table from its rows: one line per include of sweep.json (in its order; each
states every ladder setting, so rows of method version 3 and 4 match alike), per task the
mean validation success over the seeds (the budgets' rule), each seed's figure, and the
median over the seeds of each run's mean pick yaw error (place-red-in-green's suction does
not need the yaw, so its success does not show whether the yaw is learned; chance there is
22.5 deg).

    .venv/bin/python docs/results/2026-12-16-ladder/table.py [ROWS ...]   # prints markdown

Several row files: a seed's figure is the first file's that has it (this folder's rows
first, then e.g. the study that measured a step's settings for another purpose).

A run belongs to the include whose resolved spec (``c3dm.spec.resolve``) it has, seed aside
(fields added since it was recorded read at their defaults: ``as_resolved_now``).
"""

import argparse
import functools
import json
import statistics
from pathlib import Path

from c3dm.spec import as_resolved_now, resolve

here = Path(__file__).parent
_ap = argparse.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
_ap.add_argument("rows", nargs="*", type=Path, default=[here / "rows.jsonl"],
                 help="result-row files (default: this folder's)")
sweep = json.loads((here / "sweep.json").read_text())
runs = [r for path in _ap.parse_args().rows
        for r in map(json.loads, path.read_text().splitlines()) if r.get("kind") == "run"]
LABELS = {"t_min": "t floor", "t_power": "t = u^p", "chain_input": "chain",
          "yaw_circle": "yaw (cos, sin)", "yaw_noise": "yaw_noise", "noise_draws": "noise_draws",
          "t_small": "t_small", "jitter0": "jitter0"}


def matches(run: dict, include: dict) -> bool:
    return as_resolved_now({**run["spec"], "seed": 0}) == wanted(json.dumps(include))


@functools.cache
def wanted(include: str) -> dict:
    return as_resolved_now(resolve({**sweep["base"], **json.loads(include), "seed": 0}))


def label(policy: dict) -> str:
    return ", ".join(f"{LABELS.get(k, k)} {v}" for k, v in policy.items()
                     if k not in ("preset", "t_small_max"))


tasks = list(dict.fromkeys(i["task"] for i in sweep["include"]))
steps = list(dict.fromkeys(label(i["policy"]) for i in sweep["include"]))
print("| # | settings (`preset: null`) | "
      + " | ".join(f"{t}: success, mean (seeds); pick yaw error" for t in tasks) + " |")
print("|---|---|" + "---|" * len(tasks))
for n, step in enumerate(steps, 1):
    cells = []
    for task in tasks:
        inc = next((i for i in sweep["include"] if i["task"] == task
                    and label(i["policy"]) == step), None)
        first = {}
        for r in runs:
            if inc and matches(r, inc):
                first.setdefault(r["spec"]["seed"], r)
        mine = [first[seed] for seed in sorted(first)]
        if not mine:
            cells.append("-")
            continue
        got = [r["metrics"]["success_rate"] for r in mine]
        yaw = statistics.median(r["metrics"]["pick_rot_err_deg"] for r in mine)
        cells.append(f"{100 * statistics.mean(got):.0f} "
                     f"({' / '.join(f'{100 * v:.0f}' for v in got)}); {yaw:.0f} deg")
    print(f"| {n} | {step} | " + " | ".join(cells) + " |")
