"""Every sweep file expands (grid x seeds, plus include) into runs that resolve, and its
report hints lay out a table that explains every axis that varies."""

import itertools
import json
from pathlib import Path

import pytest

from c3dm.spec import FIELDS, drop_inapplicable, resolve, run_key, stage_keys
from reports.paper import PAPER_TABLES, paper_key
from reports.tables import layout

ROOT = Path(__file__).resolve().parents[2] / "sweeps"
NAMES = ("drift-ablation", "timesteps", "sample-efficiency", "unseen-distractors",
         "methods-by-task", "sim-to-sim")
FILES = [ROOT / f"{n}.json" for n in NAMES] + [ROOT / "paper" / f"{n}.json" for n in NAMES]
SWEEP_KEYS = {"name", "base", "grid", "include", "seeds", "report", "force", "max_attempts",
              "time_limit_s"}


def expand(sweep: dict) -> list[dict]:
    seeds = sweep.get("seeds") or [None]
    grid = sweep.get("grid") or {}
    combos = [dict(zip(grid, v, strict=True)) for v in itertools.product(*grid.values())]
    parts = [{**sweep.get("base", {}), **c} for c in combos]
    parts += [{**sweep.get("base", {}), **inc} for inc in sweep.get("include", [])]
    out = {}
    for p in parts:
        for s in seeds:
            data = dict(p) if s is None or "seed" in p else {**p, "seed": s}
            r = resolve(drop_inapplicable(data))
            out.setdefault(run_key(r), r)
    return list(out.values())


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_sweep_file_expands_and_resolves(path):
    sweep = json.loads(path.read_text())
    assert set(sweep) <= SWEEP_KEYS
    runs = expand(sweep)
    assert len(runs) >= 2
    quick = path.parent == ROOT
    assert sweep["name"] == path.stem + ("-quick" if quick else "-paper")
    assert {r["profile"] for r in runs} == {"quick" if quick else "paper"}
    hints = sweep["report"]
    assert set(hints) <= {"rows", "columns", "series", "metric"}
    for part in ("rows", "columns", "series"):
        assert set(hints.get(part, [])) <= set(FIELDS)
    rows = [{"run_id": str(i), "spec": r, "metrics": None} for i, r in enumerate(runs)]
    lay = layout(rows, hints)
    assert not lay.panels, f"axes the table does not show: {lay.panels}"
    if quick:  # sized for 2 cores: few trainings, each at most the quick profile's
        trainings = {stage_keys(r)["model"] for r in runs}
        assert len(trainings) <= 12 and all(r["epochs"] <= 1500 for r in runs)
        assert all(r["eval_episodes"] <= 30 for r in runs)
    key = paper_key(sweep)
    assert key is None or key in PAPER_TABLES


def test_no_quickstart_here_and_paper_tables_cover_the_files():
    assert {paper_key({"name": f"{n}-quick"}) for n in NAMES} - {None} == set(PAPER_TABLES)
    for entry in PAPER_TABLES.values():
        for cell in entry["cells"]:
            assert set(cell["match"]) <= set(FIELDS)
