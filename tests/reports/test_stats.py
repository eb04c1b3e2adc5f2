"""Aggregation over seeds against hand-computed values; the bootstrap interval's coverage."""

import numpy as np
import pytest
from report_rows import make_row, outcomes

from reports.stats import aggregate, compare, compare_paired, fmt


def _three():
    return [make_row(f"r{s}", {"task": "synthetic", "seed": s}, outcomes(k, 10))
            for s, k in enumerate((5, 7, 6))]


def test_mean_std_counts_by_hand():
    s = aggregate(_three())
    assert s.n_runs == 3 and s.n_episodes == 30
    assert s.mean == pytest.approx(0.6)
    assert s.std == pytest.approx(0.1)  # sqrt((0.01 + 0.01 + 0) / 2)
    assert s.values == pytest.approx([0.5, 0.7, 0.6]) and s.seeds == [0, 1, 2]
    lo, hi = s.ci95
    assert 0.35 < lo < 0.6 < hi < 0.85


def test_non_binary_metric_and_one_run():
    rows = _three()
    # pick_pos_err_cm of each run: mean of 1..10 = 5.5
    s = aggregate(rows, "pick_pos_err_cm")
    assert s.mean == pytest.approx(5.5) and s.std == pytest.approx(0.0)
    assert s.ci95[0] < 5.5 < s.ci95[1]
    one = aggregate(rows[:1])
    assert one.n_runs == 1 and one.std is None and one.mean == pytest.approx(0.5)
    # a metric without episodes: bootstrap over runs only (all equal here)
    t = aggregate(rows, "train_seconds")
    assert t.mean == 10.0 and t.ci95 == (10.0, 10.0) and t.n_episodes == 0


def test_success_rebuilt_from_counts_without_episodes():
    rows = [{**r, "episodes": None} for r in _three()]
    a, b = aggregate(rows), aggregate(_three())
    assert a.n_episodes == 30 and a.mean == b.mean
    assert a.ci95 == pytest.approx(b.ci95, abs=0.05)


def test_unfinished_rows_are_skipped_and_results_deterministic():
    rows = _three() + [make_row("q", {"task": "synthetic", "seed": 9}, [], status="running")]
    a, b = aggregate(rows), aggregate(list(reversed(rows)))
    assert a.n_runs == 3 and a.ci95 == b.ci95 and a.mean == b.mean
    assert aggregate([]).mean is None and aggregate([]).ci95 is None


def test_compare_real_gap_and_no_gap():
    hi = [make_row(f"h{s}", {"task": "synthetic", "seed": s}, outcomes(k, 50))
          for s, k in enumerate((40, 42, 38))]
    lo = [make_row(f"l{s}", {"task": "synthetic", "drift": True, "seed": s}, outcomes(k, 50))
          for s, k in enumerate((15, 18, 12))]
    c = compare(hi, lo)
    assert c.diff == pytest.approx((120 - 45) / 150) and c.real
    assert c.ci95[0] > 0
    same = compare(hi, hi)  # independent streams: the interval has width
    assert same.diff == 0 and not same.real and same.ci95[0] < 0 < same.ci95[1]
    assert not compare(hi, []).real and compare(hi, []).diff is None


def test_paired_compare_cancels_what_the_cells_share():
    # the same three models in two simulators: seeds differ a lot, the second loses the
    # first 3 successes of each seed
    rng = np.random.default_rng(7)
    base = [rng.permutation(outcomes(k, 50)) for k in (10, 45, 30)]
    a = [make_row(f"a{s}", {"task": "synthetic", "seed": s}, o) for s, o in enumerate(base)]
    b_out = []
    for o in base:
        o = o.copy()
        o[np.flatnonzero(o)[:3]] = 0
        b_out.append(o)
    b = [make_row(f"b{s}", {"task": "synthetic", "seed": s}, o) for s, o in enumerate(b_out)]
    unpaired, paired = compare(a, b), compare_paired(a, b)
    assert unpaired.diff == pytest.approx(0.06) and not unpaired.real
    assert paired.diff == pytest.approx(0.06) and paired.real
    assert 0 < paired.ci95[0] <= 0.06 <= paired.ci95[1] <= 0.12 < unpaired.ci95[1]
    same = compare_paired(a, a)
    assert same.diff == 0 and same.ci95 == (0.0, 0.0) and not same.real
    # only the seeds both cells have are paired
    assert compare_paired(a[:2], b).diff == pytest.approx(0.06)
    assert compare_paired(a, []).diff is None and not compare_paired(a, []).real
    # compare() pairs on its own where the cells are the same models (their model stage keys)
    assert not compare(a, b).paired
    for rows in (a, b):
        for r in rows:
            r["metrics"]["cache_keys"] = {"model": f"m{r['spec']['seed']}"}
    auto = compare(a, b)
    assert auto.paired and auto.ci95 == paired.ci95 and auto.to_dict()["paired"]
    assert not compare(a, b, paired=False).paired
    # the same models on other episodes (validation against test, say) do not pair
    for r in b:
        r["episodes"] = [{**e, "seed": e["seed"] + 10**15} for e in r["episodes"]]
    assert not compare(a, b).paired and compare(a, b).diff == pytest.approx(0.06)
    with pytest.raises(ValueError, match="different episodes"):
        compare_paired(a, b)
    for r in b:  # nor do runs without episode rows
        r["episodes"] = None
    assert not compare(a, b).paired
    with pytest.raises(ValueError, match="without episode rows"):
        compare_paired(a, b)


@pytest.mark.parametrize("p,seeds,n", [(0.7, 3, 40), (0.4, 1, 60)])
def test_interval_covers_the_truth(p, seeds, n):
    rng = np.random.default_rng(123)
    hits, trials = 0, 200
    for t in range(trials):
        rows = [make_row(f"e{t}-{s}", {"task": "synthetic", "seed": s},
                         list(rng.random(n) < p)) for s in range(seeds)]
        lo, hi = aggregate(rows, n_boot=600, seed=t).ci95
        hits += lo <= p <= hi
    assert hits / trials >= 0.90, hits / trials


def test_fmt():
    assert fmt("success_rate", 0.5) == "50.0" and fmt("pick_pos_err_cm", 1.23456) == "1.23"
    assert fmt("success_rate", None) == "—" and fmt("pick_pos_err_cm", None) == "—"
    # a zero is a measured value, not a missing one
    assert fmt("success_rate", 0.0) == "0.0" and fmt("pick_pos_err_cm", 0.0) == "0"
    assert fmt("success_rate", 0.25, digits=0) == "25" and fmt("x_cm", 1.5, digits=2) == "1.50"
