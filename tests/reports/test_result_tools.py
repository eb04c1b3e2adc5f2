"""The analysis scripts beside the committed results run as a user runs them (a subprocess, over
the committed rows), answer ``--help``, and agree with what the studies and their write-ups say:
the study sweeps run each method at the budget the budgets' rule chooses from the budgets rows
(with more demonstrations: at least its steps, no more epochs),
and a RUN.md's headline cell is what ``cells.py`` computes from the rows beside it."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
TOOLS = sorted(RESULTS.glob("**/*.py"))


def tool(script: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(script), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_there_are_tools():
    assert {p.name for p in TOOLS} >= {"cells.py", "choose.py", "errors.py"}


@pytest.mark.parametrize("script", TOOLS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_every_tool_answers_help(script):
    out = tool(script, "--help")
    assert out.startswith("usage:") and len(out.splitlines()) > 3


def budget_choices(*rows: Path) -> dict[tuple[str, str], tuple[int, int | None]]:
    """``choose.py --json``'s cells as {(method, task): (chosen epochs, next candidate or
    None)}, for the plain candidates (one named by a setting, e.g. IBC's bounds, is left
    out)."""
    cells = map(json.loads, tool(RESULTS / "2026-12-16-budgets" / "choose.py", "--json",
                                 *map(str, rows)).splitlines())
    return {(c["method"], c["task"]): (c["chosen"], c["next"]) for c in cells
            if not c["settings"]}


def chosen_budgets(*rows: Path) -> dict[tuple[str, str], int]:
    return {key: chosen for key, (chosen, _) in budget_choices(*rows).items()}


def include_method(include: dict) -> str:
    return "c3dm-mask" if include.get("constrain") == "mask" else include["method"]


def steps(epochs: int, demos: int, batch: int = 32) -> int:  # the quick profile's batch
    return epochs * math.ceil(demos / batch)


@pytest.mark.parametrize("study", ["precision-study", "sim-gap-study"])
def test_precision_studies_run_at_the_budgets_the_rule_chose(study):
    """At the budgets' 30 demonstrations (or fewer: one step an epoch as well) exactly the
    chosen epochs; with more demonstrations (the 100-demonstration tier, RUN.md section 6) no
    more epochs than that and at least its training steps."""
    chosen = chosen_budgets(RESULTS / "2026-12-18-precision" / "rows-budgets.jsonl")
    assert len(chosen) >= 15  # five methods x three tasks, and NGDF where its rows are
    sweep = json.loads((ROOT / "sweeps" / f"{study}.json").read_text())
    for include in sweep["include"]:
        key = include_method(include), include["task"]
        demos = include.get("demos", sweep["base"].get("demos", 30))
        if demos <= 30:
            assert include["epochs"] == chosen[key], (key, include)
        else:
            assert steps(chosen[key], 30) <= steps(include["epochs"], demos), (key, include)
            assert include["epochs"] <= chosen[key], (key, include)


def test_the_budget_sweep_plans_every_next_candidate_the_rule_names():
    """Where the largest candidate won, the rule adds one at 1.5x its epochs (up to 3000):
    ``sweeps/budgets-precision.json`` must have it, for every method and task."""
    choices = budget_choices(RESULTS / "2026-12-18-precision" / "rows-budgets.jsonl")
    sweep = json.loads((ROOT / "sweeps" / "budgets-precision.json").read_text())
    planned = {(include_method(i), i["task"], i["epochs"]) for i in sweep["include"]}
    following = {key: nxt for key, (_, nxt) in choices.items() if nxt is not None}
    assert following  # some choices are not final yet
    for (method, task), nxt in following.items():
        assert (method, task, nxt) in planned, (method, task, nxt)
    # the rule's arithmetic: 1.5x the winner, at most 3000, never where the winner is at 3000
    for chosen, nxt in choices.values():
        assert nxt is None or nxt == min(round(1.5 * chosen), 3000) and chosen < 3000


def test_the_precision_write_up_shows_todays_budget_choices_and_report():
    """RUN.md's "Where it stands" table is ``choose.py``'s output on the budget rows as they
    are, and ``report.md`` / ``report.csv`` are ``c3dm report`` of the test rows as they are
    (the command of RUN.md section 5): appending rows without regenerating them fails here."""
    folder = RESULTS / "2026-12-18-precision"
    text = (folder / "RUN.md").read_text()
    shown = text.split("<!-- choose.py rows-budgets.jsonl -->\n")[1].split("<!-- end")[0]
    assert shown == tool(RESULTS / "2026-12-16-budgets" / "choose.py",
                         str(folder / "rows-budgets.jsonl"))


def test_choose_writes_its_table_between_the_markers(tmp_path):
    rows = str(RESULTS / "2026-12-18-precision" / "rows-budgets.jsonl")
    doc = tmp_path / "RUN.md"
    doc.write_text("before\n<!-- choose.py rows -->\nold table\n<!-- end choose.py -->\nafter\n")
    tool(RESULTS / "2026-12-16-budgets" / "choose.py", rows, "--into", str(doc))
    table = tool(RESULTS / "2026-12-16-budgets" / "choose.py", rows)
    assert doc.read_text() == \
        f"before\n<!-- choose.py rows -->\n{table}<!-- end choose.py -->\nafter\n"


def test_the_ladder_write_up_shows_its_rows_table():
    """RUN.md's ladder table is ``table.py``'s output on the row files its marker names (from
    the folder); each step matches rows of either method version by its resolved settings, so
    the place-red-in-green half (version 3) fills every line."""
    folder = RESULTS / "2026-12-16-ladder"
    text = (folder / "RUN.md").read_text()
    _, rest = text.split("<!-- table.py ", 1)
    args, rest = rest.split(" -->\n", 1)
    shown = rest.split("<!-- end table.py -->")[0]
    table = tool(folder / "table.py", *(str(folder / a) for a in args.split()))
    assert shown == table
    lines = table.splitlines()[2:]
    assert len(lines) == 13 and all(line.split(" | ")[2] != "-" for line in lines)


# Each results folder's report: the row files ``c3dm report`` makes it from (the others in the
# folder are first looks or checks that its RUN.md quotes on their own)
REPORTS = {
    "2026-12-16-budgets": ["rows.jsonl"],
    "2026-12-16-feature-zoom-check": ["rows.jsonl", "rows-synthetic.jsonl"],
    "2026-12-16-ladder": ["rows.jsonl"],
    "2026-12-16-precision-check": ["rows.jsonl"],
    "2026-12-18-c3dm-seed-check": ["rows.jsonl"],
    "2026-12-18-distractors": ["rows.jsonl"],
    "2026-12-18-drift": ["rows.jsonl"],
    "2026-12-18-precision": ["rows.jsonl", "rows-strict.jsonl", "rows-strict-rest.jsonl",
                             "rows-baselines.jsonl"],
    "2026-12-18-sample-efficiency": ["rows.jsonl"],
    "2026-12-18-timesteps": ["rows.jsonl"],
    "2026-12-24-feature-zoom-study": ["rows.jsonl"],
}


def test_every_report_in_the_results_is_listed():
    assert {p.parent.name for p in RESULTS.glob("*/report.md")} == set(REPORTS)


@pytest.mark.parametrize("name", sorted(REPORTS))
def test_a_report_is_its_rows_report(name, tmp_path):
    """``report.md`` / ``report.csv`` are ``c3dm report`` of the folder's rows as they are:
    appending rows (or changing the sweep's report hints) without regenerating them fails."""
    folder = RESULTS / name
    proc = subprocess.run([sys.executable, "-m", "c3dm_cli", "report", *REPORTS[name],
                           "--sweep", "sweep.json", "--out", str(tmp_path)], cwd=folder,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    for file in ("report.md", "report.csv"):
        assert (tmp_path / file).read_text() == (folder / file).read_text(), file


def test_a_headline_cell_is_what_its_rows_give():
    folder = RESULTS / "2026-12-18-precision"
    table = tool(RESULTS / "cells.py", str(folder / "rows.jsonl"), "--by",
                 "method,constrain,task,task_form")
    line = next(x for x in table.splitlines() if "| c3dm | zoom | kitting-part | paper |" in x)
    mean, interval = [c.strip() for c in line.strip("|").split("|")][4:6]
    lo, hi = interval.strip("[]").split(", ")
    assert f"**{mean}** [{lo}, {hi.removesuffix('.0')}]" in (folder / "RUN.md").read_text()


def test_a_difference_of_the_same_models_is_paired_and_two_cells_it_cannot_tell_apart_refused():
    rows = str(RESULTS / "2026-12-18-sim-gap" / "rows.jsonl")
    by = "method,task,backend,eval_backend,demos"
    args = [rows, "--by", by, "--diff", "eval_backend=mujoco,pybullet"]
    proc = subprocess.run([sys.executable, str(RESULTS / "cells.py"), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode != 0 and "add one of eval_depth_noise to --by" in proc.stderr
    args[2] = by + ",eval_depth_noise"
    paired = tool(RESULTS / "cells.py", *args)  # the same models in two simulators: auto
    unpaired = tool(RESULTS / "cells.py", *args, "--pairing", "independent")

    def gap(table):  # C3DM hang-cup with 5 MuJoCo demos, exact depth: MuJoCo - pybullet
        line = next(x for x in table.splitlines()
                    if x.startswith("| c3dm | hang-cup | mujoco | 5 | none |"))
        diff, interval, _, was_paired = [c.strip() for c in line.strip("|").split("|")][5:9]
        lo, hi = (float(v) for v in interval.strip("[]").split(", "))
        return float(diff), hi - lo, was_paired

    (d_p, w_p, p_p), (d_u, w_u, p_u) = gap(paired), gap(unpaired)
    assert (p_p, p_u) == ("yes", "no")
    assert d_p == d_u and w_p < w_u / 2  # the same difference, its seeds' spread cancelled
