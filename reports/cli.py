"""``c3dm report SWEEP_OR_RUN_DIRS... --out DIR``: a sweep's report from its run folders.

Each path is a run folder (``c3dm run --out``: holds ``spec.json``) or a folder holding run
folders (searched recursively, ``cache`` folders skipped). Writes into ``DIR``:
``report.md``, ``report.csv``, ``report.tex``, ``report.json``, the plots (``line`` or
``bars``, ``.png`` and ``.svg``), ``fixation.png``/``.svg`` (fixation strips), ``index.html``
(the sweep page, self-contained) and ``runs/<id>.html`` (a page per run).

The layout comes from ``--sweep FILE`` (a SweepSpec JSON: its ``report`` hints, its grid's
order, its name) and from ``--rows``/``--columns``/``--series``/``--metric``, which override it;
otherwise it is inferred from the axes that vary.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(commands, bench) -> None:
    p = commands.add_parser(
        "report", help="tables, plots and HTML pages from run folders",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", nargs="+", metavar="SWEEP_OR_RUN_DIR",
                   help="run folders, or folders holding them")
    p.add_argument("--out", required=True, help="the folder to write the report into")
    p.add_argument("--sweep", metavar="FILE", help="the SweepSpec JSON the runs came from")
    p.add_argument("--name", help="the report's name (default: the sweep's, else the first "
                                  "path's folder name)")
    p.add_argument("--metric", help="the metric (default success_rate)")
    for part in ("rows", "columns", "series"):
        p.add_argument(f"--{part}", metavar="AXIS[,AXIS]",
                       help=f"RunSpec field(s) for the {part} (comma-separated)")
    p.set_defaults(handler=cmd_report)


def _load_sweep(path: str) -> dict:
    from c3dm.errors import UsageError

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: a SweepSpec must be a JSON object")
    return data


def cmd_report(args) -> int:
    import sys

    from c3dm.errors import UsageError
    from c3dm.spec import FIELDS
    from reports.build import sweep_from_rows, write_report
    from reports.rows import rows_from_run_folders

    for p in args.paths:
        if not Path(p).exists():
            raise UsageError(f"no such folder: {p}")
    spec = _load_sweep(args.sweep) if args.sweep else {}
    hints = dict(spec.get("report") or {})
    for part in ("rows", "columns", "series"):
        value = getattr(args, part)
        if value:
            axes = [a.strip() for a in value.split(",") if a.strip()]
            bad = [a for a in axes if a not in FIELDS]
            if bad:
                raise UsageError(f"--{part}: not a RunSpec field: {', '.join(bad)} (fields: "
                                 f"{', '.join(FIELDS)})")
            hints[part] = axes
    if args.metric:
        hints["metric"] = args.metric
    try:
        rows = rows_from_run_folders(args.paths)
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"cannot read a run folder: {exc}") from None
    if not rows:
        raise UsageError("no run folders (with spec.json) under " + ", ".join(args.paths))
    name = args.name or spec.get("name") or Path(args.paths[0]).resolve().name
    sweep = sweep_from_rows(rows, name, hints, spec.get("grid"))
    written = write_report(args.out, sweep, rows)
    done = sum(r["metrics"] is not None for r in rows)
    print(f"c3dm report: {len(rows)} runs ({done} finished) -> {len(written)} files in "
          f"{args.out} (open {Path(args.out) / 'index.html'})", file=sys.stderr)
    return 0
