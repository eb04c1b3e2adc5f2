"""The browsable pages and report exports: the store's rows handed to :mod:`reports`.

``GET /`` (sweeps, newest first), ``GET /sweeps/{id}/report`` (tables, plots, runs; live while
the sweep runs: the page refreshes itself), ``GET /runs/{id}`` for a browser (content
negotiation: JSON stays the default) and ``GET /sweeps/{id}/report.{csv,md,tex,json}``. The
report builder reads rows only (:mod:`reports`'s row shape); this module makes them from the
runs' table and their folders.
"""

from __future__ import annotations

import json
from pathlib import Path

from service.api import _resp
from service.errors import ApiError

PAGE_LIMIT = 500  # sweeps on the index page
RUN_FILES = ("fixation.png", "fixation.rrd", "rollouts.mcap", "metrics.json", "log.txt")


def _jsonl(path: Path) -> list[dict] | None:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        return None
    out = []
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line being written
    return out


def _sweep_dict(app, sweep: dict) -> dict:
    from service.api import sweep_view

    view = sweep_view(app, sweep)
    spec = sweep["spec"] or {}
    return {"id": sweep["id"], "name": sweep["name"], "status": sweep["status"],
            "created": sweep["created_at"], "counts": view["counts"],
            "progress": view["progress"], "report": sweep["report"] or {},
            "grid": spec.get("grid") or {}}


def _row(app, run: dict, details: bool = False) -> dict:
    folder = app.data_dir / run["dir"]
    row = {"run_id": run["id"], "status": run["status"], "spec": run["spec"],
           "metrics": run["metrics"], "artifacts_url": f"/runs/{run['id']}/artifacts/",
           "episodes": _jsonl(folder / "episodes.jsonl") if run["metrics"] else None}
    if run["progress"]:
        row["progress"] = run["progress"]
    if details:
        row["train"] = _jsonl(folder / "train.jsonl")
        row["artifacts"] = [n for n in RUN_FILES if (folder / n).is_file()]
    return row


def _sweep_and_rows(req):
    from service.api import _sweep_or_404

    sweep = _sweep_or_404(req)
    runs = req.app.store.all("SELECT * FROM runs WHERE sweep_id = ? ORDER BY seq",
                             (sweep["id"],))
    return _sweep_dict(req.app, sweep), [_row(req.app, r) for r in runs]


def index(req):
    from reports.pages import index_page

    sweeps = req.app.store.all("SELECT * FROM sweeps ORDER BY seq DESC LIMIT ?",
                               (PAGE_LIMIT,))
    html = index_page([_sweep_dict(req.app, s) for s in sweeps])
    return _resp(200, html, content_type="text/html; charset=utf-8")


def sweep_report(req):
    from reports.pages import sweep_page

    sweep, rows = _sweep_and_rows(req)
    return _resp(200, sweep_page(sweep, rows), content_type="text/html; charset=utf-8")


def run_page(req):
    from reports.pages import run_page as page
    from service.api import _run_or_404

    run = _run_or_404(req)
    sweep = req.app.store.one("SELECT * FROM sweeps WHERE id = ?", (run["sweep_id"],))
    html = page(_row(req.app, run, details=True),
                sweep=_sweep_dict(req.app, sweep) if sweep else None)
    return _resp(200, html, content_type="text/html; charset=utf-8")


def export(fmt: str):
    """The handler of ``GET /sweeps/{id}/report.<fmt>``."""
    def handler(req):
        from reports.build import EXPORTS, build_report
        from reports.build import export as render

        if fmt not in EXPORTS:  # the route table lists only known formats
            raise ApiError(404, "not_found", f"no export {fmt!r}")
        sweep, rows = _sweep_and_rows(req)
        return _resp(200, render(build_report(sweep, rows), fmt), content_type=EXPORTS[fmt])

    handler.__name__ = f"export_{fmt}"
    return handler
