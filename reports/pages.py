"""HTML pages as pure functions returning strings: the coordinator serves them, ``c3dm report``
writes them to files.

* :func:`index_page` ``(sweeps)`` — ``GET /``: sweeps newest first, status, progress;
* :func:`sweep_page` ``(sweep, rows)`` — ``GET /sweeps/{id}/report``: tables, comparisons,
  plots, fixation strips, paper check, the runs with links to their pages; for a sweep still
  running it says so, shows what has finished and reloads itself every 30 s;
* :func:`run_page` ``(row)`` — ``GET /runs/{id}`` as HTML: spec, metrics, loss curve (from
  ``row["train"]``), fixation strip, artifact links.

Pages are self-contained: inline CSS, plots as inline SVG, images as ``data:`` URIs (when the
row carries ``fixation_png`` bytes) or links to the run's own artifacts; no script, no external
asset, so they work offline. Links are made by a :class:`Links` object: the default one gives
the coordinator's routes; :class:`FileLinks` the files ``c3dm report`` writes.
"""

from __future__ import annotations

import base64
import os
import time
from collections.abc import Sequence
from html import escape
from pathlib import Path
from urllib.parse import quote

from reports import rows as R
from reports import tables as T
from reports.stats import fmt, unit

ARTIFACTS = ("fixation.rrd", "rollouts.mcap", "fixation.png", "metrics.json", "episodes.jsonl",
             "train.jsonl", "spec.json", "log.txt")
REFRESH_S = 30


class Links:
    """The coordinator's routes."""

    def index(self) -> str:
        return "/"

    def sweep(self, sweep_id) -> str:
        return f"/sweeps/{quote(str(sweep_id))}/report"

    def export(self, sweep_id, fmt_: str) -> str:
        return f"/sweeps/{quote(str(sweep_id))}/report.{fmt_}"

    def run(self, run_id) -> str:
        return f"/runs/{quote(str(run_id))}"

    def artifact(self, row: dict, name: str) -> str:
        base = row.get("artifacts_url") or f"/runs/{quote(str(row['run_id']))}/artifacts/"
        return base + quote(name)


class FileLinks(Links):
    """Links between the files of a report folder (``c3dm report --out DIR``)."""

    def __init__(self, root: str | Path, here: str | Path | None = None):
        self.root, self.here = Path(root), Path(here or root)

    def _rel(self, path: Path) -> str:
        return quote(Path(os.path.relpath(path, self.here)).as_posix())

    def index(self) -> str:
        return self._rel(self.root / "index.html")

    def sweep(self, sweep_id) -> str:
        return self.index()

    def export(self, sweep_id, fmt_: str) -> str:
        return self._rel(self.root / f"report.{fmt_}")

    def run(self, run_id) -> str:
        return self._rel(self.root / "runs" / f"{run_id}.html")

    def artifact(self, row: dict, name: str) -> str:
        folder = row.get("folder")
        if folder is None:
            return super().artifact(row, name)
        return self._rel(Path(folder).resolve() / name)

    def for_run_page(self) -> FileLinks:
        return FileLinks(self.root, self.root / "runs")


CSS = """
*{box-sizing:border-box}
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;
color:#1b1f24;background:#fafbfc}
main{max-width:1100px;margin:0 auto;padding:12px 16px 48px}h1{font-size:1.5em;margin:.4em 0}
h2{font-size:1.2em;margin:1.6em 0 .5em;border-bottom:1px solid #d8dee4}
h3{font-size:1em;margin:1em 0 .4em}a{color:#0b62c4}nav{font-size:.9em;margin:.3em 0}
.scroll{overflow-x:auto;-webkit-overflow-scrolling:touch}
table{border-collapse:collapse;margin:.4em 0;background:#fff;font-variant-numeric:tabular-nums}
th,td{border:1px solid #d8dee4;padding:4px 8px;text-align:right;white-space:nowrap}
th:first-child,td:first-child{text-align:left}thead th{background:#f0f3f6}
td.best{font-weight:700;background:#eef7ee}
.kv td{text-align:left;white-space:normal;word-break:break-all}
.badge{display:inline-block;padding:1px 8px;border-radius:10px;font-size:.85em;color:#fff;
background:#6e7781}
.succeeded{background:#1a7f37}.running{background:#0969da}.queued{background:#6e7781}
.failed{background:#cf222e}.cancelled{background:#9a6700}
.bar{display:inline-block;width:120px;height:10px;background:#e6e9ed;border-radius:5px;vertical-align:middle}
.bar span{display:block;height:100%;background:#2da44e;border-radius:5px}
.note{background:#fff8c5;border:1px solid #e9d77a;padding:6px 10px;border-radius:4px}
svg.plot{width:100%;max-width:820px;height:auto;display:block;background:#fff}img.strip{max-width:100%;height:auto;display:block;background:#fff}
figure{margin:.6em 0}figcaption{font-size:.85em;color:#57606a}ul.cmp li{margin:.2em 0}
small,.muted{color:#57606a}@media (max-width:600px){body{font-size:14px}main{padding:8px}
th,td{padding:3px 5px}
"""


def _page(title: str, body: str, refresh: int | None = None) -> str:
    meta = f'<meta http-equiv="refresh" content="{refresh}">' if refresh else ""
    return ("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"{meta}<title>{escape(title)}</title><style>{CSS}</style></head>"
            f"<body><main>\n{body}\n</main></body></html>\n")


def _badge(status) -> str:
    s = escape(str(status or "unknown"))
    return f'<span class="badge {s}">{s}</span>'


def _bar(progress: float) -> str:
    p = max(0.0, min(1.0, float(progress or 0)))
    return f'<span class="bar" title="{100 * p:.0f} %"><span style="width:{100 * p:.1f}%">' \
           f"</span></span> {100 * p:.0f} %"


def _counts(counts: dict | None) -> str:
    if not counts:
        return ""
    return " · ".join(f"{n} {escape(k)}" for k, n in counts.items() if n)


def _created(v) -> str:
    if isinstance(v, int | float):
        return time.strftime("%Y-%m-%d %H:%M:%SZ", time.gmtime(v))
    return str(v or "")


def _progress(sweep: dict) -> float:
    if sweep.get("progress") is not None:
        return float(sweep["progress"])
    c = sweep.get("counts") or {}
    total = sum(c.values())
    done = sum(c.get(k, 0) for k in ("succeeded", "failed", "cancelled"))
    return done / total if total else 0.0


def index_page(sweeps: Sequence[dict], links: Links | None = None) -> str:
    """``GET /``: every sweep (``{"id", "name", "status", "created", "counts",
    "progress"}``), newest first."""
    links = links or Links()
    items = sorted(sweeps, key=lambda s: _created(s.get("created")), reverse=True)
    body = ["<h1>C3DM Lab — sweeps</h1>"]
    if not items:
        body.append("<p>No sweeps yet. Post one: <code>curl -X POST localhost:8321/sweeps "
                    "-H 'Content-Type: application/json' -d @sweeps/quickstart.json</code></p>")
    else:
        body.append('<div class="scroll"><table><thead><tr><th>sweep</th><th>status</th>'
                    "<th>progress</th><th>runs</th><th>created</th></tr></thead><tbody>")
        for s in items:
            body.append(
                f'<tr><td><a href="{escape(links.sweep(s.get("id")))}">'
                f'{escape(str(s.get("name") or s.get("id")))}</a></td>'
                f'<td>{_badge(s.get("status"))}</td><td>{_bar(_progress(s))}</td>'
                f'<td>{_counts(s.get("counts"))}</td><td>{escape(_created(s.get("created")))}'
                "</td></tr>")
        body.append("</tbody></table></div>")
    return _page("C3DM Lab — sweeps", "\n".join(body))


def table_html(t: T.Table) -> str:
    head = "".join(f"<th>{escape(x)}</th>" for x in
                   [t.corner] + [t.col_label(ck) for ck in t.col_keys])
    out = ['<div class="scroll"><table class="report">', f"<thead><tr>{head}</tr></thead><tbody>"]
    for rk in t.row_keys:
        tds = [f"<th>{escape(t.row_label(rk))}</th>"]
        for ck in t.col_keys:
            c = t.cells.get((rk, ck))
            cls = ' class="best"' if c is not None and c.best else ""
            tip = ""
            if c is not None and c.stats.ci95 is not None:
                lo, hi = c.stats.ci95
                tip = (f' title="95 % interval [{fmt(t.metric, lo)}, {fmt(t.metric, hi)}]; '
                       f'{c.stats.n_episodes} episodes"')
            tds.append(f"<td{cls}{tip}>{escape(T.cell_text(t.metric, c))}</td>")
        out.append("<tr>" + "".join(tds) + "</tr>")
    out.append("</tbody></table></div>")
    if t.comparisons:
        out.append('<ul class="cmp">' + "".join(
            f"<li>{escape(T.comparison_text(t.metric, c))}</li>" for c in t.comparisons)
            + "</ul>")
    return "\n".join(out)


def _img(row: dict, links: Links, alt: str) -> str:
    png = row.get("fixation_png")
    src = ("data:image/png;base64," + base64.b64encode(png).decode()) if png else \
        links.artifact(row, "fixation.png")
    return f'<img class="strip" src="{escape(src)}" alt="{escape(alt)}" loading="lazy">'


def _cell_of(row: dict, axes: Sequence[str]) -> str:
    return R.label(axes, R.axis_value(row["spec"], axes)) if axes else ""


def sweep_page(sweep: dict, rows: Sequence[dict], links: Links | None = None,
               report=None, figures=None, strips: int | None = None) -> str:
    """``GET /sweeps/{id}/report`` for a finished sweep or one still running."""
    from reports import plots
    from reports.build import build_report

    links = links or Links()
    rep = report or build_report(sweep, rows)
    sid, name = sweep.get("id"), str(sweep.get("name") or sweep.get("id"))
    status = sweep.get("status") or "unknown"
    live = status in ("queued", "running")
    done = [r for r in rows if R.is_finished(r)]
    b = [f'<nav><a href="{escape(links.index())}">all sweeps</a></nav>',
         f"<h1>Sweep {escape(name)}</h1>",
         f"<p>{_badge(status)} {_bar(_progress(sweep))} {_counts(sweep.get('counts'))}"
         f" · created {escape(_created(sweep.get('created')))}</p>",
         "<p>Exports: " + " · ".join(
             f'<a href="{escape(links.export(sid, f))}">report.{f}</a>'
             for f in ("csv", "md", "tex", "json")) + "</p>"]
    if live:
        b.append(f'<p class="note">This sweep is still running: {len(done)} of {len(rows)} '
                 f"runs have finished and the tables show those. The page reloads every "
                 f"{REFRESH_S} s.</p>")
    b.append("<h2>Tables</h2>")
    if not rep.tables:
        b.append("<p>No runs yet.</p>")
    for t in rep.tables:
        if t.title:
            b.append(f"<h3>{escape(t.title)}</h3>")
        b.append(table_html(t))
    if rep.tables:
        title = escape(T._metric_title(rep.layout.metric))
        b.append(f"<p><small>Cells: mean ± std over seeds of {title}"
                 f" (n finished runs; n/m where m are planned); {escape(T.best_note(rep.tables))}; "
                 "hover a cell for its 95 % bootstrap interval (over seeds and episodes)."
                 "</small></p>")
    b.append("<h2>Plots</h2>")
    if figures is None:
        figures = plots.report_figures(rows, rep.layout, rep.grid) if done else []
    if not figures:
        b.append("<p>No finished runs to plot yet.</p>" if not done else
                 "<p>Nothing varies to plot.</p>")
    for kind, fig in figures:
        b.append(f'<figure>{plots.svg_text(fig)}<figcaption>{escape(kind)} plot of '
                 f"{escape(rep.layout.metric)}</figcaption></figure>")
    chosen = plots.strip_runs(
        done, rep.layout, strips or plots.STRIP_LIMIT, has_image=lambda r: bool(
            r.get("fixation_png") or "fixation.png" in r.get("artifacts", ARTIFACTS)))
    if chosen:
        b.append("<h2>Fixation strips</h2>")
        for r in chosen:
            label = _cell_of(r, (rep.layout.rows + rep.layout.columns + rep.layout.panels))
            b.append(f'<figure>{_img(r, links, "fixation strip of " + r["run_id"])}'
                     f'<figcaption><a href="{escape(links.run(r["run_id"]))}">'
                     f'{escape(r["run_id"])}</a> {escape(label)} · seed '
                     f'{escape(str(r["spec"].get("seed")))}</figcaption></figure>')
    if rep.paper:
        b.append(paper_html(rep.paper))
    b.append("<h2>Runs</h2>")
    b.append(_runs_table(rows, rep.layout, links))
    return _page(f"Sweep {name}", "\n".join(b), refresh=REFRESH_S if live else None)


def _runs_table(rows, lay, links) -> str:
    if not rows:
        return "<p>No runs yet.</p>"
    metric = lay.metric if lay else "success_rate"
    axes = (lay.rows + lay.columns + lay.panels) if lay else []
    out = ['<div class="scroll"><table><thead><tr><th>run</th><th>status</th><th>cell</th>'
           f"<th>seed</th><th>{escape(metric)}</th><th>episodes</th></tr></thead><tbody>"]
    for r in rows:
        m = r.get("metrics") or {}
        out.append(f'<tr><td><a href="{escape(links.run(r["run_id"]))}">'
                   f'{escape(str(r["run_id"]))}</a></td><td>{_badge(r.get("status"))}</td>'
                   f"<td>{escape(_cell_of(r, axes))}</td>"
                   f'<td>{escape(str(r["spec"].get("seed")))}</td>'
                   f"<td>{escape(fmt(metric, m.get(metric)) if m else '—')}</td>"
                   f"<td>{escape(str(m.get('episodes', '—')))}</td></tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def paper_html(p: dict) -> str:
    out = ["<h2>Paper check</h2>",
           f"<p>Source: <code>{escape(p['source'])}</code>, {escape(p['citation'])}.</p>"]
    if p["profiles"] != ["paper"]:
        out.append(f'<p class="note">These runs use the {escape(", ".join(p["profiles"]))} '
                   "profile; the paper's settings are the <code>paper</code> profile, so the "
                   "numbers are not expected to match.</p>")
    if p["cells"]:
        out.append('<div class="scroll"><table><thead><tr><th>cell</th><th>paper</th>'
                   "<th>ours</th><th>ours, 95 % interval</th><th>verdict</th></tr></thead>"
                   "<tbody>")
        for c in p["cells"]:
            o = c["ours"]
            paper = ("~" if c["approx"] else "") + _pct(c["paper"]) + (
                f" ± {100 * c['paper_std']:.0f}" if c["paper_std"] is not None else "")
            ours = "—" if o["mean"] is None else _pct(o["mean"]) + (
                f" ± {100 * o['std']:.1f}" if o["std"] is not None else "") + f" ({o['n_runs']})"
            ci = "—" if o["ci95"] is None else f"[{_pct(o['ci95'][0])}, {_pct(o['ci95'][1])}]"
            out.append(f"<tr><th>{escape(c['label'])}</th><td>{escape(paper)}</td>"
                       f"<td>{escape(ours)}</td><td>{escape(ci)}</td>"
                       f'<td style="text-align:left">{escape(c["verdict"])}</td></tr>')
        out.append("</tbody></table></div>")
    if p["claims"]:
        out.append("<ul>")
        for cl in p["claims"]:
            if cl.get("diff") is None:
                out.append(f"<li>{escape(cl['label'])}: {escape(cl['detail'])}</li>")
            else:
                lo, hi = cl["ci95"]
                out.append(f"<li>{escape(cl['label'])}: <b>{escape(cl['verdict'])}</b> "
                           f"({escape(cl['detail'])}: {100 * cl['diff']:+.1f} pts "
                           f"[{100 * lo:+.1f}, {100 * hi:+.1f}])</li>")
        out.append("</ul>")
    return "\n".join(out)


def loss_svg(train: Sequence[dict], width: int = 640, height: int = 220) -> str:
    """The loss per epoch as a small inline SVG (no matplotlib needed)."""
    pts = [(float(t["epoch"]), float(t["loss"])) for t in train
           if isinstance(t.get("loss"), int | float)]
    if not pts:
        return "<p>No training rows.</p>"
    x0, x1 = min(p[0] for p in pts), max(p[0] for p in pts)
    y0, y1 = min(p[1] for p in pts), max(p[1] for p in pts)
    x1, y1 = (x1 if x1 > x0 else x0 + 1), (y1 if y1 > y0 else y0 + 1e-9)
    left, right, top, bottom = 56, 12, 12, 30
    w, h = width - left - right, height - top - bottom

    def xy(x, y):
        return left + w * (x - x0) / (x1 - x0), top + h * (1 - (y - y0) / (y1 - y0))

    poly = " ".join(f"{a:.1f},{b:.1f}" for a, b in (xy(x, y) for x, y in pts))
    return (f'<svg class="plot loss" viewBox="0 0 {width} {height}" role="img" '
            f'aria-label="training loss per epoch">'
            f'<rect x="{left}" y="{top}" width="{w}" height="{h}" fill="#fff" stroke="#d8dee4"/>'
            f'<polyline points="{poly}" fill="none" stroke="#0969da" stroke-width="1.5"/>'
            f'<text x="{left - 4}" y="{top + 10}" font-size="11" text-anchor="end">{y1:.3g}</text>'
            f'<text x="{left - 4}" y="{top + h}" font-size="11" text-anchor="end">{y0:.3g}</text>'
            f'<text x="{left}" y="{height - 10}" font-size="11">epoch {x0:.0f}</text>'
            f'<text x="{left + w}" y="{height - 10}" font-size="11" text-anchor="end">'
            f"epoch {x1:.0f}</text>"
            f'<text x="{left + w / 2}" y="{height - 10}" font-size="11" text-anchor="middle">'
            f"loss (final {pts[-1][1]:.4g})</text></svg>")


def _kv(d: dict) -> str:
    rows = "".join(f"<tr><th>{escape(str(k))}</th><td>{escape(_val(v))}</td></tr>"
                   for k, v in d.items())
    return f'<div class="scroll"><table class="kv"><tbody>{rows}</tbody></table></div>'


def _val(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_val(x)}" for k, x in v.items())
    return str(v)


def run_page(row: dict, links: Links | None = None, sweep: dict | None = None) -> str:
    """``GET /runs/{id}`` as HTML (``row``: the row shape of :mod:`reports.rows`; ``train``
    draws the loss curve; a ``progress`` dict, if any, is shown for a live run)."""
    links = links or Links()
    rid = str(row["run_id"])
    spec, m = row.get("spec") or {}, row.get("metrics")
    model = R.label(["method", "constrain"], [spec.get("method"), spec.get("constrain")])
    nav = f'<a href="{escape(links.index())}">all sweeps</a>'
    if sweep:
        nav += (f' · <a href="{escape(links.sweep(sweep.get("id")))}">sweep '
                f'{escape(str(sweep.get("name") or sweep.get("id")))}</a>')
    b = [f"<nav>{nav}</nav>", f"<h1>Run {escape(rid)}</h1>",
         f"<p>{_badge(row.get('status'))} {escape(model)} on {escape(str(spec.get('task')))}"
         f" · seed {escape(str(spec.get('seed')))}</p>"]
    if row.get("progress"):
        b.append(f'<p class="note">Progress: {escape(_val(row["progress"]))}</p>')
    b.append("<h2>Metrics</h2>")
    if m:
        lo, hi = (m.get("success_ci95") or [None, None])[:2]
        b.append(f"<p><b>success {_pct(m.get('success_rate'))}</b> "
                 f"({m.get('successes')} of {m.get('episodes')} episodes; 95 % Wilson interval "
                 f"[{_pct(lo)}, {_pct(hi)}])</p>")
        shown = {k: v for k, v in m.items() if k not in ("cache_keys",)}
        b.append(_kv({k + (f" ({unit(k)})" if unit(k) and unit(k) != "%" else ""): v
                      for k, v in shown.items()}))
    else:
        b.append(f"<p>No metrics yet (the run is {escape(str(row.get('status')))}).</p>")
    b.append("<h2>Loss curve</h2>")
    b.append(loss_svg(row.get("train") or []))
    b.append("<h2>Fixation strip</h2>")
    if row.get("fixation_png") or "fixation.png" in row.get("artifacts", ARTIFACTS if m else ()):
        b.append(f"<figure>{_img(row, links, 'fixation strip of run ' + rid)}<figcaption>The "
                 "first evaluation episode: the window at each refinement step.</figcaption>"
                 "</figure>")
    else:
        b.append("<p>No fixation strip yet.</p>")
    b.append("<h2>Spec</h2>")
    b.append(_kv(spec))
    b.append("<h2>Artifacts</h2>")
    present = row.get("artifacts", ARTIFACTS if m else ("spec.json", "log.txt"))
    items = [f'<li><a href="{escape(links.artifact(row, n))}">{escape(n)}</a>'
             + (" — open with <code>rerun fixation.rrd</code>" if n == "fixation.rrd" else "")
             + (" — the rollouts (MCAP; Foxglove or <code>c3dm</code>'s reader)"
                if n == "rollouts.mcap" else "") + "</li>"
             for n in ARTIFACTS if n in present]
    b.append("<ul>" + "".join(items) + "</ul>" if items else "<p>No artifacts yet.</p>")
    return _page(f"Run {rid}", "\n".join(b), refresh=REFRESH_S
                 if row.get("status") in ("queued", "running") else None)
