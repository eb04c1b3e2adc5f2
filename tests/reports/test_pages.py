"""Pages return complete HTML with the expected headings, for a finished sweep and for one
still running, and reference nothing outside (no http(s) in src/href)."""

import re
from html.parser import HTMLParser

from report_rows import make_row

from reports import pages
from reports.build import build_report, export

EXTERNAL = re.compile(r"""(?:src|href)\s*=\s*["']?\s*(?:https?:)?//""", re.I)
HINTS = {"rows": ["drift"], "columns": ["method", "constrain"]}


class _Headings(HTMLParser):
    def __init__(self):
        super().__init__()
        self.headings, self._tag, self.tables = [], None, 0

    def handle_starttag(self, tag, attrs):
        if tag in ("h1", "h2", "h3"):
            self._tag = tag
            self.headings.append("")
        self.tables += tag == "table"

    def handle_endtag(self, tag):
        if tag == self._tag:
            self._tag = None

    def handle_data(self, data):
        if self._tag:
            self.headings[-1] += data


def _parse(html: str) -> _Headings:
    assert html.startswith("<!doctype html>") and html.rstrip().endswith("</html>")
    assert 'name="viewport"' in html and not EXTERNAL.search(html)
    assert "<script" not in html and "<link" not in html
    p = _Headings()
    p.feed(html)
    return p


def _sweep(status, counts, name="drift-ablation-quick"):
    return {"id": "s1", "name": name, "status": status, "created": "2030-01-02T03:04:05Z",
            "counts": counts, "report": HINTS, "grid": {"drift": [True, False]}}


def test_finished_sweep_page(drift_rows):
    html = pages.sweep_page(_sweep("succeeded", {"succeeded": 12}), drift_rows)
    p = _parse(html)
    assert p.headings[:2] == ["Sweep drift-ablation-quick", "Tables"]
    assert {"Plots", "Paper check", "Runs"} <= set(p.headings)
    assert "<svg" in html and "80.0 ± 5.0 (3)" in html and 'class="best"' in html
    assert 'href="/runs/zoom-1-0"' in html and 'href="/sweeps/s1/report.tex"' in html
    assert "still running" not in html and 'http-equiv="refresh"' not in html
    assert "79.0 %" in html  # the paper's C3DM, no drift, beside ours


def test_running_sweep_page(drift_rows):
    rows = drift_rows[:5] + [make_row("q1", {"task": "synthetic", "seed": 4}, [],
                                      status="running"),
                             make_row("q2", {"task": "synthetic", "seed": 5}, [],
                                      status="queued")]
    html = pages.sweep_page(_sweep("running", {"succeeded": 5, "running": 1, "queued": 1}),
                            rows)
    p = _parse(html)
    assert {"Tables", "Plots", "Runs"} <= set(p.headings)
    assert "still running: 5 of 7 runs" in html and 'http-equiv="refresh"' in html
    assert 'href="/runs/q2"' in html and "queued" in html
    empty = pages.sweep_page(_sweep("queued", {"queued": 2}), rows[-2:])
    assert {"Tables", "Plots", "Runs"} <= set(_parse(empty).headings)
    assert "No finished runs to plot yet" in empty


def test_index_page_newest_first():
    sweeps = [{"id": "a", "name": "old", "status": "succeeded", "created": "2030-01-01T00:00:00Z",
               "counts": {"succeeded": 2}, "progress": 1.0},
              {"id": "b", "name": "new", "status": "running", "created": "2030-02-01T00:00:00Z",
               "counts": {"succeeded": 1, "running": 1}, "progress": 0.5}]
    html = pages.index_page(sweeps)
    p = _parse(html)
    assert p.headings == ["C3DM Lab — sweeps"] and p.tables == 1
    assert html.index(">new<") < html.index(">old<") and 'href="/sweeps/b/report"' in html
    assert "50 %" in html and "No sweeps yet" in pages.index_page([])


def test_run_page(drift_rows):
    row = {**drift_rows[0], "fixation_png": b"\x89PNG fake"}
    html = pages.run_page(row)
    p = _parse(html)
    assert p.headings[0] == "Run zoom-1-0"
    assert {"Metrics", "Loss curve", "Fixation strip", "Spec", "Artifacts"} <= set(p.headings)
    assert 'href="/runs/zoom-1-0/artifacts/fixation.rrd"' in html
    assert 'href="/runs/zoom-1-0/artifacts/rollouts.mcap"' in html
    assert "data:image/png;base64," in html and "<polyline" in html
    live = pages.run_page({**drift_rows[0], "metrics": None, "status": "running",
                           "train": None, "progress": {"stage": "train", "epoch": 3}})
    assert "No metrics yet" in live and 'http-equiv="refresh"' in live
    _parse(live)


def test_exports(drift_rows):
    rep = build_report(_sweep("succeeded", {"succeeded": 12}), drift_rows)
    md = export(rep, "md")
    assert md.startswith("# drift-ablation-quick") and "## Paper check" in md
    assert "| C3DM, no drift | 79.0 % |" in md
    assert export(rep, "csv").startswith("panel,row,column")
    assert '"paper_check"' in export(rep, "json") and "\\toprule" in export(rep, "tex")


def test_paper_check_verdicts():
    from report_rows import outcomes

    from reports.paper import paper_check

    prg = {"task": "place-red-in-green", "profile": "paper"}
    rows = [make_row(f"n{s}", {**prg, "drift": False, "seed": s}, outcomes(k, 20))
            for s, k in enumerate((16, 15, 17))]
    rows += [make_row(f"d{s}", {**prg, "drift": True, "seed": s}, outcomes(k, 20))
             for s, k in enumerate((2, 3, 1))]
    p = paper_check(rows, "drift-ablation")
    cells = {c["label"]: c for c in p["cells"]}
    assert cells["C3DM, no drift"]["verdict"].startswith("consistent")
    assert cells["C3DM, drift"]["verdict"] == "below the paper"
    assert cells["C3DM-Mask, drift"]["verdict"] == "not in this sweep"
    assert p["profiles"] == ["paper"] and "tab:drift-ablation" in p["citation"]
    rising = [make_row(f"t{t}-{s}", {**prg, "timesteps": t, "seed": s}, outcomes(k, 30))
              for t, k in ((1, 5), (10, 25)) for s in (0, 1)]
    (claim,) = paper_check(rising, "timesteps")["claims"]
    assert claim["holds"] and claim["verdict"] == "holds"
