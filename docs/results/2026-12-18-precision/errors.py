"""Per-pose errors of a study's cells from its episode rows: medians over every episode of
every seed (means hide the 180-degree flips a policy makes when it misreads which end of a
part is which), and the share of episodes whose pick or place rotation is off by more than
90 degrees.

    .venv/bin/python docs/results/2026-12-18-precision/errors.py ROWS.jsonl [--by AXES]

``--by`` (default ``method,task,task_form,observation,epochs,eval_split``) names a cell.
"""

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("files", nargs="+", type=Path)
ap.add_argument("--by", default="method,task,task_form,observation,epochs,eval_split")
args = ap.parse_args()
axes = args.by.split(",")

runs, episodes = {}, defaultdict(list)
for path in args.files:
    for row in map(json.loads, path.read_text().splitlines()):
        if row.get("kind") == "run":
            runs[row["run_key"]] = row
        elif row.get("kind") == "episode":
            episodes[row["run_key"]].append(row["episode"])
cells = defaultdict(list)  # cell -> [(seed, episodes)]
for key, row in runs.items():
    s = row["spec"]
    cells[tuple(s.get(a) for a in axes)].append((s["seed"], episodes[key]))

med = lambda xs: statistics.median(xs) if xs else float("nan")  # noqa: E731
print("| " + " | ".join(axes) + " | seeds | episodes | success (%) | pick pos (cm) | pick rot "
      "(deg) | place pos (cm) | place rot (deg) | pick flips | place flips |")
print("|" + "---|" * (len(axes) + 9))
for cell, per_seed in sorted(cells.items(), key=lambda kv: tuple(map(str, kv[0]))):
    eps = [e for _, es in per_seed for e in es]
    def col(k, eps=eps):
        return [e[k] for e in eps]

    def flips(k, eps=eps):
        return 100 * sum(e[k] > 90 for e in eps) / len(eps)

    print("| " + " | ".join(str(v) for v in cell)
          + f" | {len(per_seed)} | {len(eps)} | {100 * statistics.mean(col('success')):.1f}"
          + f" | {med(col('pick_pos_err_cm')):.2f} | {med(col('pick_rot_err_deg')):.1f}"
          + f" | {med(col('place_pos_err_cm')):.2f} | {med(col('place_rot_err_deg')):.1f}"
          + f" | {flips('pick_rot_err_deg'):.0f} % | {flips('place_rot_err_deg'):.0f} % |")
