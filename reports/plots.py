"""Figures (matplotlib ``Figure`` objects on the Agg canvas, never ``pyplot``: no global
state, safe in a server's threads): a metric against a numeric axis with one line per series
and its 95 % interval band, grouped bars, and fixation strips of chosen runs.

Every line carries a ``gid`` (``series-<i>``, its band ``band-<i>``) and every bar one
(``series-<i>-bar-<j>``), and the legend the series labels, so the SVG output can be checked
(and styled) by series. :func:`save` writes PNG and SVG;
:func:`svg_text` gives an SVG to inline in a page (no XML prolog, no external references).
"""

from __future__ import annotations

import io
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from matplotlib.figure import Figure  # noqa: E402

from reports import rows as R  # noqa: E402
from reports.stats import N_BOOT, aggregate, higher_is_better, unit  # noqa: E402
from reports.tables import Layout, _metric_title, layout  # noqa: E402

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")


def _scale(metric: str) -> float:
    return 100.0 if unit(metric) == "%" else 1.0


def _series(rows: Sequence[dict], lay: Layout, grid: dict | None):
    """``[(label, {x_or_group_value: rows})]`` in display order."""
    out: dict[tuple, dict] = {}
    for r in rows:
        sk = R.axis_value(r["spec"], lay.series)
        x = R.spec_get(r["spec"], lay.x) if lay.x else None
        out.setdefault(sk, {}).setdefault(x, []).append(r)
    keys = R.sort_values(lay.series, out, grid)
    return [(R.label(lay.series, k) if lay.series else lay.metric, out[k]) for k in keys]


def line_plot(rows: Sequence[dict], lay: Layout | None = None, grid: dict | None = None,
              title: str = "", n_boot: int = N_BOOT, seed: int = 0) -> Figure:
    """``lay.metric`` against the numeric axis ``lay.x``: a line per series (mean over seeds,
    markers at each value) and a band for its 95 % interval."""
    lay = lay or layout(rows)
    if lay.x is None:
        raise ValueError("a line plot needs a numeric axis (demos, timesteps ...)")
    k = _scale(lay.metric)
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.add_subplot()
    for i, (name, by_x) in enumerate(_series(rows, lay, grid)):
        pts = []
        for xv in sorted(by_x):
            s = aggregate(by_x[xv], lay.metric, n_boot, seed)
            if s.mean is not None:
                pts.append((xv, s.mean * k, *(v * k for v in s.ci95)))
        if not pts:
            continue
        xs, ms, lo, hi = zip(*pts, strict=True)
        colour = COLOURS[i % len(COLOURS)]
        (line,) = ax.plot(xs, ms, marker="o", color=colour, label=name)
        line.set_gid(f"series-{i}")
        band = ax.fill_between(xs, lo, hi, color=colour, alpha=0.18, linewidth=0)
        band.set_gid(f"band-{i}")
    if lay.x in ("demos", "epochs") and _spread(rows, lay.x) >= 20:
        ax.set_xscale("log")
    ax.set_xlabel(lay.x)
    ax.set_ylabel(_metric_title(lay.metric))
    if unit(lay.metric) == "%":
        ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    _legend(ax)
    ax.set_title(title or f"{_metric_title(lay.metric)} against {lay.x} (bands: 95 % interval)",
                 fontsize="medium")
    return fig


def _legend(ax) -> None:
    """Beside the axes, not over them: with many bars or lines "best" covers some."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              fontsize="small")


def _spread(rows, axis) -> float:
    vals = [R.spec_get(r["spec"], axis) for r in rows
            if isinstance(R.spec_get(r["spec"], axis), int | float)]
    return max(vals) / max(min(vals), 1e-9) if vals else 1.0


def bar_plot(rows: Sequence[dict], lay: Layout | None = None, grid: dict | None = None,
             title: str = "", n_boot: int = N_BOOT, seed: int = 0) -> Figure:
    """Grouped bars: a group per column value (tasks), a bar per row value (methods), the
    95 % interval as an error bar."""
    lay = lay or layout(rows)
    groups_axes = lay.columns
    bars_axes = [a for a in lay.rows + lay.panels if a not in groups_axes]
    by: dict[tuple, dict[tuple, list]] = {}
    for r in rows:
        by.setdefault(R.axis_value(r["spec"], bars_axes), {}).setdefault(
            R.axis_value(r["spec"], groups_axes), []).append(r)
    gkeys = R.sort_values(groups_axes, {g for d in by.values() for g in d}, grid)
    bkeys = R.sort_values(bars_axes, by, grid)
    k = _scale(lay.metric)
    fig = Figure(figsize=(max(6.4, 1.2 * len(gkeys) * max(1, len(bkeys)) / 2), 4.0),
                 layout="constrained")
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(bkeys))
    for i, bk in enumerate(bkeys):
        xs, hs, errs = [], [], [[], []]
        for j, gk in enumerate(gkeys):
            s = aggregate(by[bk].get(gk, []), lay.metric, n_boot, seed)
            if s.mean is None:
                continue
            xs.append(j - 0.4 + width * (i + 0.5))
            hs.append(s.mean * k)
            errs[0].append(max(0.0, (s.mean - s.ci95[0]) * k))
            errs[1].append(max(0.0, (s.ci95[1] - s.mean) * k))
        name = R.label(bars_axes, bk) if bars_axes else lay.metric
        bars = ax.bar(xs, hs, width * 0.95, yerr=errs, capsize=3, label=name,
                      color=COLOURS[i % len(COLOURS)])
        for j, patch in enumerate(bars.patches):
            patch.set_gid(f"series-{i}-bar-{j}")
    ax.set_xticks(range(len(gkeys)))
    ax.set_xticklabels([R.label(groups_axes, g) if groups_axes else "" for g in gkeys],
                       fontsize="small")
    ax.set_ylabel(_metric_title(lay.metric))
    if unit(lay.metric) == "%":
        ax.set_ylim(0, 102)
    ax.grid(axis="y", alpha=0.3)
    _legend(ax)
    better = "higher" if higher_is_better(lay.metric) else "lower"
    ax.set_title(title or f"{_metric_title(lay.metric)} ({better} is better; bars: 95 % "
                          "interval)", fontsize="medium")
    return fig


STRIP_LIMIT = 12


def strip_runs(rows: Sequence[dict], lay: Layout | None, limit: int = STRIP_LIMIT,
               has_image=lambda r: bool(r.get("fixation_png"))) -> list[dict]:
    """The runs whose fixation strips a report shows: the first finished run with an image of
    each cell of the layout (rows, columns, panels), so a study over several tasks shows each
    task's windows; up to ``limit``."""
    if lay is None:
        return []
    axes = lay.rows + lay.columns + lay.panels
    seen, out = set(), []
    for r in rows:
        k = R.axis_value(r["spec"], axes)
        if k not in seen and r.get("metrics") is not None and has_image(r):
            seen.add(k)
            out.append(r)
    return out[:limit]


def fixation_strips(rows: Sequence[dict], run_ids: Sequence[str] | None = None,
                    lay: Layout | None = None) -> Figure | None:
    """The ``fixation.png`` of the runs ``run_ids`` or else of :func:`strip_runs` (the first
    run of each cell of ``lay``, default the layout inferred from ``rows``), stacked with
    their labels; ``None`` when none has an image."""
    from matplotlib.image import imread

    if run_ids is not None:
        chosen = [r for r in rows if r.get("fixation_png") and r["run_id"] in run_ids]
    else:
        chosen = strip_runs(rows, lay or layout(rows))
    if not chosen:
        return None
    images = [imread(io.BytesIO(r["fixation_png"]), format="png") for r in chosen]
    aspect = max(im.shape[1] / im.shape[0] for im in images)
    w = 8.0
    fig = Figure(figsize=(w, len(images) * (w / aspect + 0.35)), layout="constrained")
    for i, (r, im) in enumerate(zip(chosen, images, strict=True)):
        ax = fig.add_subplot(len(images), 1, i + 1)
        ax.imshow(im)
        ax.set_axis_off()
        s = r["spec"]
        model = R.label(["method", "constrain"], [s.get("method"), s.get("constrain")])
        where = " ".join(str(s[k]) for k in ("task", "task_form", "observation") if s.get(k))
        ax.set_title(f"{r['run_id']}: {model} · {where} · seed {s.get('seed')}",
                     fontsize="small")
    return fig


def report_figures(rows: Sequence[dict], lay: Layout | None = None,
                   grid: dict | None = None, n_boot: int = N_BOOT,
                   seed: int = 0) -> list[tuple[str, Figure]]:
    """The figures of a report: ``[("line"|"bars", fig)]`` (a line plot where an axis is
    numeric, grouped bars where a table has columns and several rows), from finished rows."""
    done = [r for r in rows if r.get("metrics") is not None]
    if not done:
        return []
    lay = lay or layout(rows)
    out = []
    if lay.x is not None:
        out.append(("line", line_plot(done, lay, grid, n_boot=n_boot, seed=seed)))
    elif lay.rows or lay.columns:
        out.append(("bars", bar_plot(done, lay, grid, n_boot=n_boot, seed=seed)))
    return out


def save(fig: Figure, base: str | Path) -> list[Path]:
    """``base.png`` and ``base.svg`` (deterministic SVG: fixed ids, no date)."""
    base = Path(base)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = [base.with_suffix(".png"), base.with_suffix(".svg")]
    fig.savefig(out[0], dpi=120)
    out[1].write_text(svg_text(fig, standalone=True), encoding="utf-8")
    return out


def png_bytes(fig: Figure, dpi: int = 110) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def svg_text(fig: Figure, standalone: bool = False) -> str:
    """The figure as SVG. Inline (default): no XML prolog or DOCTYPE, scaled to its box."""
    buf = io.StringIO()
    with matplotlib.rc_context({"svg.hashsalt": "c3dm-reports", "svg.fonttype": "none"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    if standalone:
        return text
    text = text[text.index("<svg"):]
    return re.sub(r'<svg ([^>]*?)width="[^"]*" height="[^"]*"',
                  r'<svg \1class="plot" preserveAspectRatio="xMidYMid meet"', text, count=1)
