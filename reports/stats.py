"""Aggregation over seeds and the bootstrap: a cell's mean, std, counts and 95 % interval,
and the comparison of two cells.

A cell is the set of finished runs that share every spec field but the seed. Its **mean** is
the mean over runs of each run's metric (``metrics[metric]``); its **std** the sample standard
deviation over runs (``ddof=1``; ``None`` for one run).

The **interval** is a two-stage (hierarchical) percentile bootstrap, ``n_boot`` = 2000 draws:
each draw resamples the runs (seeds) with replacement and, inside each drawn run, its
evaluation episodes with replacement, and takes the mean over runs of the per-run means. So it
holds both sources of noise, seed-to-seed and episode-to-episode; with one run it is an
episode bootstrap. Episodes come from ``episodes.jsonl`` (``success`` for ``success_rate``,
``reward`` for ``mean_reward``, the error columns for the error metrics); when a row has no
episodes, ``success_rate``'s are rebuilt from ``metrics["successes"]`` of
``metrics["episodes"]`` (success is 0/1, so that is exact), and other metrics fall back to a
bootstrap over runs only. 0/1 episodes are resampled as a binomial draw (the same
distribution, without materialising the indices). The random generator is
``numpy.random.default_rng(seed)`` made afresh for every call, so a cell's interval depends on
its runs only: the same rows give the same numbers, in any order and on any machine.

:func:`compare` bootstraps two cells independently (one generator, two streams) and gives the
difference ``a - b`` with its percentile interval; the gap is called real when the interval
excludes 0. The comparison is unpaired even though every run is evaluated on the same
episode seeds: conservative, and valid when the two cells' episodes differ.
"""

from __future__ import annotations

import contextlib
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from reports.rows import is_finished

N_BOOT = 2000
LEVEL = 0.95
# metric -> its column in episodes.jsonl (metrics without one: bootstrap over runs only)
EPISODE_KEYS = {
    "success_rate": "success", "mean_reward": "reward",
    "pick_pos_err_cm": "pick_pos_err_cm", "pick_rot_err_deg": "pick_rot_err_deg",
    "place_pos_err_cm": "place_pos_err_cm", "place_rot_err_deg": "place_rot_err_deg",
}
LOWER_IS_BETTER = {
    "pick_pos_err_cm", "pick_rot_err_deg", "place_pos_err_cm", "place_rot_err_deg",
    "infer_ms_per_action", "train_seconds", "final_loss", "wall_seconds",
}
PERCENT = {"success_rate"}  # shown in %
# the numeric keys of a run's metrics.json: what a report's `metric` may name (the others,
# run_key, cache_keys, success_ci95, the *_reused flags, are not one number per run)
NUMERIC_METRICS = (
    "success_rate", "successes", "episodes", "mean_reward", "pick_pos_err_cm",
    "pick_rot_err_deg", "place_pos_err_cm", "place_rot_err_deg", "infer_ms_per_action",
    "train_seconds", "train_images_per_s", "train_steps", "final_loss", "demos_used",
    "wall_seconds",
)


@dataclass
class CellStats:
    """One cell: ``values`` (one per finished run, in ``seeds`` order), the mean over them,
    the std over seeds, the runs and episodes counted and the bootstrap interval."""

    metric: str
    n_runs: int = 0
    n_episodes: int = 0
    mean: float | None = None
    std: float | None = None
    ci95: tuple[float, float] | None = None
    values: list[float] = field(default_factory=list)
    seeds: list[int | None] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ci95"] = list(self.ci95) if self.ci95 is not None else None
        return d


@dataclass
class Comparison:
    """``a - b`` with its bootstrap interval; ``real``: the interval excludes 0."""

    metric: str
    a: CellStats
    b: CellStats
    diff: float | None
    ci95: tuple[float, float] | None
    real: bool
    paired: bool = False  # by seed and episode seed (:func:`compare_paired`)

    def to_dict(self) -> dict:
        return {"metric": self.metric, "diff": self.diff,
                "ci95": list(self.ci95) if self.ci95 else None, "real": self.real,
                "paired": self.paired, "a": self.a.to_dict(), "b": self.b.to_dict()}


def higher_is_better(metric: str) -> bool:
    return metric not in LOWER_IS_BETTER


def run_value(row: dict, metric: str) -> float | None:
    m = row.get("metrics") or {}
    v = m.get(metric)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def episode_values(row: dict, metric: str) -> np.ndarray | None:
    """The per-episode values behind a run's metric, or ``None`` where there are none."""
    key = EPISODE_KEYS.get(metric)
    if key is None:
        return None
    eps = row.get("episodes")
    if eps:
        vals = [e.get(key) for e in eps]
        if all(isinstance(v, int | float) for v in vals):
            return np.asarray(vals, dtype=float)
        return None
    m = row.get("metrics") or {}
    if metric == "success_rate" and isinstance(m.get("episodes"), int) and m["episodes"] > 0 \
            and isinstance(m.get("successes"), int):
        n, k = m["episodes"], m["successes"]
        return np.concatenate([np.ones(k), np.zeros(n - k)])
    return None


def _per_run(rows: Sequence[dict], metric: str):
    runs = []
    for r in rows:
        if not is_finished(r):
            continue
        v = run_value(r, metric)
        if v is None:
            continue
        runs.append((v, episode_values(r, metric), (r.get("spec") or {}).get("seed")))
    # a fixed order (by seed, then value), so that the draws do not depend on the rows' order
    runs.sort(key=lambda x: (x[2] is None, x[2] or 0, x[0]))
    return runs


def _replicates(runs, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """``n_boot`` bootstrap replicates of the mean over runs (two-stage resampling)."""
    s = len(runs)
    inner = np.empty((s, n_boot, s))
    for i, (v, eps, _) in enumerate(runs):
        if eps is None or len(eps) == 0:
            inner[i] = v
        elif np.isin(eps, (0.0, 1.0)).all():
            inner[i] = rng.binomial(len(eps), eps.mean(), (n_boot, s)) / len(eps)
        else:
            inner[i] = eps[rng.integers(0, len(eps), (n_boot, s, len(eps)))].mean(-1)
    pick = rng.integers(0, s, (n_boot, s)) if s > 1 else np.zeros((n_boot, 1), dtype=int)
    chosen = inner[pick, np.arange(n_boot)[:, None], np.arange(s)[None, :]]
    return chosen.mean(axis=1)


def _interval(reps: np.ndarray, level: float) -> tuple[float, float]:
    a = (1 - level) / 2
    lo, hi = np.quantile(reps, [a, 1 - a])
    return float(lo), float(hi)


def _stats(runs, metric: str) -> CellStats:
    values = [v for v, _, _ in runs]
    n_eps = sum(len(e) for _, e, _ in runs if e is not None)
    return CellStats(
        metric=metric, n_runs=len(runs), n_episodes=int(n_eps),
        mean=float(np.mean(values)) if values else None,
        std=float(np.std(values, ddof=1)) if len(values) > 1 else None,
        values=values, seeds=[s for _, _, s in runs])


def aggregate(rows: Sequence[dict], metric: str = "success_rate", n_boot: int = N_BOOT,
              seed: int = 0, level: float = LEVEL) -> CellStats:
    """The statistics of one cell from its rows (unfinished rows are skipped)."""
    runs = _per_run(rows, metric)
    out = _stats(runs, metric)
    if runs:
        out.ci95 = _interval(_replicates(runs, n_boot, np.random.default_rng(seed)), level)
    return out


def same_models(rows_a: Sequence[dict], rows_b: Sequence[dict]) -> bool:
    """Whether two cells are the same trained models evaluated twice: the same seeds, and
    each seed's run in both with the same model stage key (``metrics.cache_keys.model``)."""
    def models(rows):
        return {(r.get("spec") or {}).get("seed"):
                ((r.get("metrics") or {}).get("cache_keys") or {}).get("model")
                for r in rows if is_finished(r)}

    a, b = models(rows_a), models(rows_b)
    return bool(a) and a == b and None not in a.values()


def compare(rows_a: Sequence[dict], rows_b: Sequence[dict], metric: str = "success_rate",
            n_boot: int = N_BOOT, seed: int = 0, level: float = LEVEL,
            paired: bool | None = None) -> Comparison:
    """Cell ``a`` against cell ``b``: ``diff = mean(a) - mean(b)`` and its interval. The
    cells are resampled independently, unless they are paired (:func:`compare_paired`):
    ``paired=None`` pairs them where they are the same models (:func:`same_models`)."""
    if paired:
        return compare_paired(rows_a, rows_b, metric, n_boot, seed, level)
    if paired is None and same_models(rows_a, rows_b):
        with contextlib.suppress(ValueError):  # their episodes differ: independent
            return compare_paired(rows_a, rows_b, metric, n_boot, seed, level)
    ra, rb = _per_run(rows_a, metric), _per_run(rows_b, metric)
    rng = np.random.default_rng(seed)
    a, b = aggregate(rows_a, metric, n_boot, seed, level), aggregate(rows_b, metric, n_boot,
                                                                   seed, level)
    if not ra or not rb:
        return Comparison(metric, a, b, None, None, False)
    reps = _replicates(ra, n_boot, rng) - _replicates(rb, n_boot, rng)
    lo, hi = _interval(reps, level)
    return Comparison(metric, a, b, a.mean - b.mean, (lo, hi), lo > 0 or hi < 0)


def _episodes_by_seed(row: dict, metric: str) -> dict | None:
    key = EPISODE_KEYS.get(metric)
    eps = row.get("episodes") or []
    got = {e.get("seed"): e.get(key) for e in eps}
    if key is None or not got or None in got \
            or not all(isinstance(v, int | float) for v in got.values()):
        return None
    return {k: float(v) for k, v in got.items()}


def compare_paired(rows_a: Sequence[dict], rows_b: Sequence[dict],
                   metric: str = "success_rate", n_boot: int = N_BOOT, seed: int = 0,
                   level: float = LEVEL) -> Comparison:
    """Cell ``a`` against cell ``b`` on the same units: runs paired by their seed, episodes
    by their episode seed (e.g. the same models evaluated in two simulators, or at two
    inference settings). ``diff`` is the mean over paired seeds of the mean paired episode
    difference; the bootstrap
    resamples seeds, then episodes within a seed, the same draw for both cells, so what the
    two share (a seed's training, an episode's scene) cancels. Only seeds in both count.
    :class:`ValueError` where a seed's two runs do not have episode rows of the same episodes
    (the same models on validation and on test, say, or rows without episodes)."""
    by_seed = [{(r.get("spec") or {}).get("seed"): r for r in rows if is_finished(r)
                and run_value(r, metric) is not None} for rows in (rows_a, rows_b)]
    runs = []
    for s in sorted(set(by_seed[0]) & set(by_seed[1]), key=lambda x: (x is None, x or 0)):
        ra, rb = by_seed[0][s], by_seed[1][s]
        ea, eb = _episodes_by_seed(ra, metric), _episodes_by_seed(rb, metric)
        if ea is None or eb is None:
            raise ValueError(f"seed {s}: a run without episode rows to pair")
        if ea.keys() != eb.keys():
            raise ValueError(f"seed {s}: the two runs were evaluated on different episodes")
        d = np.asarray([ea[k] - eb[k] for k in sorted(ea)])
        runs.append((float(d.mean()), d, s))
    a, b = aggregate(rows_a, metric, n_boot, seed, level), aggregate(rows_b, metric, n_boot,
                                                                   seed, level)
    if not runs:
        return Comparison(metric, a, b, None, None, False, paired=True)
    lo, hi = _interval(_replicates(runs, n_boot, np.random.default_rng(seed)), level)
    diff = float(np.mean([v for v, _, _ in runs]))
    return Comparison(metric, a, b, diff, (lo, hi), lo > 0 or hi < 0, paired=True)


def fmt(metric: str, x: float | None, digits: int | None = None) -> str:
    """A value as shown: success in % with one decimal, others with 3 significant digits."""
    if x is None:
        return "—"
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return str(x)[:40]  # not a number (a row from before the checks): shown as it is
    if metric in PERCENT:
        return f"{100 * x:.{1 if digits is None else digits}f}"
    if digits is not None:
        return f"{x:.{digits}f}"
    return f"{x:.3g}"


def unit(metric: str) -> str:
    if metric in PERCENT:
        return "%"
    for suffix, u in (("_cm", "cm"), ("_deg", "°"), ("_ms_per_action", "ms"),
                      ("_seconds", "s"), ("_per_s", "/s")):
        if metric.endswith(suffix):
            return u
    return ""
