"""The budgets study's selection rule, applied to result rows: per (method, method version,
task), the epochs with the best **mean** validation success over the seeds, the smaller on a
tie. C3DM-Mask is its own method here (``constrain: mask``), and runs that differ in any other
setting but the epochs and the seed are separate candidates (a row each, named by the settings
that differ: IBC's counter-examples, the yaw's representation).

Until 2026-12-18 the rule was the best *median* over 3 seeds. A median ignores one failing
seed, which is the failure the rule must see: C3DM's 500 epochs on place-red-in-green tied at
a 100 % median with 1000, but over 5 seeds they give 100 / 86 / 100 / 52 / 100 % against
100 % x 5 (``docs/results/2026-12-18-c3dm-seed-check``). The mean changes no other choice.

Where the largest candidate wins, the choice is not final: **while the largest candidate wins,
add one at 1.5x its epochs, up to 3000** (the lab's longest budget; ``docs/results/
2026-12-18-precision/RUN.md`` section 1b). The last column names that next candidate, or says
the choice is final (a smaller candidate won, the winner is at 100 % or at 3000). Studies
before 2026-12-24 chose among the candidates they were given; for them the column says what
the rule would add.

    .venv/bin/python docs/results/2026-12-16-budgets/choose.py [rows.jsonl ...]   # a markdown table
    ... choose.py ROWS --into RUN.md   # the table replaces RUN.md's, between its markers
    ... choose.py ROWS --json          # the same cells as JSON lines, for tools and tests

Without arguments it reads this folder's rows; ``docs/results/2026-12-18-budgets-baselines``
uses it on its own rows. A candidate short of seeds (still running) is shown but not chosen
("incomplete: ..." says which could still change the choice).
"""

import argparse
import json
import statistics
from collections import defaultdict
from pathlib import Path

from c3dm.methods import method as method_of
from c3dm.methods import methods
from reports.rows import flat_items

_ap = argparse.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
_ap.add_argument("rows", nargs="*", type=Path, help="result-row files (default: this folder's)")
_out = _ap.add_mutually_exclusive_group()
_out.add_argument("--into", type=Path, metavar="FILE.md",
                  help="write the table into FILE.md between its lines '<!-- choose.py ... -->' "
                       "and '<!-- end choose.py -->' instead of printing it")
_out.add_argument("--json", action="store_true",
                  help="print a JSON object a cell a line instead of the table: method, "
                       "settings (those naming the candidate), version, task, success by "
                       "epochs (mean and per seed), chosen, incomplete, next (null: final)")
MAX_EPOCHS = 3000  # the longest budget the rule adds
args = _ap.parse_args()
paths = args.rows or [Path(__file__).with_name("rows.jsonl")]
rows = [row for path in paths for row in map(json.loads, path.read_text().splitlines())
        if row.get("kind") == "run"]


def settings(spec):
    """Every setting of a run but its budget and seed (``reports.rows.flat_items``: a field or
    method setting older rows lack reads as it would have resolved), a preset by the values it
    sets, not by its name (as in the run's key)."""
    presets = method_of(spec["method"]).presets if spec["method"] in methods() else ()
    return {k: json.dumps(None if k == "policy.preset" and v in presets else v)
            for k, v in flat_items(spec) if k not in ("epochs", "seed")}


def group(row):
    s = row["spec"]
    assert s["eval_split"] == "validation", row["run_key"]
    name = "c3dm-mask" if s.get("constrain") == "mask" else s["method"]
    return name, row["method_version"], s["task"]


# Runs of one method, version and task that differ in any setting but the budget and the seed
# are different candidates (IBC's counter-example settings, the yaw's representation, a
# task's form): the settings that vary among such rows name their cells.
seen = defaultdict(list)
for row in rows:
    seen[group(row)].append(settings(row["spec"]))
varying = {g: sorted(k for k in set().union(*flats) if len({f.get(k) for f in flats}) > 1)
           for g, flats in seen.items()}

cells = defaultdict(dict)  # (name, version, task, named-by) -> epochs -> {seed: success}
for row in rows:
    name, version, task = g = group(row)
    flat = settings(row["spec"])
    named = tuple((k, flat.get(k, "null")) for k in varying[g])
    cells[name, version, task, named].setdefault(row["spec"]["epochs"], {})[
        row["spec"]["seed"]] = row["metrics"]["success_rate"]


def label(cell):
    """A candidate's name in the table: the method, then the settings that name it."""
    return cell["method"] + "".join(f", {k}={json.dumps(v)}" for k, v in cell["settings"].items())


def choose(method, version, task, named, by):
    """A cell's record (what ``--json`` prints a line each): the rule's choice among its
    budgets, what is incomplete, the next candidate."""
    med = {e: statistics.mean(v.values()) for e, v in by.items()}
    # the choice is among the candidates with every seed: one short of seeds is shown, not
    # chosen (one seed's 98 % is no mean over three), and flagged where it could still change
    # the choice: shorter than the chosen one, or the best mean below 100 % (a longer one can
    # at best tie, and a tie goes to the smaller); budgets that are no candidate of this cell
    # (no row at all) are not flagged: the rows cannot tell a budget not posted from one not run
    n = max(len(v) for v in by.values())
    complete = {e: m for e, m in med.items() if len(by[e]) == n}
    best = max(complete.values())
    chosen = min(e for e, m in complete.items() if m == best)
    missing = [e for e in by if len(by[e]) < n and (e < chosen or best < 1)]
    # the next candidate, where the largest complete one won below 100 % (a longer one could
    # at best tie) and short of MAX_EPOCHS; shown while it runs (flagged "incomplete" above)
    grow = chosen == max(complete) and best < 1 and chosen < MAX_EPOCHS
    return {"method": method, "settings": {k: json.loads(v) for k, v in named},
            "version": version, "task": task, "chosen": chosen, "incomplete": missing,
            "next": min(round(1.5 * chosen), MAX_EPOCHS) if grow else None,
            "epochs": {str(e): {"mean": med[e], "seeds": {str(s): v for s, v in by[e].items()}}
                       for e in sorted(by)}}


records = [choose(*cell, by) for cell, by in cells.items()]
records.sort(key=lambda r: (label(r), r["version"], r["task"]))
budgets = sorted({int(e) for r in records for e in r["epochs"]})
table = ["| method | version | task | " + " | ".join(f"{e} epochs" for e in budgets)
         + " | chosen | next candidate |", "|---|---|---|" + "---|" * (len(budgets) + 2)]
for r in records:
    row_cells = []
    for e in map(str, budgets):
        got = r["epochs"].get(e)
        if got is None:
            row_cells.append("-")
            continue
        seeds = " / ".join(f"{100 * got['seeds'][s]:.0f}" for s in sorted(got["seeds"]))
        row_cells.append(f"{100 * got['mean']:.1f} ({seeds})")
    mark = f" (incomplete: {', '.join(map(str, r['incomplete']))})" if r["incomplete"] else ""
    table.append(f"| {label(r)} | {r['version']} | {r['task']} | " + " | ".join(row_cells)
                 + f" | **{r['chosen']}**{mark} | {r['next'] or 'final'} |")

if args.json:
    for r in records:
        print(json.dumps(r))
elif args.into is None:
    print("\n".join(table))
else:
    text = args.into.read_text()
    start, end = text.find("\n<!-- choose.py"), text.find("<!-- end choose.py -->")
    if start < 0 or end < start:
        _ap.error(f"{args.into}: no '<!-- choose.py ... -->' ... '<!-- end choose.py -->' lines")
    start = text.index("\n", start + 1) + 1
    args.into.write_text(text[:start] + "\n".join(table) + "\n" + text[end:])
    print(f"{args.into}: the table of {len(table) - 2} cells written")
