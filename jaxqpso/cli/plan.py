"""`jaxqpso plan`: every segment of a .csv or .json file, in chunks, with a checkpoint.

The file is read twice: pass 1 validates every row (a bad row near the end is reported before
anything is planned), pass 2 plans chunk by chunk. Memory is bounded by the chunk size, not by
the file (CSV input; a JSON file is parsed whole, the standard library has no streaming parser).

Output goes to `<output>.partial` and is renamed at the end. After every chunk a checkpoint
`<output>.checkpoint` records how many rows and bytes of the partial file are complete, so that
an interrupted run (Ctrl-C, a crash, a killed job) continues with `--resume`: the partial file
is cut back to the last complete chunk and planning goes on from the next one. Rows are planned
with `fold_in(key(seed), row)`, so a resumed file equals one written in one go.
"""

from __future__ import annotations

import os
import time
from typing import Any

from jaxqpso.cli._common import (
    EXIT_INFEASIBLE,
    EXIT_OK,
    PLAN_FIELDS,
    Progress,
    UserError,
    add_planner_arguments,
    add_units_argument,
    output_path,
    planner_options,
    positive_int,
    refuse_swarm_options,
    row_numbers,
    setup_jax,
)


def register(sub) -> None:
    plan = sub.add_parser(
        "plan",
        help="plan every segment of a .csv or .json file",
        description="Plan every segment of a file with the columns p0, v0, a0, p1, v1, a1, "
        "duration, vmax, amax, jmax (any order; other columns are ignored, an `id` column is "
        "kept; units free but consistent). Writes per row the problem, the Bernstein "
        "coefficients of the acceleration, the certified peaks, feasibility and each limit's "
        "relative violation. Large files are planned in chunks with the same results as one "
        "call. Rows are numbered from 1, the first record after the header.",
    )
    plan.add_argument("segments", help="input file, .csv or .json")
    plan.add_argument("-o", "--output", required=True, help="output file, .json or .csv")
    plan.add_argument(
        "--chunk-size", type=positive_int, default=65536,
        help="segments per compiled call (default 65536); results do not depend on it",
    )  # fmt: skip
    plan.add_argument(
        "--plot", metavar="FILE.png", help="draw the chosen rows (.png, .pdf or .svg; matplotlib)"
    )
    plan.add_argument(
        "--rows", type=row_numbers,
        help="rows to draw, numbered from 1 as in error messages, e.g. 1,4,6 (default the first "
        "four)",
    )  # fmt: skip
    add_units_argument(plan)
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
    plan.add_argument(
        "--resume", action="store_true",
        help="continue an interrupted run of the same command from its checkpoint "
        "(<output>.checkpoint beside <output>.partial)",
    )  # fmt: skip
    plan.add_argument(
        "--check", action="store_true",
        help="only read and validate the file (exit 0 if every row is valid), plan nothing",
    )  # fmt: skip
    plan.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_planner_arguments(plan)
    plan.set_defaults(func=run)


def _translate(path: str, offset: int, err) -> Exception:
    """An error of check_segment_problem on a chunk as an error on the file's row."""
    from jaxqpso._io import InputFileError

    i = err.index[0] if err.index else None
    return InputFileError(
        path, err.reason, row=None if i is None else offset + i + 1, column=err.field
    )


def _identity(args) -> dict[str, Any]:
    """What a checkpoint must match to be resumed: the input file as it was, and every option
    that changes the output."""
    stat = os.stat(args.segments)
    options = {k: getattr(args, k) for k in (
        "seed", "chunk_size", "degree", "num_particles", "num_iters", "objective", "method",
        "float64", "min_duration", "suggest_duration",
    )}  # fmt: skip
    return {
        "input": os.path.abspath(args.segments),
        "input_size": stat.st_size,
        "input_mtime_ns": stat.st_mtime_ns,
        "options": options,
    }


def _validate_file(args, need_duration: bool, wanted: set[int]):
    """Pass 1: every row read and checked; returns (row count, {row: problem} for `wanted`)."""
    from jaxqpso._io import iter_segment_chunks
    from jaxqpso._problem import SegmentProblem
    from jaxqpso._validate import InvalidInputError, check_segment_problem

    total = 0
    kept: dict[int, Any] = {}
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
    return total, kept


def run(args) -> int:
    output_path(args.output, (".json", ".csv"), "plans")
    if args.plot is not None:
        output_path(args.plot, (".png", ".pdf", ".svg"), "the figure")
    if args.suggest_duration and args.min_duration:
        raise UserError("--suggest-duration and --min-duration do not go together")
    if args.min_duration:
        refuse_swarm_options(args, "--min-duration searches")
        if args.objective not in (None, "peak_acceleration", "peak_jerk"):
            raise UserError("--min-duration needs --objective peak_acceleration or peak_jerk")
    setup_jax(args)
    import jax
    import numpy as np

    import jaxqpso
    from jaxqpso._io import PlanWriter, iter_segment_chunks
    from jaxqpso._problem import FIELDS, SegmentProblem
    from jaxqpso._validate import InvalidInputError

    need_duration = not args.min_duration
    # Rows are numbered from 1 on the command line; `wanted` holds 0-based indices. The rows to
    # draw (default the first four) are kept from pass 1, so the figure needs no third read.
    wanted = {r - 1 for r in args.rows or []}
    if args.plot is not None and not wanted:
        wanted = set(range(4))
    total, kept = _validate_file(args, need_duration, wanted)
    if args.rows and max(wanted) >= total:
        raise UserError(
            f"--rows {max(wanted) + 1} is out of range: {args.segments} has rows 1 to {total}"
        )
    if args.check:
        print(f"{args.segments}: {total} valid rows")
        return EXIT_OK

    identity = _identity(args)
    if args.resume:
        try:
            writer, state = PlanWriter.resume(args.output, identity)
        except ValueError as err:
            raise UserError(f"--resume: {err}") from None
    else:
        writer, state = PlanWriter(args.output, checkpoint=identity), {}
    done = int(state.get("rows", 0))
    num_feasible = int(state.get("feasible", 0))
    worst = float(state.get("worst", 0.0))
    key = jax.random.key(args.seed)
    options = planner_options(args)
    size = min(args.chunk_size, total)
    progress = Progress(total, "planning", enabled=not args.quiet)
    progress.update(done)
    planned: dict[int, dict[str, Any]] = {}
    start = time.perf_counter()
    with writer:
        try:
            for chunk in iter_segment_chunks(
                args.segments, args.chunk_size, need_duration=need_duration
            ):
                if chunk.offset < done:
                    continue  # written before the interruption
                n = len(chunk.ids)
                problem = chunk.problem
                if n < size:
                    # Pad the last chunk to the common size so that it reuses the compiled
                    # planner; each segment's key depends on its own index only.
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
                    # The shortest certified duration; inf (written as inf or null) where none
                    # up to the search's bound was found.
                    fields["duration"] = np.asarray(found.duration)[:n]
                fields.update({k: np.asarray(getattr(plan, k))[:n] for k in PLAN_FIELDS})
                if args.suggest_duration:
                    fields["suggested_duration"] = _suggested_durations(
                        problem, fields, n, key, args
                    )
                num_feasible += int(fields["feasible"].sum())
                worst = max(worst, float(np.max(fields["max_violation"])))
                writer.write(chunk.ids, fields, state={"feasible": num_feasible, "worst": worst})
                for r in wanted & set(range(chunk.offset, chunk.offset + n)):
                    planned[r] = {"id": chunk.ids[r - chunk.offset],
                                  **{k: v[r - chunk.offset] for k, v in fields.items()}}
                progress.update(n)
        except KeyboardInterrupt:
            progress.close()
            print(
                f"jaxqpso plan: interrupted after {writer.count} of {total} rows; the rows "
                f"planned so far are kept in {writer.partial}: run the same command with "
                "--resume to continue"
            )
            raise
    progress.close()
    elapsed = time.perf_counter() - start
    dtype = "float64" if args.float64 else "float32"
    what = "searched the shortest durations of" if args.min_duration else "planned"
    resumed = f" (resumed after row {done})" if done else ""
    print(
        f"{what} {total} segments{resumed} in {elapsed:.1f} s ({dtype}, including compilation): "
        f"{num_feasible} feasible, {total - num_feasible} infeasible"
        + (f" (largest relative violation {worst:.3g})" if num_feasible < total else "")
        + f"; wrote {args.output}"
    )
    if args.plot is not None:
        _plot_rows(args, kept, planned)
    if args.fail_infeasible and num_feasible < total:
        return EXIT_INFEASIBLE
    return EXIT_OK


def _plot_rows(args, kept: dict, planned: dict) -> None:
    """The rows kept from pass 1 (`--rows`, default the first four) as planned, titled by id
    and row number, infeasible rows marked."""
    import numpy as np

    from jaxqpso._io import read_plans
    from jaxqpso.cli._plot import VIOLATIONS, Panel, plot_segments

    rows = sorted(kept)
    if any(r not in planned for r in rows):
        # Rows planned before a resume: read back from the output.
        ids, fields = read_plans(args.output)
        planned.update({r: {"id": ids[r], **{k: v[r] for k, v in fields.items()}}
                        for r in rows if r not in planned})  # fmt: skip
    panels = []
    for r in rows:
        record = planned[r]
        problem = kept[r]
        if args.min_duration:
            # Drawn at the duration found; a row with none found has nothing to draw.
            if not np.isfinite(record["duration"]):
                continue
            problem = problem._replace(duration=float(record["duration"]))
        name = record.get("id")
        title = f"row {r + 1}" if name is None or isinstance(name, int) else f"{name} (row {r + 1})"
        violations = {k: float(record[k]) for k in VIOLATIONS[1:]}
        panels.append(Panel(title, problem, [("jaxqpso", record["coeffs"])], violations))
    if panels:
        plot_segments(args.plot, panels, units=args.units)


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

