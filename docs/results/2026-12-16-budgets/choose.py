"""The budgets study's selection rule, applied to its rows: per (method, task), the epochs with
the best median validation success over the seeds, the smaller on a tie.

    python docs/results/2026-12-16-budgets/choose.py [rows.jsonl]   # prints a markdown table
"""

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).with_name("rows.jsonl"))
cells = defaultdict(dict)  # (method, task) -> epochs -> {seed: success}
for row in map(json.loads, path.read_text().splitlines()):
    if row.get("kind") != "run":
        continue
    s = row["spec"]
    assert s["eval_split"] == "validation", row["run_key"]
    cells[s["method"], s["task"]].setdefault(s["epochs"], {})[s["seed"]] = \
        row["metrics"]["success_rate"]

budgets = sorted({e for by in cells.values() for e in by})
print("| method | task | " + " | ".join(f"{e} epochs" for e in budgets) + " | chosen |")
print("|---|---|" + "---|" * (len(budgets) + 1))
for (method, task), by in sorted(cells.items()):
    med = {e: statistics.median(v.values()) for e, v in by.items()}
    best = max(med.values())
    chosen = min(e for e, m in med.items() if m == best)
    complete = all(len(by.get(e, {})) == 3 for e in budgets)

    cells = []
    for e in budgets:
        seeds = " / ".join(f"{100 * by[e][s]:.0f}" for s in sorted(by.get(e, {})))
        cells.append(f"{100 * med[e]:.0f} ({seeds})" if e in by else "-")
    mark = "" if complete else " (incomplete)"
    print(f"| {method} | {task} | " + " | ".join(cells) + f" | **{chosen}**{mark} |")
