"""SweepSpec: validation and expansion into resolved, deduplicated RunSpecs.

A sweep is ``base`` (a partial RunSpec) x the Cartesian product of ``grid`` (axis -> values;
an axis is a RunSpec field, or a policy setting as ``policy.<setting>``) x ``seeds``, plus
``include`` (partial RunSpecs laid over ``base``, their ``policy`` blocks merged, also x
``seeds`` unless they set ``seed``). Each combination drops the fields that do not apply to
its task and
method (:func:`c3dm.spec.drop_inapplicable`) before it is resolved, so a ``drift`` axis
collapses for Conv-MLP; combinations with the same run key are one run.

Errors name the exact place: ``grid.demos[1]``, ``base.method``, ``include[0].epochs``,
``seeds[2]``.
"""

from __future__ import annotations

import itertools
import json
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from c3dm.methods import methods
from c3dm.spec import FIELDS, RunSpec, SpecError, drop_inapplicable, resolve, run_key
from service.errors import ApiError, pydantic_path

POLICY_AXIS = "policy."

MAX_RUNS = 20_000  # a sweep that expands past this is refused (overshooting grids)
MAX_AXIS_VALUES = 1000


Axes = Annotated[list[str], Field(max_length=8)]  # (a string axis's length is not bounded
# by this: ``max_length`` on the union used to cap "eval_distractors" at 8 characters)


class ReportHints(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    """How the report lays the sweep out (:mod:`reports`): an axis or a list of axes each."""

    rows: str | Axes = Field(default_factory=list)
    columns: str | Axes = Field(default_factory=list)
    series: str | Axes = Field(default_factory=list)
    metric: str | None = Field(None, max_length=100)
    x: str | None = Field(None, max_length=100)
    paper: str | None = Field(None, max_length=100)


class SweepSpec(BaseModel):
    """The body of ``POST /sweeps``."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(min_length=1, max_length=200)
    base: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    include: list[dict[str, Any]] = Field(default_factory=list, max_length=MAX_RUNS)
    seeds: list[int] | None = Field(None, min_length=1, max_length=MAX_RUNS)
    report: ReportHints = Field(default_factory=ReportHints)
    force: bool = False
    max_attempts: int = Field(2, ge=1, le=10)
    time_limit_s: float | None = Field(None, gt=0, le=7 * 86400)
    priority: int = Field(0, ge=-100, le=100, description="queue order: queued runs of a "
                          "higher priority start first, equal ones in the order queued; "
                          "POST /sweeps/{id}/priority changes it later")


def _settings() -> set[str]:
    """Every setting of every registered method (``policy.<setting>`` axes)."""
    return {name for m in methods().values() for name in m.settings.model_fields}


def _axis_error(axis: str) -> str | None:
    """Why ``axis`` cannot be a grid or report axis (None: it can)."""
    if axis.startswith(POLICY_AXIS):
        if axis[len(POLICY_AXIS):] not in _settings():
            return ("not a setting of any method; valid: "
                    + ", ".join(POLICY_AXIS + n for n in sorted(_settings())))
        return None
    if axis not in FIELDS or axis == "policy":
        return (f"unknown RunSpec field; valid fields: {', '.join(FIELDS)} or "
                f"{POLICY_AXIS}<setting>")
    return None


def _field_errors(data: dict, prefix: str) -> list[dict[str, str]]:
    """Per-field type/value errors of a partial spec (applicability is checked later)."""
    try:
        RunSpec.model_validate(data)
    except ValidationError as exc:
        return [_detail(prefix, err) for err in exc.errors(include_url=False)]
    return []


def _detail(prefix: str, err: dict) -> dict[str, str]:
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = f"unknown RunSpec field; valid fields: {', '.join(FIELDS)}"
    elif "input" in err and err["type"] != "missing":
        msg = f"{msg}, got {json.dumps(err['input'], default=str)[:200]}"
    return {"path": pydantic_path(err["loc"], prefix), "message": msg}


def _int_fields() -> frozenset[str]:
    """The RunSpec fields whose values are integers."""
    props = RunSpec.model_json_schema()["properties"]
    return frozenset(name for name, sch in props.items()
                     if any(alt.get("type") == "integer" for alt in sch.get("anyOf", [sch])))


INT_FIELDS = _int_fields()


def _int(v: Any) -> Any:
    """927.0 read as 927: JSON has one number type, and JSON Schema calls 927.0 an integer."""
    return int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2**63 else v


def _integral(body: dict) -> dict:
    """``body`` with integral floats turned into ints where the SweepSpec wants an integer."""
    def run(part: Any) -> Any:
        if not isinstance(part, dict):
            return part
        return {k: _int(v) if k in INT_FIELDS else v for k, v in part.items()}

    out = dict(body)
    if "base" in out:
        out["base"] = run(out["base"])
    if isinstance(out.get("include"), list):
        out["include"] = [run(x) for x in out["include"]]
    if isinstance(out.get("grid"), dict):
        out["grid"] = {a: [_int(v) for v in vs] if a in INT_FIELDS and isinstance(vs, list)
                       else vs for a, vs in out["grid"].items()}
    if isinstance(out.get("seeds"), list):
        out["seeds"] = [_int(v) for v in out["seeds"]]
    if "max_attempts" in out:
        out["max_attempts"] = _int(out["max_attempts"])
    return out


def validate(body: Any) -> SweepSpec:
    """Check a posted body; raises :class:`ApiError` 422 listing every problem found."""
    if not isinstance(body, dict):
        raise ApiError(422, "invalid_sweep", "a SweepSpec must be a JSON object",
                       [{"path": "(body)", "message": f"got {type(body).__name__}"}])
    body = _integral(body)
    try:
        spec = SweepSpec.model_validate(body)
    except ValidationError as exc:
        details = []
        for err in exc.errors(include_url=False):
            d = _detail("", err)
            if err["type"] == "extra_forbidden" and len(err["loc"]) == 1:
                d["message"] = f"unknown field; valid fields: {', '.join(SweepSpec.model_fields)}"
            details.append(d)
        raise ApiError(422, "invalid_sweep", "the SweepSpec is invalid", details) from None
    details = _field_errors(spec.base, "base")
    for axis, values in spec.grid.items():
        problem = _axis_error(axis)
        if problem:
            details.append({"path": f"grid.{axis}", "message": problem})
            continue
        if not values:
            details.append({"path": f"grid.{axis}", "message": "an axis needs one value or more"})
        if len(values) > MAX_AXIS_VALUES:
            details.append({"path": f"grid.{axis}",
                            "message": f"at most {MAX_AXIS_VALUES} values an axis, got "
                                       f"{len(values)}"})
            continue  # not each of them checked: the answer stays small
        if axis == "seed" and spec.seeds is not None:
            details.append({"path": "grid.seed", "message": "give seeds in `seeds` or as a "
                                                            "grid axis, not both"})
        if axis.startswith(POLICY_AXIS):
            continue  # a setting's values are checked against each method at expansion
        for i, value in enumerate(values):
            for d in _field_errors({axis: value}, ""):
                details.append({"path": f"grid.{axis}[{i}]", "message": d["message"]})
    for i, inc in enumerate(spec.include):
        details += _field_errors(inc, f"include[{i}]")
    for i, seed in enumerate(spec.seeds or []):
        if not 0 <= seed <= 2**31 - 1:
            details.append({"path": f"seeds[{i}]", "message": f"a seed is in [0, 2**31 - 1], "
                                                              f"got {seed}"})
    for part in ("rows", "columns", "series", "x"):
        axes = getattr(spec.report, part)
        for i, axis in enumerate([axes] if isinstance(axes, str) else axes or []):
            if _axis_error(axis):
                path = f"report.{part}" if isinstance(axes, str) else f"report.{part}[{i}]"
                details.append({"path": path, "message": f"not a RunSpec field or policy "
                                                         f"setting: {axis!r}"})
    from reports.paper import PAPER_TABLES
    from reports.stats import NUMERIC_METRICS

    if spec.report.metric is not None and spec.report.metric not in NUMERIC_METRICS:
        details.append({"path": "report.metric", "message": "not a numeric metric; one of "
                                                            + ", ".join(NUMERIC_METRICS)})

    if spec.report.paper is not None and spec.report.paper not in PAPER_TABLES:
        details.append({"path": "report.paper", "message": "not a paper table; one of "
                                                           + ", ".join(PAPER_TABLES)})
    if details:
        raise ApiError(422, "invalid_sweep", "the SweepSpec is invalid", details)
    return spec


def _combinations(spec: SweepSpec):
    """Yield ``(data, origin)``: each partial spec and, per field, where its value came from."""
    axes = list(spec.grid)
    seeds = spec.seeds if spec.seeds is not None else [None]
    # a sweep of includes only has no grid cell of its own: the base is what they start from
    n = 0 if (spec.include and not spec.grid) else 1
    for values in spec.grid.values():
        n *= len(values)
    total = n * len(seeds) + len(spec.include) * len(seeds)
    if total > MAX_RUNS:
        raise ApiError(422, "sweep_too_large", f"the sweep expands to {total} combinations; "
                       f"the limit is {MAX_RUNS}",
                       [{"path": "grid", "message": f"{total} combinations > {MAX_RUNS}"}])
    for idx in itertools.product(*(range(len(spec.grid[a])) for a in axes)) if n else ():
        combo = {a: spec.grid[a][i] for a, i in zip(axes, idx, strict=True)}
        for s_i, seed in enumerate(seeds):
            data = _lay(spec.base, {a: v for a, v in combo.items()
                                    if not a.startswith(POLICY_AXIS)})
            settings = {a[len(POLICY_AXIS):]: v for a, v in combo.items()
                        if a.startswith(POLICY_AXIS)}
            if settings:
                data["policy"] = {**(data.get("policy") or {}), **settings}
            origin = {a: f"grid.{a}[{i}]" for a, i in zip(axes, idx, strict=True)}
            if seed is not None:
                data["seed"], origin["seed"] = seed, f"seeds[{s_i}]"
            yield data, origin
    for i, inc in enumerate(spec.include):
        for s_i, seed in enumerate(seeds):
            data = _lay(spec.base, inc)
            origin = {k: f"include[{i}].{k}" for k in inc}
            origin.update({f"policy.{k}": f"include[{i}].policy.{k}"
                           for k in (inc.get("policy") or {}) if isinstance(inc["policy"], dict)})
            if seed is not None and "seed" not in inc:
                data["seed"], origin["seed"] = seed, f"seeds[{s_i}]"
            yield data, origin


def _lay(base: dict, over: dict) -> dict:
    """``over`` laid over ``base``; their ``policy`` blocks merge setting by setting."""
    out = {**base, **over}
    if isinstance(base.get("policy"), dict) and isinstance(over.get("policy"), dict):
        out["policy"] = {**base["policy"], **over["policy"]}
    return out


def expand(spec: SweepSpec) -> list[tuple[str, dict]]:
    """``[(run_key, resolved)]`` in grid order, duplicates removed."""
    out: dict[str, dict] = {}
    details: list[dict[str, str]] = []
    for data, origin in _combinations(spec):
        try:
            resolved = resolve(drop_inapplicable(data))
        except SpecError as exc:
            for d in exc.details:
                field = d["path"].split(".")[0]
                path = (origin.get(d["path"]) or origin.get(field)
                        or (f"base.{d['path']}" if field in spec.base else d["path"]))
                item = {"path": path, "message": d["message"]}
                if item not in details:
                    details.append(item)
            continue
        out.setdefault(run_key(resolved), resolved)
    if details:
        raise ApiError(422, "invalid_sweep", "some combinations of the sweep are invalid",
                       details[:50])
    return list(out.items())
