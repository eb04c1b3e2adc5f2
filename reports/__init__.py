"""Reports: a sweep's tables, plots and HTML pages, built from result rows alone.

This layer reads plain rows (never the coordinator's tables, never torch): numpy for the
statistics, matplotlib (Agg, ``Figure`` objects only) for the plots.

**A row** (one run)::

    {"run_id": "r17",                     # the run's id (its page: /runs/{run_id})
     "status": "succeeded",               # queued | running | succeeded | failed | cancelled
     "spec": {...},                       # the resolved RunSpec (c3dm.spec.resolve)
     "metrics": {...} | None,             # metrics.json (None until the run succeeded)
     "episodes": [{...}] | None,          # episodes.jsonl rows (optional: the bootstrap over
                                          #   episodes; success is rebuilt from the counts)
     "train": [{"epoch", "loss", "seconds"}] | None,   # train.jsonl (the run page's curve)
     "artifacts_url": "/runs/r17/artifacts/",          # where the run's files are served
     "artifacts": ["fixation.png", ...] | absent,      # the files present (optional)
     "fixation_png": bytes | None,        # optional: embedded as a data: URI when given
     "progress": {...} | absent}          # optional: a live run's last progress event

**A sweep** (for the pages)::

    {"id", "name", "status", "created" (ISO text or unix seconds),
     "counts": {status: n}, "progress": 0..1,
     "report": hints, "grid": {axis: [values]} (optional: the display order of values)}

``report`` **hints** (all optional; the SweepSpec's ``report``):

* ``rows``, ``columns``, ``series``: a RunSpec field or a list of them (a list is one
  composite header; ``["method", "constrain"]`` reads as C3DM, C3DM-Mask, Diffusion Policy);
  what is left out is inferred from the fields that vary (:mod:`reports.tables`);
* ``metric``: a key of ``metrics.json`` (default ``success_rate``; errors and times are
  "lower is better");
* ``x``: the numeric axis of the line plot (default: the first numeric axis among the
  columns, rows, panels);
* ``paper``: a key of :data:`reports.paper.PAPER_TABLES`; without it a sweep whose name
  (less a ``-quick``/``-paper`` suffix) is such a key gets the paper check too.

Entry points: :func:`reports.stats.aggregate`, :func:`reports.stats.compare`,
:func:`reports.build.build_report`, :func:`reports.build.export`,
:func:`reports.pages.index_page`, :func:`reports.pages.sweep_page`,
:func:`reports.pages.run_page`, :func:`reports.rows.rows_from_run_folders` and the
``c3dm report`` command (:mod:`reports.cli`).
"""
