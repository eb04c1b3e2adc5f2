"""Results that travel: a sweep's rows out, rows in, and the one lookup that reuses them.

* ``GET /sweeps/{id}/rows`` (:func:`sweep_rows`): JSON lines, a row per succeeded run of the
  sweep (one per run key) and then one per evaluation episode, read from the run folders;
* ``POST /results`` (:func:`post_results`) and ``c3dm serve --import-dir`` (:func:`load_dir`):
  rows in (:mod:`reports.results` validates every line); each new run is kept in the
  ``results`` table (migration 2) under its run key, and a run folder is written for it
  (``DATA/results/<key>/``: ``spec.json``, ``metrics.json``, ``episodes.jsonl``), so the run
  and report pages read it like any other. The same rows again, or the rows of a run this
  coordinator computed, are a no-op (``unchanged``); a different row for a key already held
  keeps the first (a warning is logged and the key is listed in the answer's ``conflicts``);
* :func:`find_result`: the result a new run of a key reuses (a succeeded run computed here,
  else an imported one). ``POST /sweeps`` and the dispatcher both go through it, so an
  imported result counts in ``runs_reused`` and nothing runs for it (unless ``force``);
* :func:`plan` (``c3dm sweep plan``): which runs of a sweep a set of rows holds, without a
  coordinator, and what the rest would cost.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from reports.results import RowError, RunResult, group, loads, parse_lines, rows_from_folder
from service.errors import ApiError
from service.store import Store, dumps, reusable

log = logging.getLogger("c3dm.service")
IMPORTED = "imported:"  # reused_from of a run linked to an imported result: imported:<key>
RESULTS_DIR = "results"
MAX_LINES = 100_000
ROW_TYPES = ("application/json", "application/x-ndjson", "application/jsonl")


def find_result(c, key: str) -> dict | None:
    """``{"id", "dir", "metrics"}`` of the result a new run of ``key`` links to, or None: the
    first succeeded run of the key computed here, else the imported result of the key (its
    ``id`` is ``imported:<key>``). Inside the caller's transaction."""
    done = reusable(c, key)  # one probe of the runs_reuse index
    if done is not None:
        return {"id": done["id"], "dir": done["dir"], "metrics": done["metrics"]}
    imp = c.execute("SELECT dir, metrics FROM results WHERE key = ?", (key,)).fetchone()
    if imp is not None:
        return {"id": IMPORTED + key, "dir": imp["dir"], "metrics": imp["metrics"]}
    return None


def _reusable(result: RunResult) -> bool:
    """Whether this code gives the row's spec the row's key (else another code or method
    version computed it: it is kept, but sweeps here will not ask for that key)."""
    from c3dm.spec import run_key

    try:
        return run_key(dict(result.run.spec)) == result.key
    except Exception:  # a spec of another version that this code cannot even hash
        return False


def _computed_digest(c, data_dir: Path, key: str) -> tuple[str, str] | None:
    """The digest of the succeeded run of ``key`` computed here (the one :func:`find_result`
    would reuse) and how to name it, or None when there is none or its folder cannot be read."""
    done = reusable(c, key)
    if done is None:
        return None
    try:
        return rows_from_folder(data_dir / done["dir"]).digest(), f"run {done['id']} here"
    except (OSError, RowError):
        return None


def import_results(store: Store, data_dir: Path, results: list[RunResult],
                   source: str) -> dict:
    """Keep the runs not held yet (one transaction); returns what happened to each."""
    from reports.results import materialise

    out = {"runs": len(results), "episodes": sum(len(r.episodes) for r in results),
           "imported": 0, "unchanged": 0, "conflicts": [], "not_reusable": []}
    now = time.time()
    with store.tx() as c:
        for res in results:
            digest = res.digest()
            old = c.execute("SELECT digest, source FROM results WHERE key = ?",
                            (res.key,)).fetchone()
            held = None if old is None else (old["digest"], f"the one imported from "
                                                               f"{old['source']}")
            if held is None:  # rows of a run this coordinator computed: already here
                held = _computed_digest(c, data_dir, res.key)
            if held is not None:
                if held[0] == digest:
                    out["unchanged"] += 1
                else:
                    out["conflicts"].append(res.key)
                    log.warning("results: run %s from %s differs from %s; keeping the first",
                                res.key, source, held[1])
                continue
            rel = f"{RESULTS_DIR}/{res.key}"
            materialise(res, data_dir / rel)
            c.execute("INSERT INTO results (key, spec, metrics, episodes, digest, dir, source, "
                      "created_at, imported_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                      (res.key, dumps(res.run.spec), dumps(res.run.metrics), len(res.episodes),
                       digest, rel, source, res.run.created_at, now))
            out["imported"] += 1
            if not _reusable(res):
                out["not_reusable"].append(res.key)
    if out["imported"] or out["conflicts"]:
        log.info("results: %d runs from %s: %d imported, %d unchanged, %d conflicts",
                 out["runs"], source, out["imported"], out["unchanged"], len(out["conflicts"]))
    return out


def read_rows(path: Path) -> list[RunResult]:
    """The runs of one row file. Raises :class:`RowError` naming the file for one that
    cannot be read or does not validate."""
    try:
        return group(parse_lines(Path(path).read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError) as exc:
        raise RowError([{"path": str(path), "message": f"cannot read it: {exc}"}]) from None
    except RowError as exc:
        raise RowError([{**d, "path": f"{path}: {d['path']}"} for d in exc.details]) from None


def row_files(folder: Path) -> list[Path]:
    """Every ``*.jsonl`` under ``folder``, sorted (on a conflict the first file wins)."""
    return sorted(Path(folder).rglob("*.jsonl"))


def load_dir(store: Store, data_dir: Path, folder: Path) -> dict:
    """Import every row file under ``folder`` (:func:`row_files`, :func:`read_rows`)."""
    total = {"files": 0, "runs": 0, "imported": 0, "unchanged": 0, "conflicts": 0}
    for path in row_files(folder):
        got = import_results(store, data_dir, read_rows(path), str(path))
        total["files"] += 1
        for k in ("runs", "imported", "unchanged"):
            total[k] += got[k]
        total["conflicts"] += len(got["conflicts"])
    return total


# -- what a sweep's runs the rows hold (c3dm sweep plan) ------------------------------------
LIKE = ("method", "constrain", "task", "observation", "demos", "epochs")  # a run's cost: not
# its form, seed or evaluation
EVAL_LIKE = ("method", "constrain", "task", "observation", "eval_backend")  # an evaluation's


def _steps(settings: dict, batch: int) -> int:
    """Training steps of a run with these :data:`LIKE` settings (``demos`` / ``batch`` a
    step each epoch, rounded up)."""
    return settings["epochs"] * -(-(settings.get("demos") or 1) // max(batch, 1))


def _paces(cost: dict, batch: int) -> dict[tuple, dict[tuple, list[float]]]:
    """Seconds a training step of the rows' runs in ``cost``, by method and constraint, then
    by task and observation (:func:`_like_seconds`' task factor)."""
    from statistics import median

    pace: dict[tuple, dict[tuple, list[float]]] = {}
    for k, seconds in cost.items():
        r = dict(zip(LIKE, k, strict=True))
        if r["epochs"]:
            pace.setdefault((r["method"], r["constrain"]), {}).setdefault(
                (r["task"], r["observation"]), []).append(median(seconds) / _steps(r, batch))
    return pace


def _like_seconds(spec: dict, cost: dict, paces: dict[int, dict] | None = None
                  ) -> tuple[float, int, dict, float | None] | None:
    """``(seconds, rows, scaled_from, task_factor)`` for a run like ``spec``: the median wall
    time of the rows' runs of its method (and constraint) nearest to it, scaled by training
    steps (``scaled_from``: their :data:`LIKE` settings that differ, ``{}`` for the same):
    the same settings; failing that, the fewest of task, observation and demos differing,
    then the nearest steps, then the nearest demos. Runs of another task or observation are
    scaled once more by ``task_factor``: how much slower an epoch's step is there for the
    other methods the rows have on both (the median of their ratios; a task's samples a
    demonstration and its episodes' length differ: x 14 from place-red-in-green to
    sweeping-piles, whose demonstrations are several pushes). None where the rows have no
    run of the method, or no other method on both tasks. Steps assume ``spec``'s batch;
    ``paces`` caches :func:`_paces` by batch across the calls of one plan."""
    import math
    from statistics import median

    like = dict(zip(LIKE, (spec.get(k) for k in LIKE), strict=True))
    if not like.get("epochs"):
        return None
    batch = spec.get("batch_size") or 32
    runs = {k: dict(zip(LIKE, k, strict=True)) for k in cost if k[LIKE.index("epochs")]}
    near = [r for r in runs.values() if (r["method"], r["constrain"]) ==
            (like["method"], like["constrain"])]
    if not near:
        return None
    want = _steps(like, batch)

    def distance(other: dict) -> tuple:
        return (sum(other[k] != like[k] for k in ("task", "observation", "demos")),
                abs(math.log(_steps(other, batch) / want)),
                abs(math.log((other["demos"] or 1) / (like["demos"] or 1))),
                repr(sorted(other.items())))

    best = min(near, key=distance)
    seconds = cost[tuple(best.values())]
    factor = None
    if (best["task"], best["observation"]) != (like["task"], like["observation"]):
        paces = {} if paces is None else paces
        if batch not in paces:
            paces[batch] = _paces(cost, batch)
        pace = paces[batch]
        there, here = (best["task"], best["observation"]), (like["task"], like["observation"])
        ratios = [median(p[here]) / median(p[there]) for m, p in pace.items()
                  if here in p and there in p and m != (like["method"], like["constrain"])]
        if not ratios:
            return None
        factor = median(ratios)
    return (median(seconds) * want / _steps(best, batch) * (factor or 1.0), len(seconds),
            {k: v for k, v in best.items() if v != like[k]}, factor)


def _versions(result: RunResult) -> str:
    """How a row computed by another code differs: its method or task version."""
    from c3dm.methods import method
    from c3dm.spec import TASKS

    spec, m = result.run.spec, result.run.metrics
    got = []
    if result.run.method_version not in (None, method(spec["method"]).version):
        got.append(f"method version {result.run.method_version}")
    task = TASKS.get(spec.get("task"))
    if task is not None and m.get("task_version") not in (None, task.version):
        got.append(f"task version {m['task_version']}")
    return ", ".join(got) or "another key"


def plan(runs: list[tuple[str, dict]], axes_named: list[str], rows: list[RunResult],
         where: dict | None = None) -> dict:
    """What of a sweep's ``runs`` (``expand``'s ``(key, resolved)``; only those whose flat
    settings match ``where``, :class:`KeyError` for a setting no run has) the ``rows`` hold:
    ``{"runs", "held", "to_run", "groups", "estimate_cpu_hours", "runs_without_estimate",
    "missing"}``. A group is the runs to do that agree on every setting of ``axes_named`` (the
    sweep file's axes and include keys) that varies among ``runs``, but the seed; it has
    their seeds, a cost from like runs in the rows (:func:`_like_seconds`: their wall time,
    on the machine they came from) and, where the rows hold the same settings under another
    key, at which versions (``held_as``). A run whose model another run to do trains first
    (an evaluation-only axis: timesteps, eval backend, depth noise) costs an evaluation: the
    median wall time of the rows' runs that reused a model, of its :data:`EVAL_LIKE`
    settings (``evaluations``: how many of the group's runs, ``evaluation_seconds`` their
    cost; without such rows it costs a like run, counted in ``training_seconds``). A model
    that only a held row trained counts as not trained: the rows travel without the stage
    cache."""
    from statistics import median

    from c3dm.methods import methods
    from c3dm.spec import stage_keys
    from reports.rows import cell_spec, flat_items

    known = methods()
    flats = {k: dict(flat_items(s)) for k, s in runs}
    for field, value in (where or {}).items():
        if not any(field in f for f in flats.values()):
            raise KeyError(field)
        runs = [(k, s) for k, s in runs if flats[k].get(field) == value]
    held = {r.key for r in rows}
    missing = [s for key, s in runs if key not in held]
    keys = {k for k, _ in runs}
    cost: dict[tuple, list[float]] = {}
    eval_cost: dict[tuple, list[float]] = {}
    older: dict[tuple, str] = {}  # the same settings under a key this code no longer gives
    for r in rows:
        m = r.run.metrics
        if isinstance(m.get("wall_seconds"), int | float):
            if m.get("model_reused"):
                eval_cost.setdefault(tuple(r.run.spec.get(k) for k in EVAL_LIKE), []).append(
                    float(m["wall_seconds"]))
            else:
                cost.setdefault(tuple(r.run.spec.get(k) for k in LIKE), []).append(
                    float(m["wall_seconds"]))
        if r.key not in keys and r.run.spec.get("method") in known:  # a renamed one: no
            older.setdefault((cell_spec(r.run.spec), r.run.spec.get("seed")), _versions(r))
    axes = [a for a in axes_named if a != "seed"
            and len({repr(f.get(a)) for f in flats.values()}) > 1]
    groups: dict[str, dict] = {}
    trained: set[str] = set()  # model keys a run to do trains
    paces: dict[int, dict] = {}  # _like_seconds' task factors' table, built once a batch
    for key, s in runs:
        if key in held:
            continue
        settings = {a: flats[key][a] for a in axes if flats[key].get(a) is not None}
        g = groups.setdefault(dumps(settings), {
            "settings": settings, "seeds": [], "runs": 0, "seconds": None, "like_rows": 0,
            "scaled_from": None, "task_factor": None, "held_as": [], "evaluations": 0,
            "evaluation_seconds": 0.0, "training_seconds": 0.0})
        g["runs"] += 1
        g["seeds"].append(s.get("seed"))
        was = older.get((cell_spec(s), s.get("seed")))
        if was is not None and was not in g["held_as"]:
            g["held_as"].append(was)
        model = stage_keys(s)["model"]
        evaluation = eval_cost.get(tuple(s.get(k) for k in EVAL_LIKE))
        if model in trained and evaluation:
            g["evaluations"] += 1
            g["evaluation_seconds"] += median(evaluation)
            g["seconds"] = (g["seconds"] or 0.0) + median(evaluation)
            continue
        trained.add(model)
        like = _like_seconds(s, cost, paces)
        if like is not None:
            g["seconds"] = (g["seconds"] or 0.0) + like[0]
            g["training_seconds"] += like[0]
            g["like_rows"], g["scaled_from"], g["task_factor"] = like[1:]
    out = list(groups.values())
    return {"runs": len(runs), "held": len(runs) - len(missing), "to_run": len(missing),
            "groups": out,
            "estimate_cpu_hours": round(sum(g["seconds"] or 0.0 for g in out) / 3600, 2),
            "runs_without_estimate": sum(g["runs"] for g in out if g["seconds"] is None),
            "missing": missing}


# -- routes -----------------------------------------------------------------------------------
def _body_items(req) -> list[tuple[int, object]]:
    """The body's rows: a JSON array, or JSON lines; ``lines[i]`` is the i-th element/line."""
    ctype = (req.headers.get("Content-Type") or "").split(";")[0].strip().lower()
    if ctype not in ROW_TYPES:
        raise ApiError(415, "unsupported_media_type", "send rows as application/x-ndjson (JSON "
                       "lines) or application/json (an array)",
                       [{"path": "headers.Content-Type", "message": f"got {ctype!r}"}])
    try:
        text = req.body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ApiError(400, "invalid_json", "the body is not UTF-8",
                       [{"path": "(body)", "message": str(exc)}]) from None
    if not text.strip():
        raise ApiError(400, "invalid_json", "the body is empty: send result rows",
                       [{"path": "(body)", "message": "empty"}])
    try:
        if text.lstrip().startswith("["):
            try:
                array = loads(text)
            except ValueError as exc:
                raise ApiError(400, "invalid_json", "the body is not valid JSON",
                               [{"path": "(body)", "message": str(exc)}]) from None
            items = list(enumerate(array))
        else:
            items = list(parse_lines(text))
    except RowError as exc:
        raise ApiError(400, "invalid_json", "a line is not valid JSON", exc.details) from None
    if len(items) > MAX_LINES:
        raise ApiError(413, "too_many_rows", f"{len(items)} rows; at most {MAX_LINES} a request",
                       [{"path": "(body)", "message": f"at most {MAX_LINES} rows"}])
    return items


def post_results(req):
    """``POST /results``: validate every row, then import the runs (all or nothing)."""
    from service.api import _resp

    items = _body_items(req)
    try:
        results = group(items)
    except RowError as exc:
        raise ApiError(422, "invalid_rows", "some rows are invalid", exc.details) from None
    summary = import_results(req.app.store, req.app.data_dir, results, "POST /results")
    req.app.dispatcher.wake()  # queued runs of these keys are linked to them on its next pass
    return _resp(200, summary)


def sweep_rows(req):
    """``GET /sweeps/{id}/rows``: the sweep's succeeded runs as rows (JSON lines)."""
    from service.api import _resp, _sweep_or_404

    sweep = _sweep_or_404(req)
    runs = req.app.store.all("SELECT id, key, dir FROM runs WHERE sweep_id = ? AND status = "
                             "'succeeded' ORDER BY seq", (sweep["id"],))
    results, seen, skipped = [], set(), 0
    for run in runs:
        if run["key"] in seen:
            continue
        try:
            res = rows_from_folder(req.app.data_dir / run["dir"])
        except (OSError, RowError) as exc:
            log.warning("rows of sweep %s: run %s skipped: %s", sweep["id"], run["id"], exc)
            skipped += 1
            continue
        if res.key != run["key"]:
            log.warning("rows of sweep %s: run %s skipped: its folder holds run %s",
                        sweep["id"], run["id"], res.key)
            skipped += 1
            continue
        seen.add(res.key)
        results.append(res)
    per_run = [list(res.lines()) for res in results]  # run rows first, then the episodes
    body = "".join(f"{lines[0]}\n" for lines in per_run) + "".join(
        f"{line}\n" for lines in per_run for line in lines[1:])
    return _resp(200, body.encode(), content_type="application/x-ndjson",
                 headers={"X-Runs": str(len(results)), "X-Runs-Skipped": str(skipped)})
