"""The OpenAPI 3.1 document, generated from the route table (:data:`service.routes.ROUTES`)
and the pydantic models, so it cannot drift from what the server answers.

It describes the running server exactly: the bounds and formats the server enforces
(``limit``, ``cursor``, ``after``, the Idempotency-Key, every SweepSpec field, each grid
axis's values typed as its RunSpec field), every status a route can answer, and — from the
running configuration — which routes need the bearer token (none without a token; the
writes with one; every route but ``/healthz`` with ``--auth-reads``). Rules across fields
(a grid axis given twice, combinations a task cannot run, a sweep past 20 000 runs) are
stated in the SweepSpec's description and answered 422.
"""

from __future__ import annotations

import copy
import functools

from c3dm.spec import FIELDS, RunSpec
from reports.results import EpisodeRow, RunRow
from service.events import COUNT_MAX, KINDS, STAGE_STATUSES, STAGES, T_MAX, TEXT_MAX
from service.sweeps import MAX_AXIS_VALUES, MAX_RUNS, POLICY_AXIS, SweepSpec, _settings

REF = "#/components/schemas/{model}"
STATUS = {"type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]}
NUM_OR_NULL = {"type": ["number", "null"]}


def _obj(props: dict, required: tuple = ()) -> dict:
    return {"type": "object", "properties": props, "required": list(required or props)}


def _ref(name: str) -> dict:
    return {"$ref": REF.format(model=name)}


def _sweep_schema(run: dict) -> dict:
    """SweepSpec as the server checks it: ``base`` and ``include`` items are partial RunSpecs,
    each grid axis a list of its field's values, seeds in range, report hints naming fields."""
    from reports.paper import PAPER_TABLES
    from reports.stats import NUMERIC_METRICS

    schema = SweepSpec.model_json_schema(ref_template=REF)
    schema.pop("$defs", None)
    props = schema["properties"]
    props["base"] = _ref("RunSpec")
    props["include"] = {"type": "array", "items": _ref("RunSpec"), "maxItems": MAX_RUNS}
    axes = {}
    for name in FIELDS:
        values = copy.deepcopy(run["properties"][name])
        for key in ("default", "title"):
            values.pop(key, None)
        axes[name] = {"type": "array", "items": values, "minItems": 1,
                      "maxItems": MAX_AXIS_VALUES}
    axes.pop("seed")  # seeds go in `seeds` (a grid axis `seed` is refused beside them)
    axes.pop("policy")  # a policy block is varied setting by setting:
    for name in sorted(_settings()):  # (values checked against the method's settings: 422)
        axes[POLICY_AXIS + name] = {"type": "array", "minItems": 1,
                                    "maxItems": MAX_AXIS_VALUES}
    props["grid"] = {"type": "object", "properties": axes, "additionalProperties": False}
    props["seeds"] = {"anyOf": [{"type": "array", "items": {"type": "integer", "minimum": 0,
                                                           "maximum": 2**31 - 1},
                                 "minItems": 1, "maxItems": MAX_RUNS}, {"type": "null"}]}
    field = {"type": "string", "enum": [f for f in FIELDS if f != "policy"]
             + [POLICY_AXIS + n for n in sorted(_settings())]}
    axes_or_one = {"anyOf": [field, {"type": "array", "items": field, "maxItems": 8}]}
    props["report"] = {"type": "object", "additionalProperties": False, "properties": {
        "rows": axes_or_one, "columns": axes_or_one, "series": axes_or_one,
        "metric": {"anyOf": [{"type": "string", "enum": list(NUMERIC_METRICS)},
                             {"type": "null"}]},
        "x": {"anyOf": [field, {"type": "null"}]},
        "paper": {"anyOf": [{"type": "string", "enum": list(PAPER_TABLES)},
                            {"type": "null"}]}}}
    schema["description"] = (
        "The body of POST /sweeps: base x grid (Cartesian product) x seeds, plus include. "
        f"Checked beyond this schema (422 invalid_sweep): the sweep expands to at most "
        f"{MAX_RUNS} runs; every combination is a valid run of its task and method.")
    return schema


def _event_schema() -> dict:
    count = {"type": "integer", "minimum": 0, "maximum": COUNT_MAX}
    total = {"type": "integer", "minimum": 1, "maximum": COUNT_MAX}
    needs = {"stage": ["stage", "status"], "progress": ["stage"], "error": ["message"]}
    return {
        "type": "object", "required": ["event"], "additionalProperties": True,
        "properties": {
            "event": {"type": "string", "enum": list(KINDS)},
            "t": {"type": "number", "minimum": 0, "maximum": T_MAX},
            "run": {"type": "string", "maxLength": 64},
            "stage": {"type": "string", "enum": list(STAGES)},
            "status": {"type": "string", "enum": list(STAGE_STATUSES)},
            "epoch": count, "epochs": total, "episode": count, "episodes": total,
            "loss": {"type": "number"},
            "success_rate": {"type": "number", "minimum": 0, "maximum": 1},
            "metrics": {"type": "object"},
            "message": {"type": "string", "maxLength": TEXT_MAX},
            "reason": {"type": "string", "maxLength": 64}},
        "allOf": [{"if": {"properties": {"event": {"const": kind}}, "required": ["event"]},
                   "then": {"required": fields}} for kind, fields in needs.items()],
        "description": "a worker's progress event; numbers finite, nested at most 32 deep"}


def _schemas() -> dict:
    out: dict = {}
    run_schema = RunSpec.model_json_schema(ref_template=REF)
    out.update(run_schema.pop("$defs", {}))
    out["RunSpec"] = run_schema
    out["SweepSpec"] = _sweep_schema(run_schema)
    for model in (RunRow, EpisodeRow):
        schema = model.model_json_schema(ref_template=REF)
        out.update(schema.pop("$defs", {}))
        out[model.__name__] = schema
    counts = _obj({s: {"type": "integer"} for s in STATUS["enum"]})
    summary = {"id": {"type": "string"}, "name": {"type": "string"}, "status": STATUS,
               "runs_total": {"type": "integer"}, "runs_new": {"type": "integer"},
               "runs_reused": {"type": "integer"}, "created_at": {"type": "number"},
               "finished_at": NUM_OR_NULL}
    run = {"id": {"type": "string"}, "sweep_id": {"type": "string"},
           "key": {"type": "string"}, "status": STATUS, "force": {"type": "boolean"},
           "reused_from": {"type": ["string", "null"]},
           "spec": _ref("RunSpec"), "attempts": {"type": "integer"},
           "progress": {"type": ["object", "null"]}, "metrics": {"type": ["object", "null"]},
           "error": {"type": ["object", "null"]}, "queued_at": NUM_OR_NULL,
           "started_at": NUM_OR_NULL, "finished_at": NUM_OR_NULL}
    out.update({
        "Error": _obj({"error": _obj({
            "code": {"type": "string"}, "message": {"type": "string"},
            "details": {"type": "array", "items": _obj({"path": {"type": "string"},
                                                        "message": {"type": "string"}})}})}),
        "SweepCreated": _obj(summary),
        "Sweep": _obj({**summary, "spec": _ref("SweepSpec"), "report": {"type": "object"},
                       "counts": counts, "progress": {"type": "number", "minimum": 0,
                                                      "maximum": 1},
                       "eta_s": NUM_OR_NULL, "updated_at": {"type": "number"},
                       "priority": PRIORITY, "runs_url": {"type": "string"}}),
        "Priority": {**_obj({"priority": PRIORITY}), "additionalProperties": False},
        "SweepList": _obj({"items": {"type": "array", "items": _ref("SweepCreated")},
                           "next_cursor": {"type": ["string", "null"]}}),
        "RunSummary": _obj(run),
        "Run": _obj({**run, "attempt_list": {"type": "array", "items": {"type": "object"}},
                     "artifacts": {"type": "array", "items": {"type": "string"}},
                     "log_url": {"type": "string"}}),
        "RunList": _obj({"items": {"type": "array", "items": _ref("RunSummary")},
                         "next_cursor": {"type": ["string", "null"]}}),
        "Event": _event_schema(),
        "EventList": _obj({"items": {"type": "array", "items": _ref("Event")}}),
        "EventBatch": {**_obj({"events": {"type": "array", "items": _ref("Event"),
                                          "minItems": 1, "maxItems": 1000}}),
                       "additionalProperties": False},
        "Accepted": _obj({"accepted": {"type": "integer"}}),
        "ResultRows": {"type": "array", "items": {"oneOf": [_ref("RunRow"),
                                                             _ref("EpisodeRow")]},
                       "description": "or the same rows as JSON lines (application/x-ndjson)"},
        "ImportSummary": _obj({"runs": {"type": "integer"}, "episodes": {"type": "integer"},
                               "imported": {"type": "integer"},
                               "unchanged": {"type": "integer"},
                               "conflicts": {"type": "array", "items": {"type": "string"}},
                               "not_reusable": {"type": "array",
                                                "items": {"type": "string"}}}),
        "Health": _obj({"status": {"type": "string"}, "schema_version": {"type": "integer"},
                        "workers": {"type": "integer"}, "busy": {"type": "integer"}}),
    })
    from service.schedules import SchedulePatch, ScheduleSpec

    for model in (ScheduleSpec, SchedulePatch):
        out[model.__name__] = model.model_json_schema(ref_template=REF)
    firing = {"id": {"type": "string"}, "trigger": {"type": "string",
                                                    "enum": ["cron", "catch-up", "manual"]},
              "slot_at": NUM_OR_NULL, "fired_at": {"type": "number"},
              "missed": {"type": "integer"}, "sweep_id": {"type": ["string", "null"]},
              "sweep_status": {"type": ["string", "null"]},
              "error": {"type": ["object", "null"]}, "compared_at": NUM_OR_NULL,
              "regressions": {"type": "integer"}, "comparison": {"type": ["object", "null"]}}
    sched = {"id": {"type": "string"}, "name": {"type": "string"}, "cron": {"type": "string"},
             "timezone": {"type": "string"}, "sweep_file": {"type": ["string", "null"]},
             "force": {"type": "boolean"}, "enabled": {"type": "boolean"},
             "next_at": NUM_OR_NULL, "next_at_local": {"type": ["string", "null"]},
             "baseline": {"type": ["string", "null"]}, "webhook": {"type": ["string", "null"]},
             "created_at": {"type": "number"}, "updated_at": {"type": "number"}}
    out.update({
        "Firing": _obj(firing),
        "ScheduleSummary": _obj(sched),
        "Schedule": _obj({**sched, "sweep": {"type": ["object", "null"]},
                          "firings_total": {"type": "integer"},
                          "regressions_total": {"type": "integer"},
                          "firings": {"type": "array", "items": _ref("Firing")}}),
        "ScheduleList": _obj({"items": {"type": "array", "items": _ref("ScheduleSummary")},
                              "next_cursor": {"type": ["string", "null"]}}),
        "Deleted": _obj({"id": {"type": "string"}, "deleted": {"type": "boolean"}}),
    })
    return out


def _content(route, status: int, schema_name: str) -> dict:
    if schema_name == "text":
        return {route.produces.split(";")[0]: {"schema": {"type": "string"}}}
    if schema_name == "html":
        return {"text/html": {"schema": {"type": "string"}}}
    if schema_name == "binary":  # served with its own type: text/plain, image/png, ...
        return {"*/*": {"schema": {"type": "string", "contentMediaType":
                                   "application/octet-stream"}}}
    if schema_name == "object":
        return {"application/json": {"schema": {"type": "object"}}}
    out = {"application/json": {"schema": _ref(schema_name)}}
    if route.html is not None and status == 200:  # a page for clients that accept text/html
        out["text/html"] = {"schema": {"type": "string"}}
    return out


ID = {"type": "string", "pattern": "^[A-Za-z0-9_-]{1,64}$"}
# a file of the run folder, as one path parameter: no '/', '\\' or NUL (a client encodes a
# '/' in it as %2F, which names no file), not '.' or '..'; nested files are reached with
# literal '/' between segments, which one OpenAPI path parameter cannot say
FILE_NAME = {"type": "string", "pattern": "^(?!\\.\\.?$)[^/\\\\\\x00]+$"}
PRIORITY = {"type": "integer", "minimum": -100, "maximum": 100}
EXAMPLES = {  # request bodies for the examples phase of a fuzzer, and for readers
    "Priority": {"priority": 10},
    "SweepSpec": {"name": "demos-x-seeds", "base": {"task": "synthetic", "epochs": 5,
                                                    "demos": 4, "image_size": 32},
                  "grid": {"demos": [4, 8]}, "seeds": [0, 1],
                  "report": {"rows": "demos", "metric": "success_rate"}},
    "EventBatch": {"events": [{"event": "progress", "stage": "train", "epoch": 3,
                               "epochs": 10, "loss": 0.25, "t": 1797400000.0}]},
}
# what any route may answer besides its own: a malformed request or query, a busy database
COMMON = {400: "Error", 503: "Error"}
LINKS = {  # for stateful testing: what a created sweep leads to
    ("POST", "/sweeps"): {
        "GetSweep": ("get_sweep", {"id": "$response.body#/id"}),
        "ListRuns": ("list_runs", {"id": "$response.body#/id"}),
        "CancelSweep": ("cancel_sweep", {"id": "$response.body#/id"}),
        "RetrySweep": ("retry_sweep", {"id": "$response.body#/id"}),
        "SetPriority": ("set_priority", {"id": "$response.body#/id"}),
        "SweepReport": ("sweep_report", {"id": "$response.body#/id"}),
    },
    ("GET", "/sweeps/{id}/runs"): {
        "GetRun": ("get_run", {"id": "$response.body#/items/0/id"}),
        "RunLog": ("get_log", {"id": "$response.body#/items/0/id"}),
        "RunEvents": ("list_events", {"id": "$response.body#/items/0/id"}),
        "PostEvents": ("post_events", {"id": "$response.body#/items/0/id"}),
    },
}


def document(writes_guarded: bool = False, reads_guarded: bool = False) -> dict:
    """The document for a server whose writes (a token is set) and reads (``--auth-reads``)
    need the bearer token."""
    return _document(bool(writes_guarded), bool(reads_guarded and writes_guarded))


def guarded(route, writes_guarded: bool, reads_guarded: bool) -> bool:
    """Whether ``route`` needs the token under this configuration (as the server decides)."""
    if not writes_guarded:
        return False
    return bool(route.auth) or (reads_guarded and route.pattern != "/healthz")


@functools.cache
def _document(writes_guarded: bool, reads_guarded: bool) -> dict:
    from service.routes import ROUTES

    paths: dict = {}
    for route in ROUTES:
        pattern = route.pattern.replace("{path+}", "{path}")
        op: dict = {"operationId": route.handler.__name__, "summary": route.summary,
                    "responses": {}}
        params = [{"name": p[1:-1].rstrip("+"), "in": "path", "required": True,
                   "schema": ID if p == "{id}" else FILE_NAME}
                  for p in route.pattern.split("/") if p.startswith("{")]
        params += [{"name": q.name, "in": "query", "required": False, "schema": q.schema,
                    "description": q.description} for q in route.query]
        if route.pattern == "/sweeps" and route.method == "POST":
            params.append({"name": "Idempotency-Key", "in": "header", "required": False,
                           "schema": {"type": "string", "pattern": "^[!-~]{1,200}$"},
                           "description": "a retried POST with the same key returns the first "
                                          "result (1 to 200 visible ASCII characters)"})
        if route.produces == "application/octet-stream" or route.pattern.endswith("/log"):
            params.append({"name": "Range", "in": "header", "required": False,
                           "schema": {"type": "string"},
                           "description": "one range `bytes=a-b`, `bytes=a-` or `bytes=-n` is "
                                          "served as 206 (416 past the end); any other value "
                                          "is ignored and the file served whole (RFC 9110)"})
        if params:
            op["parameters"] = params
        if route.body:
            op["requestBody"] = {"required": True, "content": {
                "application/json": {"schema": _ref(route.body), **(
                    {"example": EXAMPLES[route.body]} if route.body in EXAMPLES else {})}}}
        responses = {**COMMON, **route.responses}
        if guarded(route, writes_guarded, reads_guarded):
            op["security"] = [{"bearer": []}]
            responses[401] = "Error"
        for status, schema_name in sorted(responses.items()):
            op["responses"][str(status)] = {"description": _DESCRIPTIONS.get(status, "ok"),
                                            "content": _content(route, status, schema_name)}
        for name, (target, parameters) in LINKS.get((route.method, route.pattern), {}).items():
            ok = min(s for s in route.responses if s < 300)
            op["responses"][str(ok)].setdefault("links", {})[name] = {
                "operationId": target, "parameters": parameters}
        paths.setdefault(pattern, {})[route.method.lower()] = op
    auth = ("No route needs a token." if not writes_guarded else
            "Every route but /healthz needs `Authorization: Bearer <token>`." if reads_guarded
            else "State-changing routes need `Authorization: Bearer <token>`.")
    doc = {
        "openapi": "3.1.0",
        "info": {"title": "C3DM Lab coordinator", "version": "0.1.0",
                 "description": "Sweeps of C3DM runs: submit, watch, cancel, retry. Every 4xx "
                                "and 5xx answers the Error shape. " + auth},
        "jsonSchemaDialect": "https://json-schema.org/draft/2020-12/schema",
        "paths": paths,
        "components": {"schemas": _schemas()},
    }
    if writes_guarded:
        doc["components"]["securitySchemes"] = {"bearer": {
            "type": "http", "scheme": "bearer",
            "description": "the server's C3DM_API_TOKEN (POST /runs/{id}/events also takes the "
                           "run's attempt secret)"}}
    return doc


_DESCRIPTIONS = {200: "ok", 201: "created (or replayed for a known Idempotency-Key)",
                 202: "accepted", 206: "one byte range of the file",
                 400: "malformed request, or an invalid schedule (cron, time zone, sweep file)",
                 401: "missing or wrong token", 404: "unknown id or route",
                 405: "method not allowed", 408: "the body did not arrive in time",
                 409: "conflict", 411: "Content-Length required", 413: "body over 1 MiB",
                 415: "body is not application/json", 416: "range past the end of the file",
                 422: "invalid SweepSpec, events or rows", 503: "the database is busy (retry)",
                 507: "the coordinator's disk is full"}
