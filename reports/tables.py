"""Tables of a metric: rows x columns of cells, laid out from the sweep's ``report`` hints or
inferred from the axes that vary; exports as Markdown, CSV, LaTeX (booktabs) and JSON.

Layout (:func:`layout`):

* ``rows``, ``columns``, ``series`` hints are each an axis name or a list of them (RunSpec
  fields). A list makes one composite header; ``["method", "constrain"]`` reads as the
  paper's model names (C3DM, C3DM-Mask, Diffusion Policy ...).
* What is not given is inferred from the fields that vary across the rows' specs (the seed
  excluded, and fields that other varying fields determine, such as ``noisy_samples`` by
  ``constrain``, dropped). ``constrain`` always travels with ``method``. A numeric axis
  (``demos``, ``timesteps``) becomes the columns (and the x axis of the plot); the first
  other axis in :data:`reports.rows.AXIS_PRIORITY` order the rows; the next one the columns
  when no axis is numeric.
* Varying axes that neither rows nor columns explain split the table into **panels**, one
  table per combination, so that no cell pools runs of different configurations.

Each cell shows "mean ± std (n)" (n = finished runs; success in %), the best cell of each
column in bold (highest, or lowest for errors and times; ties all bold). Under each column the
best cell is compared with the runner-up (:func:`reports.stats.compare`). Where the rows name
a model (``method``, ``constrain``) that varies *and* other axes (a task), "best" and the
comparison are among the rows that share the other axes (:func:`row_groups`): a model is
compared with the other models on its task, not with itself on another task.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from reports import rows as R
from reports.stats import (
    N_BOOT,
    CellStats,
    Comparison,
    aggregate,
    compare,
    fmt,
    higher_is_better,
    unit,
)

DEFAULT_METRIC = "success_rate"
MODEL_AXES = ("method", "constrain")


def _as_list(v) -> list[str]:
    if v is None:
        return []
    return [v] if isinstance(v, str) else list(v)


def _with_method(axes: list[str]) -> list[str]:
    if "constrain" in axes and "method" not in axes:
        i = axes.index("constrain")
        axes = axes[:i] + ["method"] + axes[i:]
    return axes


@dataclass
class Layout:
    metric: str
    rows: list[str]
    columns: list[str]
    panels: list[str]
    series: list[str]
    x: str | None  # numeric axis of the line plot, if any

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def layout(rows: Sequence[dict], hints: dict | None = None) -> Layout:
    """How to lay out a table and a plot of these rows (see the module docstring)."""
    hints = hints or {}
    specs = [r["spec"] for r in rows]
    metric = hints.get("metric") or DEFAULT_METRIC
    free = R.explaining_axes(specs)
    dims: list[list[str]] = []
    for a in free:
        if a in ("method", "constrain"):
            if not any("method" in d for d in dims):
                dims.append(["method", "constrain"] if "constrain" in free else ["method"])
            continue
        dims.append([a])
    dims = [_with_method(d) for d in dims]
    given_r, given_c = _with_method(_as_list(hints.get("rows"))), \
        _with_method(_as_list(hints.get("columns")))
    taken = set(given_r) | set(given_c)
    rest = [d for d in dims if not set(d) & taken]
    numeric = [d for d in rest if len(d) == 1 and R.is_numeric(d[0], specs)]
    other = [d for d in rest if d not in numeric]
    cols = given_c
    rws = given_r
    if not cols and not rws:
        if numeric:
            cols = numeric.pop(0)
            rws = other.pop(0) if other else []
        else:
            rws = other.pop(0) if other else []
            cols = other.pop(0) if other else []
    elif not cols:
        cols = (numeric.pop(0) if numeric else other.pop(0)) if numeric or other else []
    elif not rws:
        rws = (other.pop(0) if other else numeric.pop(0)) if numeric or other else []
    panels = R.explaining_axes(specs, given=rws + cols)
    if "constrain" in panels and "method" not in rws + cols + panels:
        panels = _with_method(panels)
    series = _with_method(_as_list(hints.get("series")))
    x = hints.get("x")
    if x is None:
        for cand in cols + rws + panels:
            if R.is_numeric(cand, specs):
                x = cand
                break
    if not series:
        series = [a for a in rws + cols + panels if a != x]
    return Layout(metric, rws, cols, panels, series, x)


@dataclass
class Cell:
    stats: CellStats
    planned: int  # runs in this cell, finished or not
    best: bool = False


@dataclass
class Table:
    metric: str
    rows_axes: list[str]
    columns_axes: list[str]
    panel: dict[str, Any]
    row_keys: list[tuple]
    col_keys: list[tuple]
    cells: dict[tuple, Cell]  # (row_key, col_key) -> Cell
    comparisons: list[dict] = field(default_factory=list)

    @property
    def title(self) -> str:
        if not self.panel:
            return ""
        return R.label(list(self.panel), list(self.panel.values()))

    def row_label(self, rk: tuple) -> str:
        return R.label(self.rows_axes, rk) if self.rows_axes else "all runs"

    def col_label(self, ck: tuple) -> str:
        return R.label(self.columns_axes, ck) if self.columns_axes else _metric_title(
            self.metric)

    @property
    def corner(self) -> str:
        return R.axes_title(self.rows_axes) or "runs"

    @property
    def group_axes(self) -> list[str]:
        """The row axes that :func:`row_groups` groups by (none: one group)."""
        model = [i for i, a in enumerate(self.rows_axes) if a in MODEL_AXES]
        other = [a for a in self.rows_axes if a not in MODEL_AXES]
        if not model or not other or len({tuple(rk[i] for i in model)
                                          for rk in self.row_keys}) < 2:
            return []
        return other


def row_groups(t: Table) -> list[list[tuple]]:
    """The sets of rows whose cells are compared with each other (in table order): every row,
    or, for rows of several models on several tasks, each task's rows."""
    if not t.group_axes:
        return [list(t.row_keys)]
    idx = [t.rows_axes.index(a) for a in t.group_axes]
    groups: dict[tuple, list[tuple]] = {}
    for rk in t.row_keys:
        groups.setdefault(tuple(rk[i] for i in idx), []).append(rk)
    return list(groups.values())


def best_note(tables: Sequence[Table]) -> str:
    """The footer's words for the bold cells."""
    axes = next((t.group_axes for t in tables if t.group_axes), [])
    return ("bold: the best of each column" +
            (f" among the rows of one {R.axes_title(axes)}" if axes else ""))


def _metric_title(metric: str) -> str:
    u = unit(metric)
    return metric.replace("_", " ") + (f" ({u})" if u else "")


def build_tables(rows: Sequence[dict], hints: dict | None = None,
                 grid: dict[str, list] | None = None, n_boot: int = N_BOOT,
                 seed: int = 0, lay: Layout | None = None) -> list[Table]:
    """One table per panel; unfinished rows count as planned, not in the statistics."""
    if not rows:
        return []
    lay = lay or layout(rows, hints)
    metric = lay.metric
    groups: dict[tuple, dict[tuple, list[dict]]] = {}
    for r in rows:
        pk = R.axis_value(r["spec"], lay.panels)
        key = (R.axis_value(r["spec"], lay.rows), R.axis_value(r["spec"], lay.columns))
        groups.setdefault(pk, {}).setdefault(key, []).append(r)
    tables = []
    for pk in R.sort_values(lay.panels, groups, grid):
        g = groups[pk]
        rks = R.sort_values(lay.rows, (k[0] for k in g), grid)
        cks = R.sort_values(lay.columns, (k[1] for k in g), grid)
        cells = {k: Cell(aggregate(v, metric, n_boot, seed), len(v)) for k, v in g.items()}
        t = Table(metric, lay.rows, lay.columns, dict(zip(lay.panels, pk, strict=True)),
                  rks, cks, cells)
        _mark_best(t, g, n_boot, seed)
        tables.append(t)
    return tables


def _mark_best(t: Table, groups: dict, n_boot: int, seed: int) -> None:
    row_sets = row_groups(t)
    for ck in t.col_keys:
        for rows in row_sets:
            _mark_best_of(t, ck, rows, groups, n_boot, seed)


def _mark_best_of(t: Table, ck: tuple, rows: list[tuple], groups: dict, n_boot: int,
                  seed: int) -> None:
    sign = 1 if higher_is_better(t.metric) else -1
    col = [(rk, t.cells[(rk, ck)]) for rk in rows if (rk, ck) in t.cells
           and t.cells[(rk, ck)].stats.mean is not None]
    if len(col) < 2:
        return
    col.sort(key=lambda x: -sign * x[1].stats.mean)
    top = col[0][1].stats.mean
    if col[-1][1].stats.mean != top:  # all tied: nothing is best
        for _, c in col:
            c.best = c.stats.mean == top
    (best_rk, _), (second_rk, _) = col[0], col[1]
    cmp: Comparison = compare(groups[(best_rk, ck)], groups[(second_rk, ck)], t.metric,
                              n_boot, seed)
    t.comparisons.append({"column": t.col_label(ck), "best": t.row_label(best_rk),
                          "runner_up": t.row_label(second_rk), **cmp.to_dict()})


def cell_text(metric: str, c: Cell | None) -> str:
    """``"79.0 ± 3.1 (3)"``; ``"— (0/2)"`` for a cell whose runs have not finished."""
    if c is None:
        return ""
    s = c.stats
    if s.mean is None:
        return f"— (0/{c.planned})"
    std = f" ± {fmt(metric, s.std)}" if s.std is not None else ""
    n = f"{s.n_runs}" if s.n_runs == c.planned else f"{s.n_runs}/{c.planned}"
    return f"{fmt(metric, s.mean)}{std} ({n})"


def comparison_text(metric: str, c: dict) -> str:
    if c["diff"] is None:
        return ""
    u = "pts" if unit(metric) == "%" else unit(metric)
    lo, hi = c["ci95"]
    verdict = "a real gap" if c["real"] else "not a clear gap (the interval includes 0)"
    paired = " (the same models: paired by seed and episode)" if c.get("paired") else ""
    return (f"{c['column']}: {c['best']} − {c['runner_up']} = {fmt(metric, c['diff'])} {u} "
            f"[{fmt(metric, lo)}, {fmt(metric, hi)}]{paired}, {verdict}").replace("  ", " ")


# --- exports -----------------------------------------------------------------------------

def to_markdown(tables: Sequence[Table]) -> str:
    out = []
    for t in tables:
        if t.title:
            out.append(f"**{t.title}**\n")
        head = [t.corner] + [t.col_label(ck) for ck in t.col_keys]
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "---|" + "---:|" * len(t.col_keys))
        for rk in t.row_keys:
            cells = []
            for ck in t.col_keys:
                c = t.cells.get((rk, ck))
                txt = cell_text(t.metric, c)
                cells.append(f"**{txt}**" if c is not None and c.best else txt)
            out.append("| " + " | ".join([t.row_label(rk)] + cells) + " |")
        out.append("")
        for c in t.comparisons:
            out.append(f"- {comparison_text(t.metric, c)}")
        if t.comparisons:
            out.append("")
    if tables:
        title = _metric_title(tables[0].metric)
        out.append(f"Cells: mean ± std over seeds (finished runs) of {title}"
                   f"; {best_note(tables)}; intervals: 95 % bootstrap over seeds and "
                   "episodes.")
    return "\n".join(out) + "\n"


CSV_FIELDS = ("panel", "row", "column", "metric", "mean", "std", "n_runs", "n_episodes",
              "ci95_lo", "ci95_hi", "best", "runs_planned")


def to_csv(tables: Sequence[Table]) -> str:
    """Long format, one line per cell, raw values (success as a fraction)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for t in tables:
        for rk in t.row_keys:
            for ck in t.col_keys:
                c = t.cells.get((rk, ck))
                if c is None:
                    continue
                s = c.stats
                lo, hi = s.ci95 if s.ci95 else ("", "")
                w.writerow([t.title, t.row_label(rk), t.col_label(ck), t.metric,
                            "" if s.mean is None else repr(s.mean),
                            "" if s.std is None else repr(s.std), s.n_runs, s.n_episodes,
                            lo, hi, int(c.best), c.planned])
    return buf.getvalue()


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
        "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}",
        "±": r"$\pm$", "·": r"$\cdot$", "—": "--", "−": "$-$", "°": r"$^\circ$"}


def tex_escape(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def to_latex(tables: Sequence[Table], caption: str = "", label: str = "tab:report") -> str:
    """One ``table`` environment per panel, ``booktabs`` rules (``\\usepackage{booktabs}``)."""
    out = []
    for i, t in enumerate(tables):
        cap = caption or tex_escape(f"{_metric_title(t.metric)}: mean ± std over seeds (runs)")
        if t.title:
            cap += f" --- {tex_escape(t.title)}"
        out += ["\\begin{table}[t]", "\\centering",
                f"\\caption{{{cap}}}",
                f"\\label{{{label}{'' if len(tables) == 1 else f'-{i + 1}'}}}",
                "\\begin{tabular}{l" + "c" * len(t.col_keys) + "}", "\\toprule",
                " & ".join(tex_escape(x) for x in [t.corner] +
                           [t.col_label(ck) for ck in t.col_keys]) + " \\\\", "\\midrule"]
        for rk in t.row_keys:
            cells = [tex_escape(t.row_label(rk))]
            for ck in t.col_keys:
                c = t.cells.get((rk, ck))
                txt = tex_escape(cell_text(t.metric, c))
                cells.append(f"\\textbf{{{txt}}}" if c is not None and c.best else txt)
            out.append(" & ".join(cells) + " \\\\")
        out += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(out)


def tables_to_dict(tables: Sequence[Table]) -> list[dict]:
    out = []
    for t in tables:
        cells = []
        for rk in t.row_keys:
            for ck in t.col_keys:
                c = t.cells.get((rk, ck))
                if c is not None:
                    cells.append({"row": t.row_label(rk), "column": t.col_label(ck),
                                  "row_values": list(rk), "column_values": list(ck),
                                  "text": cell_text(t.metric, c), "best": c.best,
                                  "runs_planned": c.planned, **c.stats.to_dict()})
        out.append({"metric": t.metric, "panel": t.panel, "title": t.title,
                    "rows_axes": t.rows_axes, "columns_axes": t.columns_axes,
                    "rows": [t.row_label(rk) for rk in t.row_keys],
                    "columns": [t.col_label(ck) for ck in t.col_keys],
                    "cells": cells, "comparisons": t.comparisons})
    return out


def to_json(tables: Sequence[Table], **extra) -> str:
    return json.dumps({**extra, "tables": tables_to_dict(tables)}, indent=2, default=str) + "\n"
