"""Progress events at the coordinator's door: checked where they enter, cleaned where stored.

Two ways in. ``POST /runs/{id}/events`` (remote executors) is checked strictly by
:func:`check_batch`: every problem is a 422 detail naming ``events[i].field``. A local
worker's ``events.jsonl`` is trusted but may be broken (a diverging run writes ``NaN``, a
crashed one half a line): :func:`clean` makes any decoded line storable — non-finite numbers
become ``null`` and their paths are listed in ``"nonfinite"`` — and :func:`check_event`'s
complaints are kept beside the event (``"invalid"``) rather than raised.

The shape (see :mod:`workers.run`): ``event`` names the kind; ``t`` is unix seconds; each kind
has its own typed fields below. Unknown extra fields are allowed (JSON values with finite
numbers, nested at most :data:`MAX_DEPTH` deep). The kinds, stages and bounds are those of
:mod:`c3dm.vocab`'s typed events (plus ``heartbeat``); the check is written out here rather
than run through those strict models because JSON has one number type: ``3.0`` is the
integer 3 for JSON Schema (the OpenAPI document) and is taken as such.
"""

from __future__ import annotations

import math
from typing import Any

from c3dm.vocab import EVENT_TYPES, STAGES

STAGE_STATUSES = ("start", "cached", "done", "resumed")
KINDS = (*EVENT_TYPES, "heartbeat")
MAX_DEPTH = 32            # JSON nesting, bodies and events alike
T_MAX = 1e11              # unix seconds: year 5138; a time past it is a bad clock or a fuzzer
COUNT_MAX = 10**9         # epochs, episodes
TEXT_MAX = 10_000         # error messages

def _int_in(lo: int, hi: int):
    def check(v):
        if isinstance(v, float) and v.is_integer():
            v = int(v) if abs(v) < 2**63 else v  # 3.0 is the integer 3 in JSON
        if not isinstance(v, int) or isinstance(v, bool):
            return f"an integer in [{lo}, {hi}]"
        return None if lo <= v <= hi else f"an integer in [{lo}, {hi}], got {v}"
    return check


def _num_in(lo: float, hi: float):
    def check(v):
        if not isinstance(v, int | float) or isinstance(v, bool):
            return f"a number in [{lo:g}, {hi:g}]"
        if not math.isfinite(v):
            return "a finite number"
        return None if lo <= v <= hi else f"a number in [{lo:g}, {hi:g}], got {v:g}"
    return check


def _finite(v):
    if not isinstance(v, int | float) or isinstance(v, bool):
        return "a number"
    return None if math.isfinite(v) else "a finite number"


def _one_of(values: tuple[str, ...]):
    def check(v):
        return None if v in values else f"one of {', '.join(values)}"
    return check


def _text(n: int):
    def check(v):
        if not isinstance(v, str):
            return "a string"
        return None if len(v) <= n else f"a string of at most {n} characters"
    return check


def _obj(v):
    return None if isinstance(v, dict) else "an object"


FIELDS: dict[str, Any] = {  # a known field has its type and range in every kind of event
    "t": _num_in(0, T_MAX),
    "run": _text(64),
    "stage": _one_of(STAGES),
    "status": _one_of(STAGE_STATUSES),
    "epoch": _int_in(0, COUNT_MAX),
    "epochs": _int_in(1, COUNT_MAX),
    "episode": _int_in(0, COUNT_MAX),
    "episodes": _int_in(1, COUNT_MAX),
    "loss": _finite,
    "success_rate": _num_in(0, 1),
    "metrics": _obj,
    "message": _text(TEXT_MAX),
    "reason": _text(64),
}
REQUIRED = {"stage": ("stage", "status"), "progress": ("stage",), "error": ("message",)}


def depth(value: Any, limit: int = MAX_DEPTH) -> int:
    """How deep ``value`` nests (a scalar is 0), counting at most to ``limit + 1``."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict | list):
            d += 1
            if d > limit:
                return d
            deepest = max(deepest, d)
            stack.extend((x, d) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def nonfinite_paths(value: Any, path: str = "") -> list[str]:
    """Paths of the non-finite floats inside ``value`` (``metrics.final_loss``)."""
    out: list[str] = []
    stack = [(value, path)]
    while stack:
        v, p = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            out.append(p or "(value)")
        elif isinstance(v, dict):
            stack.extend((x, f"{p}.{k}" if p else str(k)) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, f"{p}[{i}]") for i, x in enumerate(v))
    return sorted(out)


def finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (a copy where needed)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite(v) for v in value]
    return value


def check_event(ev: Any, path: str) -> list[dict[str, str]]:
    """The problems of one event, as error details (empty: it is valid)."""
    if not isinstance(ev, dict):
        return [{"path": path, "message": "an event is an object with a string `event`"}]
    kind = ev.get("event")
    if not isinstance(kind, str):
        return [{"path": f"{path}.event", "message": "a string: " + ", ".join(KINDS)}]
    if kind not in KINDS:
        return [{"path": f"{path}.event", "message": f"unknown kind {kind[:40]!r}; one of "
                                                     + ", ".join(KINDS)}]
    out = [{"path": f"{path}.{k}", "message": "required"} for k in REQUIRED.get(kind, ())
           if k not in ev]
    for name, value in ev.items():
        msg = FIELDS[name](value) if name in FIELDS else None
        if msg:
            out.append({"path": f"{path}.{name}", "message": msg})
    # (epoch past epochs is not refused: the schema cannot say it; the fraction is clamped)
    out += [{"path": f"{path}.{p}", "message": "a finite number"}
            for p in nonfinite_paths({k: v for k, v in ev.items() if k not in FIELDS})]
    if any(isinstance(v, dict | list) for v in ev.values()) and depth(ev) > MAX_DEPTH:
        out.append({"path": path, "message": f"nested more than {MAX_DEPTH} levels"})
    return out


def check_batch(body: Any, max_events: int) -> tuple[list[dict], list[dict[str, str]]]:
    """``(events, details)`` of a ``POST /runs/{id}/events`` body."""
    events = body.get("events") if isinstance(body, dict) else None
    if not isinstance(events, list) or not 0 < len(events) <= max_events:
        return [], [{"path": "events", "message": f"a list of 1 to {max_events} events"}]
    details = [{"path": k, "message": "unknown field"} for k in sorted(set(body) - {"events"})]
    for i, ev in enumerate(events):
        details += check_event(ev, f"events[{i}]")
    return events, details


def clean(ev: Any) -> dict | None:
    """A worker's decoded line made storable: an object with only finite numbers; problems
    noted in it (``nonfinite``, ``invalid``) rather than raised. ``None``: not an object."""
    if not isinstance(ev, dict):
        return None
    bad = nonfinite_paths(ev)
    problems = check_event(ev, "event")
    if bad or problems:
        ev = finite(ev)
        if bad:
            ev["nonfinite"] = bad[:20]
        if problems:
            ev["invalid"] = [f"{d['path']}: {d['message']}" for d in problems[:20]]
    return ev


def number(ev: dict, name: str, lo: float = 0.0, hi: float = math.inf) -> float | None:
    """``ev[name]`` when it is a finite number in [lo, hi] (bools are not numbers), else None."""
    v = ev.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return v if lo <= v <= hi else None
