"""The `jaxqpso` command line: plan segment files, plan paths, run the demo and the benchmarks.

Errors in the input (a missing column, a value that is not a number, NaN, a limit that is not
positive, times that do not increase, an unknown file type) are reported in one line naming the
file, row and column, without a traceback, and exit with status 2. Rows are numbered from 1 (the
first record after the header) in every message and flag. Infeasible segments are not errors:
they are written with `feasible=false` (use `--fail-infeasible` to exit with 1).

One module per command (`plan`, `path`, `demo`, `bench`), each with `register(sub)` and
`run(args)`; `_common` holds what they share and `_plot` the figures. Run
`jaxqpso COMMAND --help` for the options of each command.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from jaxqpso.cli import bench, demo, path, plan
from jaxqpso.cli._common import (
    EXIT_BAD_INPUT,
    EXIT_INFEASIBLE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    PLAN_FIELDS,
    Progress,
    UserError,
    cache_folder,
)
from jaxqpso.cli.bench import BENCHES, bench_folder
from jaxqpso.cli.demo import DEMO_DURATIONS

__all__ = [
    "BENCHES", "DEMO_DURATIONS", "EXIT_BAD_INPUT", "EXIT_INFEASIBLE", "EXIT_INTERRUPTED",
    "EXIT_OK", "PLAN_FIELDS", "Progress", "UserError", "bench_folder", "build_parser",
    "cache_folder", "main",
]  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    from jaxqpso import __version__

    parser = argparse.ArgumentParser(
        prog="jaxqpso",
        description="Batched joint-space trajectory planning with an improved quantum-behaved "
        "particle swarm (IQPSO) in JAX.",
        epilog="Bad input exits with status 2 and a message naming the file, row and column.",
    )
    parser.add_argument("--version", action="version", version=f"jaxqpso {__version__}")
    parser.add_argument(
        "--traceback", action="store_true", help="show the full traceback of errors"
    )
    parser.add_argument(
        "--no-cache", action="store_true",
        help="do not keep compiled planners between runs (default: kept in "
        "$XDG_CACHE_HOME/jaxqpso/jax or ~/.cache/jaxqpso/jax)",
    )  # fmt: skip
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for command in (plan, path, demo, bench):
        command.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `jaxqpso` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "extra", None) and args.extra[:1] == ["--"]:
        args.extra = args.extra[1:]
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("jaxqpso: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (UserError, ValueError) as err:
        # ValueError covers InvalidInputError and InputFileError (file, row, column) and the
        # planner's own argument checks (for example a degree below 3).
        if args.traceback:
            raise
        print(f"jaxqpso {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
