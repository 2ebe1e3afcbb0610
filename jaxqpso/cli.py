"""The `jaxqpso` command line: plan segment files, plan paths, run the demo and the benchmarks.

Errors in the input (a missing column, a value that is not a number, NaN, a limit that is not
positive, times that do not increase, an unknown file type) are reported in one line naming the
file, row and column, without a traceback, and exit with status 2. Infeasible segments are not
errors: they are written with `feasible=false` (use `--fail-infeasible` to exit with 1).

Run `jaxqpso COMMAND --help` for the options of each command.
"""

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


def _number_type(convert, ok, wanted: str):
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


_positive_int = _number_type(int, lambda v: v >= 1, "a positive integer")
_non_negative_int = _number_type(int, lambda v: v >= 0, "an integer >= 0")
_positive_float = _number_type(float, lambda v: 0 < v < float("inf"), "a positive finite number")


def _rows(text: str) -> list[int]:
    try:
        rows = [int(r) for r in text.split(",") if r.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated row indices such as 0,3,5, got {text!r}"
        ) from None
    if not rows or min(rows) < 0:
        raise argparse.ArgumentTypeError(f"expected row indices >= 0, got {text!r}")
    return rows


def _limits(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or one number per joint (comma-separated), got {text!r}"
        ) from None
    return values


def _output_path(path: str, kinds: Sequence[str], what: str) -> str:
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


def _planner_options(args) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for name in ("degree", "num_particles", "num_iters", "objective", "method"):
        value = getattr(args, name, None)
        if value is not None:
            options[name] = value
    return options


def _add_planner_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("planner")
    group.add_argument("--seed", type=_non_negative_int, default=0, help="PRNG seed (default 0)")
    group.add_argument(
        "--degree", type=_positive_int, help="Bernstein degree n >= 3 of the acceleration"
    )
    group.add_argument("--num-particles", type=_positive_int, help="swarm size per segment")
    group.add_argument("--num-iters", type=_positive_int, help="swarm iterations")
    group.add_argument(
        "--objective",
        choices=("peak_acceleration", "peak_jerk", "acceleration_squared", "jerk_squared"),
        help="objective to minimise (default peak_acceleration, the paper's Eq. 36)",
    )
    group.add_argument("--method", choices=("iqpso", "qpso", "pso"), help="swarm method")
    group.add_argument("--float64", action="store_true", help="plan in float64 (default float32)")


def cache_folder() -> str:
    """Where the CLI keeps JAX's persistent compilation cache (XDG base directory rules):
    `$XDG_CACHE_HOME/jaxqpso/jax`, else `~/.cache/jaxqpso/jax`."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxqpso", "jax")


def _refuse_swarm_options(args, what: str) -> None:
    """A mode that plans with the exact solver alone says so when swarm options are given."""
    given = [f"--{n.replace('_', '-')}" for n in ("num_particles", "num_iters", "method")
             if getattr(args, n, None) is not None]  # fmt: skip
    if given:
        raise UserError(f"{what} with the exact solver: {', '.join(given)} do not apply")


def _setup_jax(args) -> None:
    import jax

    if getattr(args, "float64", False):
        jax.config.update("jax_enable_x64", True)
    # Compiled planners are kept between runs (a second run skips the compile), unless
    # --no-cache or the user's own JAX_COMPILATION_CACHE_DIR says otherwise.
    if not getattr(args, "no_cache", False) and not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        folder = cache_folder()
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            return  # an unwritable home: plan without the cache
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# ---------------------------------------------------------------------------------------------
# plan


def _translate(path: str, offset: int, err) -> Exception:
    """An error of check_segment_problem on a chunk as an error on the file's row."""
    from jaxqpso._io import InputFileError

    i = err.index[0] if err.index else None
    return InputFileError(
        path, err.reason, row=None if i is None else offset + i + 1, column=err.field
    )


def cmd_plan(args) -> int:
    _output_path(args.output, (".json", ".csv"), "plans")
    if args.plot is not None:
        _output_path(args.plot, (".png", ".pdf", ".svg"), "the figure")
    _setup_jax(args)
    import jax
    import numpy as np

    import jaxqpso
    from jaxqpso._io import PlanWriter, iter_segment_chunks
    from jaxqpso._problem import FIELDS, SegmentProblem
    from jaxqpso._validate import InvalidInputError, check_segment_problem

    # Pass 1: read and validate the whole file before planning anything, so that a bad row
    # near the end is reported at once rather than after the rows before it are planned.
    total = 0
    wanted = set(args.rows or [])
    kept: dict[int, Any] = {}
    need_duration = not args.min_duration
    if args.suggest_duration and args.min_duration:
        raise UserError("--suggest-duration and --min-duration do not go together")
    if args.min_duration:
        _refuse_swarm_options(args, "--min-duration searches")
        if args.objective not in (None, "peak_acceleration", "peak_jerk"):
            raise UserError("--min-duration needs --objective peak_acceleration or peak_jerk")
    for chunk in iter_segment_chunks(args.segments, args.chunk_size, need_duration=need_duration):
        try:
            # Also in the planner's dtype: a float64 value can overflow float32.
            check_segment_problem(chunk.problem)
        except InvalidInputError as err:
            raise _translate(args.segments, chunk.offset, err) from None
        n = len(chunk.ids)
        for r in wanted & set(range(chunk.offset, chunk.offset + n)):
            kept[r] = SegmentProblem(*(f[r - chunk.offset] for f in chunk.problem))
        total += n
    if wanted and max(wanted) >= total:
        raise UserError(f"--rows {max(wanted)} is out of range: {args.segments} has {total} rows")

    key = jax.random.key(args.seed)
    options = _planner_options(args)
    size = min(args.chunk_size, total)
    progress = Progress(total, "planning", enabled=not args.quiet)
    num_feasible = 0
    worst = 0.0
    coeffs_kept: dict[int, np.ndarray] = {}
    durations_kept: dict[int, float] = {}
    start = time.perf_counter()
    with PlanWriter(args.output) as writer:
        for chunk in iter_segment_chunks(
            args.segments, args.chunk_size, need_duration=need_duration
        ):
            n = len(chunk.ids)
            problem = chunk.problem
            if n < size:
                # Pad the last chunk to the common size so that it reuses the compiled planner;
                # each segment's key depends on its own index only, so padding changes nothing.
                problem = SegmentProblem(*(np.concatenate([f, np.repeat(f[-1:], size - n)])
                                           for f in problem))  # fmt: skip
            try:
                if args.min_duration:
                    found = jaxqpso.minimum_duration(problem, key=key, **options)
                    plan = found.plan
                else:
                    plan = jaxqpso.plan_segments(
                        problem, key=key, index_offset=chunk.offset, **options
                    )
            except InvalidInputError as err:
                raise _translate(args.segments, chunk.offset, err) from None
            # The problem itself, so that a record can be checked without the input file.
            fields = {f: np.asarray(x)[:n] for f, x in zip(FIELDS, problem, strict=True)}
            if args.min_duration:
                # The shortest certified duration; inf (written as inf or null) where none up
                # to the search's bound was found.
                fields["duration"] = np.asarray(found.duration)[:n]
                for r in wanted & set(range(chunk.offset, chunk.offset + n)):
                    durations_kept[r] = float(found.duration[r - chunk.offset])
            fields.update({name: np.asarray(getattr(plan, name))[:n] for name in PLAN_FIELDS})
            if args.suggest_duration:
                fields["suggested_duration"] = _suggested_durations(problem, fields, n, key, args)
            writer.write(chunk.ids, fields)
            num_feasible += int(fields["feasible"].sum())
            worst = max(worst, float(np.max(fields["max_violation"])))
            for r in wanted & set(range(chunk.offset, chunk.offset + n)):
                coeffs_kept[r] = fields["coeffs"][r - chunk.offset]
            progress.update(n)
    progress.close()
    elapsed = time.perf_counter() - start
    dtype = "float64" if args.float64 else "float32"
    what = "searched the shortest durations of" if args.min_duration else "planned"
    print(
        f"{what} {total} segments in {elapsed:.1f} s ({dtype}, including compilation): "
        f"{num_feasible} feasible, {total - num_feasible} infeasible"
        + (f" (largest relative violation {worst:.3g})" if num_feasible < total else "")
        + f"; wrote {args.output}"
    )
    if args.plot is not None:
        rows = args.rows or list(range(min(total, 4)))
        if not kept:
            for chunk in iter_segment_chunks(
                args.segments, args.chunk_size, need_duration=need_duration
            ):
                n = len(chunk.ids)
                for r in set(rows) & set(range(chunk.offset, chunk.offset + n)):
                    kept[r] = SegmentProblem(*(f[r - chunk.offset] for f in chunk.problem))
                if all(r in kept for r in rows):
                    break
            _, fields = _read_back(args.output)
            coeffs_kept = {r: fields["coeffs"][r] for r in rows}
            if args.min_duration:
                durations_kept = {r: float(fields["duration"][r]) for r in rows}
        if args.min_duration:
            # Drawn at the durations found; a row with none found has nothing to draw.
            rows = [r for r in rows if np.isfinite(durations_kept[r])]
            kept = {r: kept[r]._replace(duration=durations_kept[r]) for r in rows}
        _plot_segments(
            args.plot,
            [(f"row {r}", kept[r], [("jaxqpso", coeffs_kept[r])]) for r in rows],
        )
    if args.fail_infeasible and num_feasible < total:
        return EXIT_INFEASIBLE
    return EXIT_OK


def _suggested_durations(problem, fields, n: int, key, args):
    """Each infeasible row's shortest certified duration (`minimum_duration`, the exact solver
    at the run's degree); NaN where the row is feasible, inf where no duration was found."""
    import numpy as np

    import jaxqpso
    from jaxqpso._problem import SegmentProblem

    out = np.full(n, np.nan)
    rows = np.flatnonzero(~fields["feasible"])
    if rows.size:
        sub = SegmentProblem(*(np.asarray(f)[rows] for f in problem))
        degree = {} if args.degree is None else {"degree": args.degree}
        # One tile size for every chunk, so a row's suggestion does not depend on its neighbours.
        found = jaxqpso.minimum_duration(
            sub, key=key, tile=jaxqpso.default_tile(args.chunk_size), **degree
        )
        out[rows] = found.duration
    return out


def _read_back(path: str):
    from jaxqpso._io import read_plans

    return read_plans(path)


def _matplotlib():
    """pyplot with a file backend, or None (with a note on stderr) when not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(
            "jaxqpso: matplotlib is not installed, so no figures are drawn "
            "(install it with: pip install 'jaxqpso[plot]')",
            file=sys.stderr,
        )
        return None
    return plt


def _plot_segments(path: str, panels, *, title: str | None = None) -> bool:
    """Position, velocity, acceleration and jerk of planned segments, limits dashed.

    Args:
      path: image file.
      panels: one column per entry (name, problem, [(label, coeffs), ...]); the curves of one
        entry share its problem and limits.
    """
    plt = _matplotlib()
    if plt is None:
        return False
    import numpy as np

    import jaxqpso

    cols = len(panels)
    fig, axes = plt.subplots(4, cols, figsize=(3.6 * cols + 1.0, 8.5), sharex="col", squeeze=False)
    labels = ("position", "velocity", "acceleration", "jerk")
    limits = (None, "vmax", "amax", "jmax")
    for c, (name, problem, curves) in enumerate(panels):
        t = np.linspace(0.0, float(problem.duration), 201)
        for label, coeffs in curves:
            values = jaxqpso.evaluate(problem, np.asarray(coeffs), t)
            for r, y in enumerate(values):
                axes[r, c].plot(t, np.asarray(y), label=label)
        for r, limit in enumerate(limits):
            ax = axes[r, c]
            ax.grid(alpha=0.3)
            if limit is not None:
                lim = float(getattr(problem, limit))
                ax.axhline(lim, color="k", ls="--", lw=0.8)
                ax.axhline(-lim, color="k", ls="--", lw=0.8)
        axes[0, c].set_title(name, fontsize="medium")
        axes[-1, c].set_xlabel("t")
        if len(curves) > 1:
            axes[0, c].legend(loc="best", fontsize="small")
    for r, label in enumerate(labels):
        axes[r, 0].set_ylabel(label)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")
    return True


# ---------------------------------------------------------------------------------------------
# path


def _path_planner():
    """(plan_path, sample_path) of this version of jaxqpso, or a UserError if it has none."""
    import jaxqpso

    plan_path = getattr(jaxqpso, "plan_path", None)
    sample_path = getattr(jaxqpso, "sample_path", None)
    if plan_path is None or sample_path is None:
        raise UserError("this version of jaxqpso has no path planner (jaxqpso.plan_path)")
    return plan_path, sample_path


def _sample_times(t0: float, t1: float, rate: float):
    import numpy as np

    # Multiples of 1/rate from t0, and t1 itself when the span is not a whole number of steps.
    count = int(np.floor((t1 - t0) * rate * (1 + 1e-12))) + 1
    t = t0 + np.arange(count) / rate
    if t1 - t[-1] > 1e-9 * (t1 - t0):
        t = np.append(t, t1)
    return t


def cmd_path(args) -> int:
    _output_path(args.output, (".json", ".csv"), "the path plan")
    if args.samples is not None:
        _output_path(args.samples, (".csv",), "samples")
        if args.rate is None:
            raise UserError("--samples needs --rate HZ")
    missing = [f"--{k}" for k in ("vmax", "amax", "jmax") if getattr(args, k) is None]
    if missing:
        raise UserError(f"the path's limits are needed: {', '.join(missing)}")
    _setup_jax(args)
    import jax
    import numpy as np

    from jaxqpso._io import read_path, write_plans, write_samples
    from jaxqpso._validate import InvalidInputError

    data = read_path(args.path, need_times=False)
    retime = args.retime or data.times is None
    plan_path, sample_path = _path_planner()
    names = data.names
    limits = {}
    for k in ("vmax", "amax", "jmax"):
        value = np.asarray(getattr(args, k))
        limits[k] = value[0] if value.shape == (1,) else value
        if value.shape not in ((1,), (len(names),)):
            raise UserError(
                f"--{k}: expected one value or {len(names)} (one per joint: {', '.join(names)}), "
                f"got {value.shape[0]}"
            )
    start = time.perf_counter()
    if retime:
        _refuse_swarm_options(args, "retiming plans")
        if data.velocities is not None or data.accelerations is not None:
            raise UserError(
                "a retimed path takes its via velocities and accelerations from the new times: "
                "drop the v_/a_ columns or the --retime flag"
            )
    try:
        if retime:
            import jaxqpso

            degree = {k: v for k, v in _planner_options(args).items() if k == "degree"}
            result = jaxqpso.retime_path(
                data.positions, key=jax.random.key(args.seed), **limits, **degree
            )
            plan = result.plan
            data = data._replace(times=np.asarray(plan.times))
        else:
            options = _planner_options(args)
            if args.jerk_continuous:
                _refuse_swarm_options(args, "--jerk-continuous plans")
                options.update(jerk_continuous=True, solver="exact")
            plan = plan_path(
                data.times,
                data.positions,
                velocities=data.velocities,
                accelerations=data.accelerations,
                key=jax.random.key(args.seed),
                **limits,
                **options,
            )
        jax.block_until_ready(plan)
    except InvalidInputError as err:
        if err.field in limits:
            raise UserError(f"--{err.field}: {err.reason}") from None
        from jaxqpso._path import PathError

        if isinstance(err, PathError):
            # In the file's terms: the joint's column and the sample's time, where the value
            # came from, and what to do.
            name = names[err.joint]
            hint = (
                f"raise --{err.limit} for {name} or slow the path near t = {err.time:.6g} "
                "(longer times between samples)"
                if err.source != "given"
                else f"raise --{err.limit} for {name} or change that sample's "
                f"{'v_' if err.quantity == 'velocity' else 'a_'}{name}"
            )
            raise UserError(
                f"{args.path}, column {name}, t = {err.time:.6g}: the {err.quantity} "
                f"{err.source}, |{err.quantity[0]}| = {err.value}, exceeds {err.limit} = "
                f"{err.limit_value}; {hint}"
            ) from None
        raise
    except ValueError as err:
        if retime:
            raise UserError(str(err)) from None
        raise
    elapsed = time.perf_counter() - start
    num_segments, num_joints = np.shape(plan.feasible)
    feasible = np.asarray(plan.feasible)
    k_index, j_index = np.meshgrid(np.arange(num_segments), np.arange(num_joints), indexing="ij")
    ids = [f"{k}:{names[j]}" for k, j in zip(k_index.ravel(), j_index.ravel(), strict=True)]
    fields = {
        "segment": k_index.ravel(),
        "joint": j_index.ravel(),
        "t0": np.repeat(np.asarray(plan.times)[:-1], num_joints),
    }
    for name in plan.problems._fields:
        fields[name] = np.asarray(getattr(plan.problems, name)).ravel()
    # The per-limit peaks and violations of the path's segments: its own certificate.
    import jaxqpso

    cert = jaxqpso.certify(plan.problems, plan.coeffs)
    for name in PLAN_FIELDS:
        value = np.asarray(getattr(plan, name) if name in plan._fields else getattr(cert, name))
        fields[name] = value.reshape(num_segments * num_joints, *value.shape[2:])
    write_plans(args.output, ids, fields)
    if retime:
        print(f"retimed the path: {float(data.times[-1] - data.times[0]):.6g} s from rest to rest")
    print(
        f"planned {num_segments} segments x {num_joints} joints in {elapsed:.1f} s (including "
        f"compilation): {int(feasible.sum())} of {feasible.size} feasible; wrote {args.output}"
    )
    if args.samples is not None:
        t = _sample_times(float(data.times[0]), float(data.times[-1]), args.rate)
        p, v, a, j = (np.asarray(x) for x in sample_path(plan, t))
        write_samples(args.samples, t, names, {"": p, "v_": v, "a_": a, "j_": j})
        print(f"wrote {len(t)} samples at {args.rate:g} Hz to {args.samples}")
    if args.fail_infeasible and not feasible.all():
        return EXIT_INFEASIBLE
    return EXIT_OK


# ---------------------------------------------------------------------------------------------
# demo

# The paper's Table 1 segment (Example 2); the duration is not given, see README.
TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0,
    duration=6.0, vmax=800.0, amax=400.0, jmax=200.0,
)  # fmt: skip


DEMO_PARTS = ("table1", "robot")
DEMO_DURATIONS = (6.0, 5.5, 7.0, 8.0)
ROBOT_SAMPLES = 40
ROBOT_LIMIT_MARGIN = 1.25


def cmd_demo(args) -> int:
    _setup_jax(args)
    os.makedirs(args.out, exist_ok=True)
    if "table1" in args.parts:
        _demo_table1(args)
    if "robot" in args.parts:
        _demo_robot(args)
    return EXIT_OK


def _demo_table1(args) -> None:
    """The paper's Table 1 segment (Example 2) at T = 6 and three other durations."""
    import jax
    import numpy as np

    import jaxqpso
    from jaxqpso._io import write_plans

    durations = np.asarray(DEMO_DURATIONS)
    problem = jaxqpso.SegmentProblem(**{**TABLE1, "duration": durations})
    options = _planner_options(args)
    start = time.perf_counter()
    plan = jaxqpso.plan_segments(problem, key=jax.random.key(args.seed), **options)
    jax.block_until_ready(plan)
    elapsed = time.perf_counter() - start
    flat = problem.broadcast()
    quintic = np.asarray(jaxqpso.quintic_coeffs(flat))
    # The quintic has no free coefficient: check it densely (2001 samples per segment).
    t = np.linspace(0.0, 1.0, 2001)[None, :] * durations[:, None]
    _, v, a, j = (np.abs(np.asarray(x)) for x in jaxqpso.evaluate(flat, quintic, t))
    q_peak = a.max(axis=1)
    limits = [TABLE1["vmax"], TABLE1["amax"], TABLE1["jmax"]]
    q_ratio = np.stack([x.max(1) / lim for x, lim in zip((v, a, j), limits, strict=True)], axis=1)
    print("Table 1 segment (paper, Example 2): p 100 -> -800, v 300 -> -50, a -350 -> 0,")
    print("limits vmax 800, amax 400, jmax 200; T = 6 is the reference (the paper gives none).")
    print(f"planned in {elapsed:.1f} s including compilation")
    print("     T | quintic peak |a|  limits      | jaxqpso peak |a|  feasible  max violation")
    for i, duration in enumerate(durations):
        worst = q_ratio[i].max()
        q_ok = (
            "ok" if worst <= 1.0 else f"{['v', 'a', 'jerk'][q_ratio[i].argmax()]} +{worst - 1:.0%}"
        )
        print(
            f"  {duration:4.1f} | {q_peak[i]:16.1f}  {q_ok:<11} | "
            f"{float(plan.peak_acceleration[i]):16.1f}  {str(bool(plan.feasible[i])):<8}  "
            f"{float(plan.max_violation[i]):.3g}"
        )
    print("  (peak |a| cannot be below |a0| = 350; the time-optimal duration is about 5.24)")
    out = os.path.join(args.out, "table1_plans.json")
    ids = [f"T={d:g}" for d in durations]
    write_plans(out, ids, {k: np.asarray(getattr(plan, k)) for k in PLAN_FIELDS})
    print(f"wrote {out}")
    if not args.no_plots:
        one = jaxqpso.SegmentProblem(*(np.asarray(f)[0] for f in flat))
        _plot_segments(
            os.path.join(args.out, "table1.png"),
            [
                (
                    "Table 1 segment, T = 6",
                    one,
                    [("quintic", quintic[0]), ("jaxqpso", np.asarray(plan.coeffs)[0])],
                )
            ],
        )


def _demo_robot(args) -> None:
    """The parallel-robot example (paper, Example 3) on the 6-UPS Stewart platform."""
    import jax
    import numpy as np

    import jaxqpso

    try:
        plan_path, sample_path = _path_planner()
    except UserError:
        # HOOK: the parallel-robot example needs jaxqpso.plan_path and jaxqpso.sample_path.
        print("parallel-robot example: skipped, this version has no jaxqpso.plan_path")
        return
    robot, motion = jaxqpso.stewart_platform(), jaxqpso.helix_motion()
    duration = float(motion.duration)
    times = np.linspace(0.0, duration, ROBOT_SAMPLES + 1)
    lengths, vel, acc, _ = (np.asarray(x) for x in jaxqpso.helix_limb_motion(robot, motion, times))
    dense = np.linspace(0.0, duration, 1001)
    exact = [np.asarray(x) for x in jaxqpso.helix_limb_motion(robot, motion, dense)]
    # The paper does not give the limb limits: take the exact limb motion's peaks plus a margin.
    limits = {
        k: ROBOT_LIMIT_MARGIN * np.abs(x).max(axis=0)
        for k, x in zip(("vmax", "amax", "jmax"), exact[1:], strict=True)
    }
    start = time.perf_counter()
    plan = plan_path(
        times,
        lengths,
        velocities=vel,
        accelerations=acc,
        key=jax.random.fold_in(jax.random.key(args.seed), 1),
        **limits,
        **_planner_options(args),
    )
    p, v, a, _ = (np.asarray(x) for x in sample_path(plan, dense))
    elapsed = time.perf_counter() - start
    limb_error = np.abs(p - exact[0]).max()
    fk = jaxqpso.stewart_fk(robot, p)
    position_error, angle_error = (
        np.asarray(x) for x in jaxqpso.pose_error(fk.pose, jaxqpso.helix_pose(motion, dense))
    )
    feasible = np.asarray(plan.feasible)
    print(
        "Parallel robot (paper, Example 3, on a 6-UPS Stewart platform: the paper's 4SPRR-SPR "
        "geometry is not published):"
    )
    print(
        f"  helix target, {ROBOT_SAMPLES} segments x 6 limbs planned in {elapsed:.1f} s "
        f"(including compilation), {int(feasible.sum())} of {feasible.size} feasible "
        f"(limits {ROBOT_LIMIT_MARGIN:g} x the exact limb peaks)"
    )
    print(
        f"  max limb-length error {limb_error:.3g} mm, max pose error {position_error.max():.3g}"
        f" mm and {angle_error.max():.3g} rad (forward kinematics of the planned limbs, "
        f"{int(np.asarray(fk.converged).sum())} of {dense.size} converged)"
    )
    if args.no_plots:
        return
    plt = _matplotlib()
    if plt is None:
        return
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    for i in range(6):
        axes[0].plot(dense, p[:, i] - exact[0][:, i], lw=0.9, label=f"limb {i + 1}")
        axes[1].plot(dense, a[:, i], lw=0.9)
        axes[1].plot(dense, exact[2][:, i], "k:", lw=0.6)
    axes[0].set_ylabel("limb error (mm)")
    axes[0].legend(ncol=3, fontsize="small")
    axes[1].set_ylabel("limb acc. (mm/s^2)")
    axes[2].semilogy(dense, np.maximum(position_error, 1e-12), label="position (mm)")
    axes[2].semilogy(dense, np.maximum(angle_error, 1e-15), label="orientation (rad)")
    axes[2].set_ylabel("pose error")
    axes[2].legend(fontsize="small")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = os.path.join(args.out, "robot.png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")


# ---------------------------------------------------------------------------------------------
# bench


def _bench_folder() -> str | None:
    here = os.path.dirname(os.path.abspath(__file__))
    folder = os.path.join(os.path.dirname(here), "bench")
    return folder if os.path.isdir(folder) else None


# What each benchmark measures, roughly how long it takes on a 2-core CPU, and the modules it
# needs beyond the runtime dependencies (the `bench` extra: pip install "jaxqpso[bench]").
BENCHES = {
    "c3_paths": ("what jerk continuity costs: C2 against C3 paths", "2 min", ()),
    "cli_cache": ("the CLI's compilation cache: first and second run of 20 rows", "1 min", ()),
    "core_quality": ("planner core against dense-grid LP optima and the continuous optimum",
                     "30 min (LP cache: 10 min)", ("scipy", "ruckig")),
    "core_speed": ("throughput per solver, ruckig, compile time, memory, latency, gradients",
                   "10 min", ("ruckig",)),
    "example1": ("paper Example 1: PSO, QPSO, IQPSO on Sphere and Rastrigin", "3 min",
                 ("matplotlib",)),
    "example2": ("paper Example 2: the Table 1 segment against exact and peer trajectories",
                 "5 min", ("scipy", "ruckig", "matplotlib")),
    "example3": ("paper Example 3 on a 6-UPS Stewart platform", "5 min", ("matplotlib",)),
    "min_duration": ("shortest durations and synchronisation against ruckig", "8 min",
                     ("scipy", "ruckig")),
    "numpy_iqpso": ("a NumPy IQPSO peer, one segment at a time", "2 min", ()),
    "reference_gaps": ("what the Bernstein model costs per degree (LP optima)", "20 min",
                       ("scipy", "ruckig")),
    "retime": ("retimed paths against TOPP-RA", "3 min", ("toppra",)),
    "verify": ("randomised verification by an independent NumPy checker", "2 min per 100k",
               ("ruckig",)),
}  # fmt: skip


def cmd_bench(args) -> int:
    import importlib.util
    import subprocess

    folder = _bench_folder()
    scripts = sorted(
        f for f in os.listdir(folder) if f.endswith(".py") and not f.startswith("_")
    ) if folder else []  # fmt: skip
    if not scripts:
        # HOOK: the benchmark suite lives in the source tree's bench/ folder.
        raise UserError(
            "no benchmark scripts found: the suite lives in the bench/ folder of a source "
            "checkout of jaxqpso (run `jaxqpso bench` from an editable install)"
        )
    names = {os.path.splitext(s)[0]: s for s in scripts}
    if args.list:
        width = max(len(n) for n in names)
        for n in names:
            what, duration, needs = BENCHES.get(n, ("", "?", ()))
            extra = f"; needs {', '.join(needs)}" if needs else ""
            print(f"{n:<{width}}  {what} (about {duration}{extra})")
        return EXIT_OK
    chosen = list(names)
    if args.only:
        unknown = [n for n in args.only if n not in names]
        if unknown:
            raise UserError(
                f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(names)}"
            )
        chosen = list(args.only)
    # A missing extra is one line, before anything runs.
    for n in chosen:
        needs = BENCHES.get(n, ("", "", ()))[2]
        missing = [m for m in needs if importlib.util.find_spec(m) is None]
        if missing:
            raise UserError(
                f"benchmark {n} needs {', '.join(missing)} (not installed): "
                'pip install "jaxqpso[bench]"'
            )
    env = dict(os.environ)
    if not args.write_committed:
        # Results go to --out (default ./jaxqpso-bench); the committed bench/results are
        # rewritten only with --write-committed.
        out = os.path.abspath(args.out)
        os.makedirs(out, exist_ok=True)
        env["JAXQPSO_BENCH_RESULTS"] = out
    status = EXIT_OK
    for n in chosen:
        print(f"== {n}", flush=True)
        rc = subprocess.call([sys.executable, os.path.join(folder, names[n]), *args.extra], env=env)
        if rc != 0:
            print(f"{n} exited with status {rc}", file=sys.stderr)
            status = rc
    if not args.write_committed:
        print(f"results in {env['JAXQPSO_BENCH_RESULTS']}")
    return status


# ---------------------------------------------------------------------------------------------
# main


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

    plan = sub.add_parser(
        "plan",
        help="plan every segment of a .csv or .json file",
        description="Plan every segment of a file with the columns p0, v0, a0, p1, v1, a1, "
        "duration, vmax, amax, jmax (any order; other columns are ignored, an `id` column is "
        "kept; units free but consistent). Writes per row the Bernstein coefficients of the "
        "acceleration, the peak |a|, feasibility and the largest relative limit violation. "
        "Large files are planned in chunks with the same results as one call.",
    )
    plan.add_argument("segments", help="input file, .csv or .json")
    plan.add_argument("-o", "--output", required=True, help="output file, .json or .csv")
    plan.add_argument(
        "--chunk-size", type=_positive_int, default=65536,
        help="segments per compiled call (default 65536); results do not depend on it",
    )  # fmt: skip
    plan.add_argument("--plot", metavar="FILE.png", help="draw the chosen rows (needs matplotlib)")
    plan.add_argument(
        "--rows", type=_rows, help="0-based rows to draw, e.g. 0,3,5 (default the first four)"
    )
    plan.add_argument(
        "--fail-infeasible", action="store_true",
        help="exit with status 1 if any segment is infeasible",
    )  # fmt: skip
    plan.add_argument(
        "--min-duration", action="store_true",
        help="find each row's shortest certified duration (the duration column is ignored and "
        "may be missing) and write it as `duration` with the plan at it; inf where none",
    )  # fmt: skip
    plan.add_argument(
        "--suggest-duration", action="store_true",
        help="add `suggested_duration`: each infeasible row's shortest certified duration "
        "(empty where the row is feasible, inf where none was found)",
    )  # fmt: skip
    plan.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    _add_planner_arguments(plan)
    plan.set_defaults(func=cmd_plan)

    path = sub.add_parser(
        "path",
        help="plan a sampled multi-joint path from a .csv file",
        description="Plan a sampled multi-joint path: a CSV file with a `t` column and one "
        "column per joint (optional v_<joint> and a_<joint> columns give known velocities and "
        "accelerations at the samples).",
    )
    path.add_argument("path", help="input .csv file")
    path.add_argument(
        "-o", "--output", required=True,
        help="output plan, .json or .csv: one record per segment and joint with its via states, "
        "duration, limits and plan (readable again as a segment file)",
    )  # fmt: skip
    path.add_argument("--vmax", type=_limits, help="velocity limit, one value or one per joint")
    path.add_argument("--amax", type=_limits, help="acceleration limit")
    path.add_argument("--jmax", type=_limits, help="jerk limit")
    path.add_argument("--rate", type=_positive_float, help="sampling rate in Hz for --samples")
    path.add_argument(
        "--jerk-continuous", action="store_true",
        help="make the path C3: one jerk at every via from both sides (exact solver, degree >= 6)",
    )  # fmt: skip
    path.add_argument(
        "--retime", action="store_true",
        help="choose the via times (from rest to rest, as fast as the limits allow) instead of "
        "the t column; a file without a t column is always retimed",
    )  # fmt: skip
    path.add_argument(
        "-s", "--samples", metavar="SAMPLES.csv", help="write the planned path sampled at --rate"
    )
    path.add_argument(
        "--fail-infeasible", action="store_true",
        help="exit with status 1 if any segment is infeasible",
    )  # fmt: skip
    _add_planner_arguments(path)
    path.set_defaults(func=cmd_path)

    demo = sub.add_parser(
        "demo",
        help="plan the paper's Table 1 segment and the parallel-robot example",
        description="Plan the paper's Table 1 segment (p0=100, v0=300, a0=-350, p1=-800, "
        "v1=-50, a1=0, T=6, vmax=800, amax=400, jmax=200) and the parallel-robot example, "
        "print a summary and write figures (with matplotlib).",
    )
    demo.add_argument("--out", default="jaxqpso-demo", help="output folder (default jaxqpso-demo)")
    demo.add_argument("--no-plots", action="store_true", help="do not draw figures")
    demo.add_argument(
        "--parts", nargs="+", choices=DEMO_PARTS, default=list(DEMO_PARTS),
        help="which examples to run (default both)",
    )  # fmt: skip
    _add_planner_arguments(demo)
    demo.set_defaults(func=cmd_demo)

    bench = sub.add_parser(
        "bench",
        help="run the benchmark suite (bench/ of a source checkout)",
        description="Run the scripts of the bench/ folder one after the other; arguments after "
        "-- are passed to every script.",
    )
    bench.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    bench.add_argument(
        "--out", default="jaxqpso-bench",
        help="folder for the results (default ./jaxqpso-bench)",
    )  # fmt: skip
    bench.add_argument(
        "--write-committed", action="store_true",
        help="write into the source tree's bench/results instead (the committed results)",
    )  # fmt: skip
    bench.add_argument("extra", nargs=argparse.REMAINDER, help="arguments for the scripts")
    bench.set_defaults(func=cmd_bench)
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
