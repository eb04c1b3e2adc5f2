"""Print a study's cells as a markdown table: mean success over seeds, its 95 % bootstrap
interval over seeds and episodes (reports.stats, the reports' own), each seed's figure, n.

    .venv/bin/python docs/results/cells.py docs/results/2026-12-18-sample-efficiency/rows.jsonl \
        --by method,constrain,demos [--metric success_rate] [--also pick_pos_err_cm]

Rows are result-row files (``c3dm results export``); a cell is every finished run that agrees
on the ``--by`` axes and on everything else but the seed (so a file holding two settings of
an axis not named in ``--by`` prints them as separate cells, labelled by what differs).

``--diff AXIS=A,B`` adds a table of differences: for each pair of cells that agree on every
``--by`` axis but ``AXIS``, the mean of the ``A`` cell minus the ``B`` cell, its 95 %
bootstrap interval (``reports.stats.compare``) and whether it excludes 0 (a real gap):

    .venv/bin/python docs/results/cells.py ROWS.jsonl --by method,task \
        --diff method=c3dm,diffusion-policy

Two cells that are the same models evaluated twice (the same seeds and model stage keys: two
simulators, two inference settings) are compared paired (``reports.stats.compare_paired``:
runs paired by seed, episodes by episode seed, so what they share cancels); any others
independently. ``--pairing paired`` or ``independent`` says which instead:

    .venv/bin/python docs/results/cells.py docs/results/2026-12-18-sim-gap/rows.jsonl \
        --by method,task,backend,eval_backend,demos,eval_depth_noise \
        --diff eval_backend=mujoco,pybullet [--pairing independent]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from reports.cli import _rows_from_files
from reports.rows import cell_spec, is_finished, spec_get
from reports.stats import aggregate, compare


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", help="result-row files (.jsonl)")
    p.add_argument("--by", required=True, help="comma-separated axes that name a cell")
    p.add_argument("--metric", default="success_rate")
    p.add_argument("--also", default="", help="comma-separated metrics to show as means")
    p.add_argument("--diff", default="", metavar="AXIS=A,B",
                   help="also print cell A minus cell B of this axis, per pair of cells")
    p.add_argument("--pairing", choices=("auto", "paired", "independent"), default="auto",
                   help="with --diff: pair the cells by seed and episode seed (auto: where "
                        "they are the same models)")
    args = p.parse_args(argv)
    diff = None
    if args.diff:
        axis, _, values = args.diff.partition("=")
        pair = values.split(",")
        if not axis or len(pair) != 2:
            p.error(f"--diff takes AXIS=A,B, got {args.diff!r}")
        diff = (axis, pair)
    if args.pairing != "auto" and diff is None:
        p.error("--pairing goes with --diff")
    for f in args.files:
        if not Path(f).is_file():
            p.error(f"no such file: {f}")
    by = [a for a in args.by.split(",") if a]
    also = [a for a in args.also.split(",") if a]
    rows = [r for r in _rows_from_files(args.files, set()) if is_finished(r)]
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        cells[cell_spec(r["spec"])].append(r)
    def order(v):  # numbers in numeric order, before anything else
        return (0, v, "") if isinstance(v, int | float) and not isinstance(v, bool) \
            else (1, 0, str(v))

    keyed = sorted(cells.values(), key=lambda rs: tuple(order(spec_get(rs[0]["spec"], a))
                                                        for a in by))
    pct = args.metric.endswith("rate")
    head = [*by, args.metric, "95 % interval", "seeds", "n", *also]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for rs in keyed:
        st = aggregate(rs, args.metric)
        scale = 100 if pct else 1
        seeds = " / ".join(f"{v * scale:.0f}" if pct else f"{v:.3g}" for v in st.values)
        ci = f"[{st.ci95[0] * scale:.1f}, {st.ci95[1] * scale:.1f}]" if st.ci95 else "-"
        extra = []
        for m in also:
            vals = [r["metrics"].get(m) for r in rs if r["metrics"].get(m) is not None]
            extra.append(f"{sum(vals) / len(vals):.3g}" if vals else "-")
        label = [str(spec_get(rs[0]["spec"], a)) for a in by]
        print("| " + " | ".join([*label, f"{st.mean * scale:.1f}", ci,
                                 f"{seeds} (seeds {', '.join(str(s) for s in st.seeds)})",
                                 f"{st.n_runs} x {st.n_episodes // max(1, st.n_runs)}",
                                 *extra]) + " |")
    if diff is not None:
        _print_diffs(keyed, by, diff, args.metric, 100 if pct else 1,
                     {"auto": None, "paired": True, "independent": False}[args.pairing])
    return 0


def _print_diffs(cells: list[list[dict]], by: list[str], diff, metric: str, scale: int,
                 paired: bool | None) -> None:
    axis, (a, b) = diff
    rest = [x for x in by if x != axis]
    groups: dict[tuple, dict[str, list[dict]]] = defaultdict(dict)
    for rs in cells:
        value = str(spec_get(rs[0]["spec"], axis))
        if value not in (a, b):
            continue
        pair = groups[tuple(str(spec_get(rs[0]["spec"], x)) for x in rest)]
        if value in pair:  # two cells the --by axes do not tell apart: which to subtract?
            one, two = dict(cell_spec(pair[value][0]["spec"])), dict(cell_spec(rs[0]["spec"]))
            differ = sorted(k for k in one.keys() | two.keys() if one.get(k) != two.get(k))
            sys.exit(f"cells.py: --diff: two {axis}={value} cells agree on every --by axis; "
                     f"add one of {', '.join(differ)} to --by")
        pair[value] = rs
    print()
    head = [*rest, f"{a} - {b}", "95 % interval", "a real gap?", "paired?"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for key, pair in groups.items():
        if len(pair) < 2:
            continue
        try:
            c = compare(pair[a], pair[b], metric, paired=paired)
        except ValueError as exc:  # --pairing paired, and the episodes do not pair
            sys.exit(f"cells.py: --pairing paired: {', '.join(key)}: {exc}")
        if c.diff is None:
            continue
        ci = f"[{c.ci95[0] * scale:+.1f}, {c.ci95[1] * scale:+.1f}]" if c.ci95 else "-"
        print("| " + " | ".join([*key, f"{c.diff * scale:+.1f}", ci, "yes" if c.real else "no",
                                 "yes" if c.paired else "no"]) + " |")


if __name__ == "__main__":
    sys.exit(main())
