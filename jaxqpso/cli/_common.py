"""What the commands share: exit codes, the record fields, `UserError`, the progress bar,
argument types, the planner's options and the compilation cache."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

EXIT_OK = 0
EXIT_INFEASIBLE = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

# Per record: the certified peaks, feasibility, and each limit's relative excess (0 where it
# holds; at least one is > 0 exactly where `feasible` is false), after the problem's fields.
PLAN_FIELDS = (
    "coeffs", "peak_velocity", "peak_acceleration", "peak_jerk", "feasible", "max_violation",
    "velocity_violation", "acceleration_violation", "jerk_violation",
)  # fmt: skip


class UserError(Exception):
    """A problem with the command line or its files: printed without a traceback, exit 2."""


# ---------------------------------------------------------------------------------------------
# Progress


class Progress:
    """A small progress bar on stderr: redrawn in place on a terminal, a line every few seconds
    otherwise (logs), and nothing at all when disabled."""

    def __init__(self, total: int, label: str, *, enabled: bool = True, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0
        self.start = time.perf_counter()
        self.last = -1e9

    def _line(self) -> str:
        frac = min(self.done / self.total, 1.0)
        elapsed = time.perf_counter() - self.start
        bar = "#" * int(round(24 * frac))
        eta = ""
        if 0 < frac < 1:
            eta = f", {elapsed * (1 - frac) / frac:.0f} s left"
        return (
            f"{self.label} |{bar:<24}| {self.done}/{self.total} "
            f"({100 * frac:.0f}%) {elapsed:.1f} s{eta}"
        )

    def update(self, n: int) -> None:
        self.done += int(n)
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self._line())
            self.stream.flush()
        elif now - self.last >= 5.0 or self.done >= self.total:
            self.stream.write(self._line() + "\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------------------------
# Argument types


def number_type(convert, ok, wanted: str):
    """An argparse type: `convert` the text, then require `ok(value)`; errors say `wanted`."""

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text}")
        return value

    return parse


positive_int = number_type(int, lambda v: v >= 1, "a positive integer")
non_negative_int = number_type(int, lambda v: v >= 0, "an integer >= 0")
positive_float = number_type(float, lambda v: 0 < v < float("inf"), "a positive finite number")


def row_numbers(text: str) -> list[int]:
    """Rows numbered from 1 (the first record after the header), as in error messages."""
    try:
        rows = [int(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated row numbers such as 1,4,6, got {text!r}"
        ) from None
    if not rows or min(rows) < 1:
        raise argparse.ArgumentTypeError(
            f"expected row numbers >= 1 (rows are numbered from 1), got {text!r}"
        )
    return rows


def limit_values(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or one number per joint (comma-separated), got {text!r}"
        ) from None
    return values


def output_path(path: str, kinds: Sequence[str], what: str) -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in kinds:
        raise UserError(
            f"{path}: unknown file type {ext or '(no extension)'!r} for {what}; expected "
            + " or ".join(kinds)
        )
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise UserError(f"{path}: the folder {folder} does not exist")
    return path


def planner_options(args) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for name in ("degree", "num_particles", "num_iters", "objective", "method"):
        value = getattr(args, name, None)
        if value is not None:
            options[name] = value
    return options


def add_planner_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("planner")
    group.add_argument("--seed", type=non_negative_int, default=0, help="PRNG seed (default 0)")
    group.add_argument(
        "--degree", type=positive_int, help="Bernstein degree n >= 3 of the acceleration"
    )
    group.add_argument("--num-particles", type=positive_int, help="swarm size per segment")
    group.add_argument("--num-iters", type=positive_int, help="swarm iterations")
    group.add_argument(
        "--objective",
        choices=("peak_acceleration", "peak_jerk", "acceleration_squared", "jerk_squared"),
        help="objective to minimise (default peak_acceleration, the paper's Eq. 36)",
    )
    group.add_argument("--method", choices=("iqpso", "qpso", "pso"), help="swarm method")
    group.add_argument("--float64", action="store_true", help="plan in float64 (default float32)")


def add_units_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--units", metavar="UNIT",
        help="the positions' unit for the figures, e.g. rad, deg or mm (velocity, acceleration "
        "and jerk follow it per second; times are seconds)",
    )  # fmt: skip


def cache_folder() -> str:
    """Where the CLI keeps JAX's persistent compilation cache (XDG base directory rules):
    `$XDG_CACHE_HOME/jaxqpso/jax`, else `~/.cache/jaxqpso/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxqpso", "jax")


def exported_folder() -> str:
    """Where the CLI keeps traced planners (`jax.export`): beside `cache_folder()`."""
    return os.path.join(os.path.dirname(cache_folder()), "exported")


def refuse_swarm_options(args, what: str) -> None:
    """A mode that plans with the exact solver alone says so when swarm options are given."""
    given = [f"--{n.replace('_', '-')}" for n in ("num_particles", "num_iters", "method")
             if getattr(args, n, None) is not None]  # fmt: skip
    if given:
        raise UserError(f"{what} with the exact solver: {', '.join(given)} do not apply")


def setup_jax(args) -> None:
    import jax

    if getattr(args, "float64", False):
        jax.config.update("jax_enable_x64", True)
    # Compiled and traced planners are kept between runs (a second run skips both), unless
    # --no-cache or the user's own JAX_COMPILATION_CACHE_DIR says otherwise.
    if not getattr(args, "no_cache", False) and not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        folder = cache_folder()
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            return  # an unwritable home: plan without the cache
        jax.config.update("jax_compilation_cache_dir", folder)
        # Every programme, the small ones (padding, slicing) too: reading one back is faster
        # than compiling it.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        # Traced planners are kept too (jax.export), so a second run skips tracing as well.
        from jaxqpso import _aot

        _aot.use_folder(exported_folder())


