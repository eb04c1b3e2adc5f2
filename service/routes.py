"""The route table: every route the coordinator answers, as data.

The HTTP layer (:mod:`service.app`) matches requests against :data:`ROUTES`, the OpenAPI
document (:mod:`service.openapi`) is generated from it, and the tests walk it. A route may
later get an ``html`` handler beside its JSON one (report pages): the server then picks by the
``Accept`` header, so ``GET /runs/{id}`` serves a page to a browser and JSON to everyone else.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

from service import api, pages, results, schedule_api


@dataclass(frozen=True)
class Param:
    name: str
    schema: dict
    description: str = ""


@dataclass(frozen=True)
class Route:
    method: str
    pattern: str                     # "/sweeps/{id}"; "{path+}" takes the rest of the path
    handler: Callable
    summary: str
    auth: bool | str = False         # state-changing: needs the bearer token when one is set;
                                     # "run": the token or the run's attempt secret
    body: str | None = None          # the request body's schema name in the OpenAPI document
    query: tuple[Param, ...] = ()
    responses: dict[int, str] = field(default_factory=dict)  # status -> schema name
    produces: str = "application/json"
    html: Callable | None = None     # a page for browsers (content negotiation), later

    @property
    def name(self) -> str:
        return f"{self.method} {self.pattern}"

    @cached_property
    def parts(self) -> tuple[str, ...]:
        return tuple(self.pattern.strip("/").split("/")) if self.pattern != "/" else ()

    def match(self, segments: list[str]) -> dict[str, str] | None:
        parts = self.parts
        if len(parts) != len(segments) and not (parts and parts[-1].endswith("+}")):
            return None
        params: dict[str, str] = {}
        for i, part in enumerate(parts):
            if part.endswith("+}"):
                if i >= len(segments):
                    return None
                params[part[1:-2]] = "/".join(segments[i:])
                params["_segments"] = segments[i:]  # type: ignore[assignment]
                return params
            if i >= len(segments):
                return None
            if part.startswith("{"):
                if not segments[i]:
                    return None
                params[part[1:-1]] = segments[i]
            elif part != segments[i]:
                return None
        return params if len(parts) == len(segments) else None


STATUS_Q = Param("status", {"type": "string", "enum": ["queued", "running", "succeeded",
                                                        "failed", "cancelled"]},
                 "only items with this status")
LIMIT_Q = Param("limit", {"type": "integer", "minimum": 1, "maximum": 1000, "default": 100},
                "page size")
CURSOR_Q = Param("cursor", {"type": "string", "pattern": "^[0-9]{1,18}$"},
                 "`next_cursor` of the previous page")
ERR = {404: "Error"}  # besides 400 and 503 (any route) and 401 (a guarded route)
WRITE_ERR = {**ERR, 408: "Error", 409: "Error", 411: "Error", 413: "Error", 415: "Error",
             422: "Error", 507: "Error"}
FILE = {200: "binary", 206: "binary", 416: "Error", **ERR}

ROUTES: tuple[Route, ...] = (
    Route("GET", "/", pages.index, "the sweeps page (HTML), newest first",
          produces="text/html", responses={200: "html"}),
    Route("GET", "/sweeps/{id}/report", pages.sweep_report,
          "a sweep's report page (HTML): tables, plots, runs; live while it runs",
          produces="text/html", responses={200: "html", **ERR}),
    *(Route("GET", f"/sweeps/{{id}}/report.{fmt}", pages.export(fmt),
            f"the sweep's report tables as {fmt}", produces=ctype,
            responses={200: "object" if fmt == "json" else "text", **ERR})
      for fmt, ctype in (("csv", "text/csv"), ("md", "text/markdown"),
                         ("tex", "application/x-tex"), ("json", "application/json"))),
    Route("GET", "/healthz", api.healthz, "liveness, workers and schema version",
          responses={200: "Health"}),
    Route("GET", "/metrics", api.metrics, "Prometheus metrics (text exposition format)",
          produces="text/plain", responses={200: "text"}),
    Route("GET", "/openapi.json", api.openapi, "this document", responses={200: "object"}),
    Route("POST", "/sweeps", api.create_sweep, "submit a sweep (expanded, deduplicated, queued)",
          auth=True, body="SweepSpec",
          responses={201: "SweepCreated", **WRITE_ERR}),
    Route("GET", "/sweeps", api.list_sweeps, "sweeps, newest first, paginated",
          query=(STATUS_Q, LIMIT_Q, CURSOR_Q), responses={200: "SweepList", **ERR}),
    Route("GET", "/sweeps/{id}", api.get_sweep, "a sweep: counts by status, progress, ETA",
          responses={200: "Sweep", **ERR}),
    Route("POST", "/sweeps/{id}/cancel", api.cancel_sweep,
          "cancel queued and running runs (their process groups are killed)", auth=True,
          responses={200: "Sweep", **WRITE_ERR}),
    Route("POST", "/sweeps/{id}/retry", api.retry_sweep,
          "re-queue the sweep's failed and cancelled runs", auth=True,
          responses={200: "Sweep", **WRITE_ERR}),
    Route("POST", "/sweeps/{id}/priority", api.set_priority,
          "set the sweep's queue priority (-100 to 100; higher starts first, equal ones in "
          "the order queued)", auth=True, body="Priority",
          responses={200: "Sweep", **WRITE_ERR}),
    Route("GET", "/sweeps/{id}/runs", api.list_runs, "a sweep's runs, paginated",
          query=(STATUS_Q, LIMIT_Q, CURSOR_Q), responses={200: "RunList", **ERR}),
    Route("GET", "/sweeps/{id}/rows", results.sweep_rows,
          "the sweep's result rows (JSON lines): one per succeeded run, then one per "
          "evaluation episode", produces="application/x-ndjson",
          responses={200: "text", **ERR}),
    Route("POST", "/results", results.post_results,
          "import result rows (JSON lines or a JSON array): sweeps here then reuse them",
          auth=True, body="ResultRows", responses={200: "ImportSummary", **WRITE_ERR}),
    Route("GET", "/runs/{id}", api.get_run, "a run: spec, status, attempts, progress, metrics "
          "(an HTML page when the client prefers text/html)",
          responses={200: "Run", **ERR}, html=pages.run_page),
    Route("POST", "/runs/{id}/cancel", api.cancel_run,
          "cancel one queued or running run (its process group is killed; the sweep goes on, "
          "and its retry re-queues the run)", auth=True, responses={200: "Run", **WRITE_ERR}),
    Route("GET", "/runs/{id}/log", api.get_log, "the run's log.txt", produces="text/plain",
          responses={200: "text", 206: "text", 416: "Error", **ERR}),
    Route("GET", "/runs/{id}/events", api.list_events, "the run's progress events",
          query=(Param("after", {"type": "integer", "minimum": 0, "maximum": 2**62,
                                 "default": 0}, "events with an id above this"), LIMIT_Q),
          responses={200: "EventList", **ERR}),
    Route("POST", "/runs/{id}/events", api.post_events,
          "report progress events of a running run (remote executors: the API token or "
          "the attempt's own secret, C3DM_ATTEMPT)", auth="run",
          body="EventBatch", responses={202: "Accepted", **WRITE_ERR}),
    Route("GET", "/runs/{id}/artifacts/{path+}", api.get_artifact,
          "a file of the run folder (streamed; one byte range with Range)",
          produces="application/octet-stream", responses=FILE),
    # -- schedules (service.schedule_api) --
    Route("POST", "/schedules", schedule_api.create_schedule,
          "add a schedule: a cron expression, a time zone and a sweep (inline or a file in "
          "sweeps/); the answer carries its id and next firing", auth=True,
          body="ScheduleSpec", responses={201: "Schedule", **WRITE_ERR}),
    Route("GET", "/schedules", schedule_api.list_schedules, "schedules, newest first",
          query=(LIMIT_Q, CURSOR_Q), responses={200: "ScheduleList", **ERR}),
    Route("GET", "/schedules/{id}", schedule_api.get_schedule,
          "a schedule, its firings and their regression flags (an HTML page when the client "
          "prefers text/html)", responses={200: "Schedule", **ERR},
          html=schedule_api.schedule_page),
    Route("PATCH", "/schedules/{id}", schedule_api.patch_schedule,
          "pause or resume, pin a baseline firing, rename, change force or the webhook",
          auth=True, body="SchedulePatch", responses={200: "Schedule", **WRITE_ERR}),
    Route("DELETE", "/schedules/{id}", schedule_api.delete_schedule,
          "retire a schedule (its firings and sweeps stay)", auth=True,
          responses={200: "Deleted", **WRITE_ERR}),
    Route("POST", "/schedules/{id}/run", schedule_api.run_schedule,
          "fire a schedule now (a manual firing, outside its cron slots)", auth=True,
          responses={201: "Firing", **WRITE_ERR}),
)

ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _by_first_segment() -> dict[str, tuple[Route, ...]]:
    """The routes a path can match, keyed by its first segment ("" for ``/``), in table
    order: a request tries a handful of routes, not all of them."""
    assert not any(r.parts and r.parts[0].startswith("{") for r in ROUTES), \
        "a route starting with a parameter would need every bucket"
    out: dict[str, list[Route]] = {}
    for route in ROUTES:
        out.setdefault(route.parts[0] if route.parts else "", []).append(route)
    return {k: tuple(v) for k, v in out.items()}


BY_FIRST_SEGMENT = _by_first_segment()


def find(method: str, segments: list[str]) -> tuple[Route | None, dict, list[str]]:
    """The route for a request, its path parameters, and the methods the path allows."""
    allowed: list[str] = []
    for route in BY_FIRST_SEGMENT.get(segments[0] if segments else "", ()):
        params = route.match(segments)
        if params is None:
            continue
        if route.method == method:
            return route, params, []
        allowed.append(route.method)
    return None, {}, allowed
