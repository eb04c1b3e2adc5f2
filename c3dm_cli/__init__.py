"""The ``c3dm`` command line.

The console entry point is the shell around every layer, outside them all (nothing imports
it): it imports each command module by name (``workers.cli`` adds ``run``); nothing in the
library itself imports ``workers`` or ``service``. Each command module exposes
``register(commands, bench)`` that adds its sub-parsers (to the top-level ``commands`` and to
the ``bench`` group) and sets ``handler`` on them. Modules keep their heavy imports (torch,
simulators) inside the handlers, so ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from c3dm.errors import UsageError

COMMAND_MODULES = (
    "c3dm.sim.cli", "workers.cli", "c3dm_cli.bench_synthetic", "c3dm_cli.bench_speed",
    "reports.cli", "service.cli",
)
__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="c3dm", description="C3DM Lab: train, evaluate and benchmark C3DM and baselines."
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench = commands.add_parser("bench", help="benchmarks that print figures (JSON with --json)")
    bench_cmds = bench.add_subparsers(dest="bench", metavar="BENCHMARK")
    bench.set_defaults(handler=lambda args: bench.print_help() or 2)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(commands, bench_cmds)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        code = int(handler(args) or 0)
        sys.stdout.flush()  # here, so a reader that left is caught below, not at exit
        return code
    except UsageError as exc:
        print(f"c3dm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("c3dm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `c3dm ... | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # a shell's status for a writer killed by SIGPIPE

