"""Every sweep file expands (grid x seeds, plus include) into runs that resolve, and its
report hints lay out a table that explains every axis that varies."""

import json
from pathlib import Path

import pytest

from c3dm.spec import FIELDS, stage_keys
from reports.paper import PAPER_TABLES, paper_key
from reports.tables import layout
from service import sweeps
from service.errors import ApiError

ROOT = Path(__file__).resolve().parents[2] / "sweeps"
NAMES = ("drift-ablation", "timesteps", "sample-efficiency", "unseen-distractors",
         "methods-by-task", "sim-to-sim")
FILES = [ROOT / f"{n}.json" for n in NAMES] + [ROOT / "paper" / f"{n}.json" for n in NAMES]


def expand(sweep: dict) -> list[dict]:
    """The coordinator's own validation and expansion (what ``POST /sweeps`` does)."""
    return [resolved for _key, resolved in sweeps.expand(sweeps.validate(sweep))]


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_sweep_file_expands_and_resolves(path):
    sweep = json.loads(path.read_text())
    runs = expand(sweep)
    assert len(runs) >= 2
    quick = path.parent == ROOT
    assert sweep["name"] == path.stem + ("-quick" if quick else "-paper")
    assert {r["profile"] for r in runs} == {"quick" if quick else "paper"}
    hints = sweep["report"]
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


def test_report_hints_are_checked_by_the_coordinator_not_restated_here():
    """``x`` and ``paper`` are report hints the coordinator accepts; a bad one is refused."""
    base = {"name": "hints", "base": {"task": "synthetic"}, "grid": {"demos": [4, 8]}}
    ok = {**base, "report": {"columns": "demos", "x": "demos", "paper": "timesteps"}}
    assert len(expand(ok)) == 2
    with pytest.raises(ApiError) as bad:
        expand({**base, "report": {"x": "nope", "paper": "no-such-table"}})
    assert {d["path"] for d in bad.value.details} == {"report.x", "report.paper"}


def test_a_sweep_of_includes_only_runs_exactly_its_includes():
    """Without ``grid``, ``base`` is what the includes start from, not a run of its own; with
    a grid, the includes are added to its combinations."""
    inc = [{"task": "synthetic", "demos": 4}, {"task": "synthetic", "demos": 8}]
    only = {"name": "inc", "base": {"epochs": 5}, "include": inc, "seeds": [0, 1]}
    assert sorted((r["demos"], r["seed"]) for r in expand(only)) == [(4, 0), (4, 1), (8, 0), (8, 1)]
    both = {**only, "base": {"task": "synthetic", "epochs": 5}, "grid": {"demos": [2]}}
    assert sorted(r["demos"] for r in expand(both)) == [2, 2, 4, 4, 8, 8]


@pytest.mark.parametrize(("name", "runs"), [("baselines-study", 15), ("c3dm-ladder", 78),
                                           ("budgets", 48), ("feature-zoom-check", 12),
                                           ("feature-zoom-study", 12),
                                           ("precision-check", 8), ("sim-gap-study", 204),
                                           ("budgets-baselines", 72),
                                           ("sample-efficiency-study", 64),
                                           ("timesteps-study", 30), ("drift-study", 25),
                                           ("distractors-study", 30), ("sweeping-check", 6),
                                           ("c3dm-seed-check", 10), ("precision-study", 126),
                                           ("drift-k-check", 6), ("drift-window-check", 6),
                                           ("budgets-precision", 156),
                                           ("sim-gap-train-noise", 24), ("sweeping-zoom", 12),
                                           ("sweeping-budgets", 42), ("methods-by-task-study", 35)])
def test_study_sweeps_expand_to_their_planned_runs(name, runs):
    assert len(expand(json.loads((ROOT / f"{name}.json").read_text()))) == runs
