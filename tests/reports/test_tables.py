"""Tables from a fixed set of rows: layout (hinted and inferred), cells, bold, exports."""

import csv
import io
import json
import shutil
import subprocess

import pytest
from report_rows import make_row, outcomes

from reports import tables as T

HINTS = {"rows": "drift", "columns": ["method", "constrain"]}


def test_layout_from_hints_and_inferred(drift_rows, demos_rows):
    lay = T.layout(drift_rows, HINTS)
    assert lay.rows == ["drift"] and lay.columns == ["method", "constrain"] and not lay.panels
    inferred = T.layout(drift_rows)  # constrain travels with method; noisy_samples dropped
    assert inferred.rows == ["method", "constrain"] and inferred.columns == ["drift"]
    assert inferred.x is None and not inferred.panels
    d = T.layout(demos_rows)  # the numeric axis becomes the columns and the x axis
    assert d.columns == ["demos"] and d.rows == ["method"] and d.x == "demos"


def test_drift_table_cells_and_bold(drift_rows):
    (t,) = T.build_tables(drift_rows, HINTS, grid={"drift": [True, False]})
    assert [t.row_label(r) for r in t.row_keys] == ["drift", "no drift"]
    assert [t.col_label(c) for c in t.col_keys] == ["C3DM", "C3DM-Mask"]
    md = T.to_markdown([t])
    assert "| drift | C3DM | C3DM-Mask |" in md
    # C3DM, no drift: 16, 15, 17 of 20 -> 80 %, std 5 points
    assert "| no drift | **80.0 ± 5.0 (3)** | **45.0 ± 5.0 (3)** |" in md
    assert "| drift | 60.0 ± 5.0 (3) | 40.0 ± 5.0 (3) |" in md
    cmp = {c["column"]: c for c in t.comparisons}
    assert cmp["C3DM"]["real"] and cmp["C3DM"]["diff"] == pytest.approx(0.2)
    assert not cmp["C3DM-Mask"]["real"]  # 45 vs 40 % on 60 episodes each: not a clear gap


def test_panels_keep_configurations_apart(drift_rows):
    lay = T.layout(drift_rows, {"rows": "drift"})
    assert lay.columns == ["method", "constrain"]  # filled in from what varies
    tabs = T.build_tables(drift_rows, {"rows": ["drift"], "columns": ["seed"]})
    assert {t.title for t in tabs} == {"C3DM", "C3DM-Mask"}  # constrain became a panel


def test_models_on_several_tasks_are_compared_within_each_task():
    """Rows of two models on two tasks: bold and the comparison are per task (a model is not
    compared with itself on the other task), and the footer says so."""
    ks = {("c3dm", "kitting-part"): 18, ("diffusion-policy", "kitting-part"): 2,
          ("c3dm", "hang-cup"): 12, ("diffusion-policy", "hang-cup"): 10}
    rows = [make_row(f"{m}-{task}-{seed}", {"task": task, "method": m, "seed": seed},
                     outcomes(k, 20)) for (m, task), k in ks.items() for seed in (0, 1)]
    (t,) = T.build_tables(rows, {"rows": ["task", "method"]})
    assert t.group_axes == ["task"] and t.corner == "method · task"
    best = sorted(t.row_label(rk) for rk in t.row_keys for ck in t.col_keys
                  if t.cells[(rk, ck)].best)
    assert best == ["C3DM · hang-cup", "C3DM · kitting-part"]
    pairs = {(c["best"], c["runner_up"]) for c in t.comparisons}
    assert pairs == {("C3DM · kitting-part", "Diffusion Policy · kitting-part"),
                     ("C3DM · hang-cup", "Diffusion Policy · hang-cup")}
    assert "the best of each column among the rows of one task" in T.to_markdown([t])
    (one,) = T.build_tables([r for r in rows if r["spec"]["method"] == "c3dm"],
                            {"rows": ["task", "method"]})  # one model: the tasks compared
    assert one.group_axes == [] and len(one.comparisons) == 1


def test_running_cells_and_lower_is_better(drift_rows):
    rows = drift_rows[:3] + [make_row("q", {"task": "synthetic", "drift": True, "seed": 7}, [],
                                      status="running")]
    (t,) = T.build_tables(rows)
    assert T.cell_text(t.metric, next(iter(t.cells.values()))) == "60.0 ± 5.0 (3/4)"
    waiting = [make_row("w", {"task": "synthetic", "seed": 0}, [], status="queued")]
    (t,) = T.build_tables(waiting)
    assert T.cell_text(t.metric, next(iter(t.cells.values()))) == "— (0/1)"
    err = [make_row(f"e{i}", {"task": "synthetic", "drift": d, "seed": 0}, outcomes(1, 4),
                    pick_pos_err_cm=v) for i, (d, v) in enumerate(((True, 2.0), (False, 5.0)))]
    (t,) = T.build_tables(err, {"metric": "pick_pos_err_cm"})
    best = [t.row_label(rk) for rk in t.row_keys for ck in t.col_keys
            if t.cells[(rk, ck)].best]
    assert best == ["drift"]  # the lower error


def test_csv_json_exports(drift_rows):
    tabs = T.build_tables(drift_rows, HINTS)
    lines = list(csv.DictReader(io.StringIO(T.to_csv(tabs))))
    assert len(lines) == 4 and set(lines[0]) == set(T.CSV_FIELDS)
    first = next(x for x in lines if x["row"] == "no drift" and x["column"] == "C3DM")
    assert float(first["mean"]) == pytest.approx(0.8) and first["n_episodes"] == "60"
    assert float(first["ci95_lo"]) < 0.8 < float(first["ci95_hi"]) and first["best"] == "1"
    data = json.loads(T.to_json(tabs, sweep={"name": "x"}))
    assert data["sweep"]["name"] == "x" and len(data["tables"][0]["cells"]) == 4
    assert data["tables"][0]["comparisons"][0]["ci95"]


def test_latex_export(drift_rows, tmp_path):
    tex = T.to_latex(T.build_tables(drift_rows, HINTS), label="tab:drift")
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert "\\textbf{80.0 $\\pm$ 5.0 (3)}" in tex and "\\label{tab:drift}" in tex
    if shutil.which("pdflatex") is None:
        pytest.skip("pdflatex is not on PATH (apt-get install texlive-latex-extra to run "
                    "the compile check)")
    doc = tmp_path / "t.tex"
    doc.write_text("\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}\n"
                   f"{tex}\n\\end{{document}}\n")
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name],
                       cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout[-2000:]
    assert (tmp_path / "t.pdf").exists()
