"""A sweep's report from its rows: the layout, tables, paper check and exports in one place,
and :func:`write_report` that puts the files of a report into a folder (``c3dm report``)."""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from c3dm.vocab import RUN_STATUSES as STATUSES
from reports import tables as T
from reports.paper import paper_check, paper_key
from reports.stats import N_BOOT

EXPORTS = {"csv": "text/csv; charset=utf-8", "md": "text/markdown; charset=utf-8",
           "tex": "application/x-tex; charset=utf-8", "json": "application/json"}


@dataclass
class Report:
    sweep: dict
    rows: list[dict]
    layout: T.Layout | None
    tables: list[T.Table]
    paper: dict | None

    @property
    def grid(self) -> dict | None:
        return sweep_grid(self.sweep)


def sweep_grid(sweep: dict | None) -> dict | None:
    """The sweep's grid (``sweep["grid"]`` or ``sweep["spec"]["grid"]``): the axis order."""
    if not sweep:
        return None
    return sweep.get("grid") or (sweep.get("spec") or {}).get("grid")


def hints_of(sweep: dict | None) -> dict:
    if not sweep:
        return {}
    return sweep.get("report") or (sweep.get("spec") or {}).get("report") or {}


def build_report(sweep: dict, rows: Sequence[dict], n_boot: int = N_BOOT,
                 seed: int = 0) -> Report:
    rows = list(rows)
    hints = hints_of(sweep)
    lay = T.layout(rows, hints) if rows else None
    tables = T.build_tables(rows, hints, sweep_grid(sweep), n_boot, seed, lay) if rows else []
    key = paper_key({"name": sweep.get("name"), "report": hints})
    paper = paper_check(rows, key) if key else None
    return Report(sweep, rows, lay, tables, paper)


def export(report: Report, fmt: str) -> str:
    """The report as ``csv``, ``md``, ``tex`` or ``json`` text (``/sweeps/{id}/report.<fmt>``)."""
    name = str(report.sweep.get("name") or "report")
    if fmt == "csv":
        return T.to_csv(report.tables)
    if fmt == "md":
        head = f"# {name}\n\n"
        body = T.to_markdown(report.tables) if report.tables else "No runs yet.\n"
        return head + body + (_paper_md(report.paper) if report.paper else "")
    if fmt == "tex":
        label = "tab:" + "".join(ch if ch.isalnum() or ch == "-" else "-" for ch in name)
        return T.to_latex(report.tables, label=label)
    if fmt == "json":
        return T.to_json(report.tables, sweep=_sweep_summary(report.sweep),
                         layout=report.layout.to_dict() if report.layout else None,
                         paper_check=report.paper)
    raise ValueError(f"unknown export {fmt!r}; choose from {', '.join(EXPORTS)}")


def _sweep_summary(sweep: dict) -> dict:
    return {k: sweep.get(k) for k in ("id", "name", "status", "created", "counts", "progress")}


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f} %"


def _paper_md(p: dict) -> str:
    out = ["", "## Paper check", "", f"Source: {p['source']}, {p['citation']}.", ""]
    if p["profiles"] != ["paper"]:
        out += [f"Our runs use the {', '.join(p['profiles'])} profile; the paper's settings "
                "are the `paper` profile, so differences are expected.", ""]
    if p["cells"]:
        out += ["| cell | paper | ours (mean ± std, n) | ours 95 % interval | verdict |",
                "|---|---:|---:|---:|---|"]
        for c in p["cells"]:
            o = c["ours"]
            paper = ("~" if c["approx"] else "") + _pct(c["paper"]) + (
                f" ± {100 * c['paper_std']:.0f}" if c["paper_std"] is not None else "")
            ours = "—" if o["mean"] is None else (
                _pct(o["mean"]) + (f" ± {100 * o['std']:.1f}" if o["std"] is not None else "")
                + f" ({o['n_runs']})")
            ci = "—" if o["ci95"] is None else f"[{_pct(o['ci95'][0])}, {_pct(o['ci95'][1])}]"
            out.append(f"| {c['label']} | {paper} | {ours} | {ci} | {c['verdict']} |")
        out.append("")
    for cl in p["claims"]:
        if cl.get("diff") is None:
            out.append(f"- {cl['label']}: {cl['detail']}")
        else:
            lo, hi = cl["ci95"]
            out.append(f"- {cl['label']}: {cl['verdict']} ({cl['detail']}: "
                       f"{100 * cl['diff']:+.1f} pts [{100 * lo:+.1f}, {100 * hi:+.1f}])")
    return "\n".join(out) + "\n"


def sweep_from_rows(rows: Sequence[dict], name: str, hints: dict | None = None,
                    grid: dict | None = None, sweep_id: str = "local") -> dict:
    """A sweep dict for rows that did not come from the coordinator (run folders)."""
    counts = {s: 0 for s in STATUSES}
    for r in rows:
        counts[r.get("status", "succeeded")] = counts.get(r.get("status", "succeeded"), 0) + 1
    total = len(rows)
    ended = counts["succeeded"] + counts["failed"] + counts["cancelled"]
    status = ("succeeded" if counts["succeeded"] == total and total else
              "running" if ended < total else "failed" if counts["failed"] else "cancelled")
    return {"id": sweep_id, "name": name, "status": status,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "counts": counts, "progress": ended / total if total else 0.0,
            "report": hints or {}, "grid": grid}


def write_report(out: str | Path, sweep: dict, rows: Sequence[dict], links=None,
                 run_pages: bool = True) -> list[Path]:
    """Write ``report.{md,csv,tex,json}``, the plots (``<name>.png``, ``.svg``), the fixation
    strips, ``index.html`` (the sweep page) and ``runs/<id>.html``; returns the paths."""
    from reports import pages, plots

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = build_report(sweep, rows)
    written = []
    for fmt in EXPORTS:
        p = out / f"report.{fmt}"
        p.write_text(export(rep, fmt), encoding="utf-8")
        written.append(p)
    figures = plots.report_figures(rep.rows, rep.layout, rep.grid) if rep.rows else []
    strip = plots.fixation_strips(rep.rows, lay=rep.layout)
    for name, fig in figures + ([("fixation", strip)] if strip is not None else []):
        written += plots.save(fig, out / name)
    links = links or pages.FileLinks(out)
    html = pages.sweep_page(sweep, rows, links=links, report=rep, figures=figures)
    (out / "index.html").write_text(html, encoding="utf-8")
    written.append(out / "index.html")
    if run_pages:
        (out / "runs").mkdir(exist_ok=True)
        for r in rows:
            p = out / "runs" / f"{r['run_id']}.html"
            p.write_text(pages.run_page(r, links=links.for_run_page()), encoding="utf-8")
            written.append(p)
    (out / "report-meta.json").write_text(json.dumps(
        {"sweep": _sweep_summary(sweep), "files": [p.name for p in written]}, indent=2) + "\n")
    return written
