"""``c3dm run SPEC.json --out DIR``: one run end to end (see :mod:`workers.run`).

Progress: a bar per stage on a terminal; JSON lines (one event each) on stdout otherwise or
with ``--json``, which is what the coordinator reads. Exit status: 0 done, 1 the run failed
(the reason is in ``DIR/log.txt`` and the last event), 2 a bad spec or bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

DEFAULT_CACHE = "var/cache"


def register(commands, bench) -> None:
    p = commands.add_parser(
        "run", help="run one RunSpec: demos, training, evaluation, artifacts (cached)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _arguments(p)


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="a RunSpec JSON file (partial: the profile fills the rest); "
                                "'-' reads standard input")
    p.add_argument("--out", required=True, help="the run folder to write")
    p.add_argument("--cache", default=os.environ.get("C3DM_CACHE", DEFAULT_CACHE),
                   help="the stage cache shared by runs (default $C3DM_CACHE or "
                        f"{DEFAULT_CACHE})")
    p.add_argument("--json", action="store_true",
                   help="print progress events as JSON lines (default when not a terminal)")
    p.add_argument("--fresh-after", type=float, default=None, metavar="UNIX_SECONDS",
                   help="reuse no cached stage built before this time: demos, training and "
                        "evaluation run again, their results replacing the old entries (what "
                        "the coordinator passes for a forced run: its creation time)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one spec field, or a policy setting as policy.NAME (VALUE "
                        "parsed as JSON, else a string); repeatable")
    p.set_defaults(handler=cmd_run)


def _load(args) -> dict:
    from c3dm.errors import UsageError, read_json_arg

    data = read_json_arg(args.spec)
    if not isinstance(data, dict):
        raise UsageError(f"{args.spec}: a run spec must be a JSON object")
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep or not field:
            raise UsageError(f"--set takes FIELD=VALUE, got {item!r}")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        if field.startswith("policy."):
            if not isinstance(data.setdefault("policy", {}), dict):
                raise UsageError(f"{args.spec}: policy must be a JSON object")
            data["policy"][field.removeprefix("policy.")] = parsed
        else:
            data[field] = parsed
    return data


class _Bars:
    """Terminal progress: one tqdm bar per stage, fed by events."""

    def __init__(self):
        from tqdm import tqdm

        self.tqdm, self.bar, self.stage = tqdm, None, None

    def __call__(self, ev: dict) -> None:
        kind = ev["event"]
        if kind == "progress":
            total = ev.get("epochs") or ev.get("episodes")
            if self.stage != ev["stage"] or self.bar is None:
                self.close()
                self.stage = ev["stage"]
                self.bar = self.tqdm(total=total, desc=self.stage, unit="ep" if
                                     ev["stage"] != "train" else "epoch", mininterval=0.5)
            done = ev.get("epoch") or ev.get("episode")
            self.bar.update(done - self.bar.n)
            if "loss" in ev:
                self.bar.set_postfix(loss=f"{ev['loss']:.4f}", refresh=False)
            if "success_rate" in ev:
                self.bar.set_postfix(success=f"{ev['success_rate']:.2f}", refresh=False)
        elif kind == "stage" and ev["status"] in ("cached", "resumed"):
            self.close()
            print(f"{ev['stage']}: {ev['status']}", file=sys.stderr)
        elif kind in ("done", "error"):
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def cmd_run(args) -> int:
    from c3dm.errors import UsageError
    from c3dm.spec import SpecError, resolve

    data = _load(args)
    as_json = args.json or not sys.stdout.isatty()
    try:
        resolve(data)
    except SpecError as exc:
        from workers.run import error_code

        lines = "\n".join(f"  {d['path']}: {d['message']}" for d in exc.details)
        message = f"invalid run spec {args.spec}:\n{lines}"
        if as_json:  # the coordinator reads why from the events
            print(json.dumps({"event": "error", "t": round(time.time(), 3), "run": "",
                              "reason": error_code(exc), "message": message[:10_000]}),
                  flush=True)
        raise UsageError(message) from None
    from workers.run import execute, heartbeat

    if as_json:
        # events own stdout: whatever the libraries print (pybullet writes its banner to fd 1)
        # goes to stderr, so a reader sees nothing but JSON lines
        sys.stdout.flush()
        events = os.fdopen(os.dup(1), "w", buffering=1)
        os.dup2(2, 1)
        lock = threading.Lock()

        def emit(ev: dict) -> None:
            line = json.dumps(ev) + "\n"
            with lock:  # one line at a time: the heartbeat thread writes here too
                events.write(line)

    else:
        emit = _Bars()
    try:
        with heartbeat(emit, _heartbeat_s() if as_json else None):
            metrics = execute(data, args.out, args.cache, emit, args.fresh_after)
    except Exception as exc:  # the run failed: the reason is logged in the run folder
        print(f"c3dm run: failed: {type(exc).__name__}: {exc} (see {args.out}/log.txt)",
              file=sys.stderr)
        return 1
    finally:
        if not as_json:
            emit.close()
    lo, hi = metrics["success_ci95"]
    print(f"success {metrics['success_rate']:.3f} [{lo:.3f}, {hi:.3f}] over "
          f"{metrics['episodes']} episodes; {metrics['wall_seconds']:.1f} s; {args.out}",
          file=sys.stderr)
    return 0


def _heartbeat_s() -> float | None:
    """``$C3DM_HEARTBEAT_S``: set by the coordinator's local executor (else no heartbeat)."""
    try:
        return float(os.environ.get("C3DM_HEARTBEAT_S", "0"))
    except ValueError:
        return None


def main(argv=None) -> int:
    """``python -m workers.cli SPEC --out DIR``: the same as ``c3dm run``."""
    from c3dm.errors import UsageError

    parser = argparse.ArgumentParser(prog="python -m workers.cli", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_run(args)
    except UsageError as exc:
        print(f"c3dm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # every file of the run is written (atomically, synced) and closed by now: skip the
    # interpreter's teardown, which with torch loaded takes 1-3 s after the run's last event
    os._exit(code)
