"""Result rows: their shape, loading them from run folders, and the axes a set of them spans.

A **row** is one run (see the package docstring for the full shape)::

    {"run_id": str, "status": "queued"|"running"|"succeeded"|"failed"|"cancelled",
     "spec": {resolved RunSpec}, "metrics": {metrics.json} | None,
     "episodes": [episodes.jsonl rows] | None, "train": [train.jsonl rows] | None,
     "artifacts_url": "/runs/<id>/artifacts/", "fixation_png": bytes | None}

Only ``run_id``, ``spec`` and ``metrics`` are needed; the rest are optional. A run whose
``metrics`` is ``None`` (queued, running, failed) is listed but not aggregated.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from c3dm.spec import as_resolved_now, recorded_value

POLICY = "policy."  # a policy setting as an axis: ``policy.<setting>``
# Inference order of axes: the first ones become rows, derived fields come last so that they
# are dropped when another axis determines them (``noisy_samples`` follows ``constrain``).
AXIS_PRIORITY = (
    "method", "constrain", "task", "task_form", "drift", "distractors", "eval_distractors",
    "backend", "eval_backend", "physics", "observation", "eval_depth_noise", "train_depth_noise",
    "demos", "timesteps", "epochs", "eval_episodes", "batch_size", "lr", "encoder_width",
    "image_size", "schedule", "profile", "zoom_ratio", "noisy_samples",
)
NOT_AXES = ("seed",)  # aggregated over, never an axis


def is_finished(row: dict) -> bool:
    return row.get("metrics") is not None and row.get("status", "succeeded") == "succeeded"


def cell_spec(spec: dict) -> tuple:
    """The part of a spec that names its cell: everything but the seed. A field or setting
    added after rows were recorded reads as it would have resolved
    (:func:`c3dm.spec.as_resolved_now`), so rows recorded before it share the cells of rows
    recorded after."""
    full = as_resolved_now(spec)
    return tuple(sorted((k, _hashable(v)) for k, v in full.items() if k not in NOT_AXES))


def _hashable(v: Any) -> Any:
    return json.dumps(v, sort_keys=True) if isinstance(v, dict | list) else v


def spec_get(spec: dict, axis: str) -> Any:
    """A spec's value on ``axis`` (a field, or ``policy.<setting>``); a field added after the
    spec was recorded reads as it would have resolved (:func:`c3dm.spec.recorded_value`)."""
    if axis.startswith(POLICY):
        return (as_resolved_now(spec).get("policy") or {}).get(axis[len(POLICY):])
    if axis not in spec:
        return recorded_value(spec, axis)
    return spec.get(axis)


def flat_items(spec: dict):
    """``(axis, value)`` of a spec, its policy block as ``policy.<setting>`` axes (fields
    added after it was recorded as they would have resolved)."""
    for k, v in as_resolved_now(spec).items():
        if k == "policy" and isinstance(v, dict):
            yield from ((POLICY + name, x) for name, x in v.items())
        else:
            yield k, v


def axis_value(spec: dict, axes: Sequence[str]) -> tuple:
    return tuple(spec_get(spec, a) for a in axes)


def method_name(name: Any, constrain: Any = None) -> str:
    """A method's display name from the catalogue (C3DM-Mask for C3DM with the mask)."""
    from c3dm.methods import methods

    m = methods().get(name)
    if m is None:
        return str(name) + (f" ({constrain})" if constrain else "")
    return m.display_for({"constrain": constrain} if constrain else None)


def label(axes: Sequence[str], values: Sequence[Any]) -> str:
    """A cell label: ``("method", "constrain"), ("c3dm", "mask")`` -> ``"C3DM-Mask"``."""
    pairs = dict(zip(axes, values, strict=True))
    parts = []
    if "method" in pairs:
        parts.append(method_name(pairs.pop("method"), pairs.pop("constrain", None)))
    for axis, v in pairs.items():
        parts.append(value_label(axis, v))
    return " · ".join(parts) if parts else "all runs"


def value_label(axis: str, v: Any) -> str:
    if axis == "drift" and isinstance(v, bool):
        return "drift" if v else "no drift"
    if axis == "task_form" and v is not None:
        return f"{v} form"
    if axis == "physics" and v is not None:
        return f"{v} physics"
    if axis == "method":
        return method_name(v)
    if axis == "eval_depth_noise" and isinstance(v, str):
        return "exact depth" if v == "none" else f"{v} depth noise"
    if axis == "train_depth_noise" and isinstance(v, str):
        return "trained on exact depth" if v == "none" else f"trained with {v} depth noise"
    if isinstance(v, bool):
        return f"{axis} {'on' if v else 'off'}"
    if v is None:
        return "n/a"
    return str(v)


def axes_title(axes: Sequence[str]) -> str:
    """The header of labelled axes, in :func:`label`'s order (the method first)."""
    axes = sorted(axes, key=lambda a: a != "method")  # stable: the others keep their order
    names = ["model" if a == "method" and "constrain" in axes else a for a in axes
             if not (a == "constrain" and "method" in axes)]
    return " · ".join(names) if names else ""


def varying(specs: Iterable[dict]) -> list[str]:
    """Spec fields that take more than one value (the seed excluded), in priority order."""
    seen: dict[str, set] = {}
    for s in specs:
        for k, v in flat_items(s):
            if k not in NOT_AXES:
                seen.setdefault(k, set()).add(_hashable(v))
    out = [k for k, vals in seen.items() if len(vals) > 1]
    order = {k: i for i, k in enumerate(AXIS_PRIORITY)}
    return sorted(out, key=lambda k: (order.get(k, len(order)), k))


def determined(field: str, by: Sequence[str], specs: Sequence[dict]) -> bool:
    """Whether ``field``'s value is a function of the values of the fields ``by``."""
    seen: dict[tuple, Any] = {}
    for s in specs:
        key = axis_value(s, by)
        v = _hashable(spec_get(s, field))
        if seen.setdefault(key, v) != v:
            return False
    return True


def explaining_axes(specs: Sequence[dict], given: Sequence[str] = ()) -> list[str]:
    """The varying fields not determined by ``given`` nor by the ones kept before them."""
    kept = list(given)
    for f in varying(specs):
        if f not in kept and not determined(f, kept, specs):
            kept.append(f)
    return [f for f in kept if f not in given]


def sort_values(axes: Sequence[str], values: Iterable[tuple],
                order: dict[str, list] | None = None) -> list[tuple]:
    """Distinct axis values, in the sweep's grid order where known, else naturally."""
    from c3dm.methods import methods

    order = order or {}
    model_order = list(methods())  # the catalogue's order

    def key(vals: tuple):
        out = []
        for a, v in zip(axes, vals, strict=True):
            if a in order and v in order[a]:
                out.append((0, order[a].index(v), ""))
            elif a == "method":
                out.append((0, model_order.index(v) if v in model_order else 99, str(v)))
            elif a == "constrain":
                out.append((0, ["zoom", "mask", None].index(v) if v in ("zoom", "mask", None)
                            else 9, str(v)))
            elif isinstance(v, bool):
                out.append((0, int(v), ""))
            elif isinstance(v, int | float):
                out.append((0, v, ""))
            else:
                out.append((1, 0, str(v)))
        return out

    return sorted(set(values), key=key)


def is_numeric(axis: str, specs: Sequence[dict]) -> bool:
    vals = {spec_get(s, axis) for s in specs}
    return len(vals) > 1 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                 for v in vals)


# --- loading run folders ----------------------------------------------------------------

def _read_jsonl(path: Path) -> list[dict] | None:
    if not path.exists():
        return None
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip():
            out.append(json.loads(line))
    return out


def is_run_folder(p: Path) -> bool:
    """``spec.json`` and the run's log or metrics (a lone spec file is an input, not a run)."""
    return (p / "spec.json").is_file() and ((p / "log.txt").is_file()
                                            or (p / "metrics.json").is_file())


def run_folders(paths: Iterable[str | Path]) -> list[Path]:
    """Run folders (holding ``spec.json``) at or below each path, sorted, without repeats."""
    found: list[Path] = []
    for p in map(Path, paths):
        if is_run_folder(p):
            found.append(p)
        elif p.is_dir():
            found += sorted(q.parent for q in p.rglob("spec.json")
                            if "cache" not in q.parts and is_run_folder(q.parent))
    out, seen = [], set()
    for p in found:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            out.append(p)
    return out


def row_from_run_folder(path: str | Path, run_id: str | None = None,
                        with_images: bool = True) -> dict:
    """One row from a run folder written by ``c3dm run`` (``workers/run.py``)."""
    path = Path(path)
    spec = json.loads((path / "spec.json").read_text(encoding="utf-8"))
    metrics_path = path / "metrics.json"
    metrics = json.loads(metrics_path.read_text(encoding="utf-8")) \
        if metrics_path.exists() else None
    if metrics is not None:
        status = "succeeded"
    else:
        log = path / "log.txt"
        status = "failed" if log.exists() and "failed:" in log.read_text(errors="replace") \
            else "running"
    png = path / "fixation.png"
    artifacts = sorted(p.name for p in path.iterdir() if p.is_file())
    return {
        "run_id": run_id or path.name, "status": status, "spec": spec, "metrics": metrics,
        "episodes": _read_jsonl(path / "episodes.jsonl"),
        "train": _read_jsonl(path / "train.jsonl"),
        "artifacts_url": f"{path.as_posix().rstrip('/')}/", "artifacts": artifacts,
        "fixation_png": png.read_bytes() if with_images and png.exists() else None,
        "folder": str(path),
    }


def rows_from_run_folders(paths: Iterable[str | Path], with_images: bool = True) -> list[dict]:
    """Rows from run folders, or from folders holding run folders (searched recursively).

    ``run_id`` is the folder's name (made unique with ``-2``, ``-3`` ... where two share one);
    ``artifacts_url`` is the folder itself, so a page written next to it links to its files.
    """
    rows, ids = [], set()
    for p in run_folders(paths):
        rid, k = p.name, 2
        while rid in ids:
            rid, k = f"{p.name}-{k}", k + 1
        ids.add(rid)
        rows.append(row_from_run_folder(p, rid, with_images))
    return rows
