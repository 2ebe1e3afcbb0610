"""Randomised verification of the segment planner, checked independently in NumPy.

Every plan of `jaxqpso.plan_segments` (default settings) is checked by the float64 NumPy
evaluator `jaxqpso.reference.check_plans`, written from the model's definition (paper,
Eq. 42-44), not from `jaxqpso._bernstein` (the tests use the same one):

- the continuous maxima of |v|, |a| and |jerk| over [0, T]: the largest of 257 equally spaced
  samples, then a golden-section search in the two grid cells around it (the largest value seen
  is kept, so the result is a lower bound on the true maximum and at least the sampled one);
- the relative violation max(max|v| / vmax, max|a| / amax, max|jerk| / jmax) - 1;
- the boundary error max(|p(T) - p1|, |v(T) - v1| T, |a(0) - a0| T^2, |a(T) - a1| T^2) / scale,
  scale = max(|p0|, |p1|, |v0| T, |v1| T, amax T^2), as in `jaxqpso.reference.dense_check`.

The guarantee under test (README, "Guarantees"): a plan with feasible=True meets every limit for
every t in [0, T] up to `VIOLATION_TOL` (relative to the limit), its boundary conditions hold to
`BOUNDARY_TOL`, and no output of a valid problem is NaN or infinite. Also checked: the reported
max_violation bounds the measured one from above (it is the hull bound), and the reported
peak_acceleration agrees with the measured max |a|.

Problems: half from `jaxqpso.reference.random_problems` (each has a feasible jerk-limited
trajectory, duration 1.0-3.0 x ruckig's time-optimal one), half from
`jaxqpso.reference.stress_problems` (boundary states up to and on the limits, zero-length
moves, durations from far too short to long, scales 1e-3..1e3), so both feasible and
infeasible claims are exercised.

Usage: python bench/verify.py [--count 10000000] [--chunk 100000] [--seed 0] [--x64] [--tile N]
Writes bench/results/verify_<dtype>.json with counts, the largest measured violation among
claimed-feasible plans, the largest boundary error, the failures (at most 20 reproducers) and
the run's timing (planning and checking separately).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

# The checker and the problem sets are `jaxqpso.reference`'s (one NumPy oracle for the tests and
# the benches); this script plans, checks in chunks and writes the result.
from jaxqpso.reference import (
    BOUNDARY_TOL,
    FIELDS,
    VIOLATION_TOL,
    mixed_problems,
    verdict,
)
from jaxqpso.reference import merge_verdicts as merge
from jaxqpso.reference import verdict_passed as passed

# --------------------------------------------------------------------------------------------
# Planning and the verdict
# --------------------------------------------------------------------------------------------


def _results() -> Path:
    """bench/results, or JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`)."""
    return Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def plan_chunk(fields: dict[str, np.ndarray], key, index_offset: int, dtype, tile=None):
    """Plan one chunk at the default settings (`tile`: None, the default tile of the chunk);
    returns the plan as NumPy arrays."""
    import jax
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments

    problems = SegmentProblem(*(jnp.asarray(fields[k], dtype) for k in FIELDS))
    plan = plan_segments(problems, key=key, index_offset=index_offset, tile=tile)
    return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(plan))


def write(total, args, dtype_name, compile_s, plan_s, check_s, gen_s, start, complete):
    """Write the result so far (after every chunk, so that a stopped run leaves its count)."""
    import jax

    import jaxqpso

    total.update(
        passed=passed(total),
        complete=complete,
        requested_count=args.count,
        dtype=dtype_name,
        seed=args.seed,
        chunk=args.chunk,
        settings="plan_segments defaults" + (f", tile={args.tile}" if args.tile else ""),
        tile=args.tile,
        violation_tolerance=VIOLATION_TOL[dtype_name],
        boundary_tolerance=BOUNDARY_TOL[dtype_name],
        seconds_first_chunk_with_compile=compile_s,
        seconds_planning_other_chunks=plan_s,
        seconds_checking=check_s,
        seconds_generating=gen_s,
        seconds_total=time.perf_counter() - start,
        device=str(jax.devices()[0]),
        jax_version=jax.__version__,
        jaxqpso_version=jaxqpso.__version__,
        numpy_version=np.__version__,
        python=platform.python_version(),
    )
    default = _results() / f"verify_{dtype_name}.json"
    out = Path(args.out) if args.out else default
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(total, indent=1) + "\n")
    tmp.replace(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=1_000_000)
    parser.add_argument("--chunk", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--x64", action="store_true", help="plan in float64")
    parser.add_argument("--out", default=None, help="result file (default bench/results/...)")
    parser.add_argument(
        "--tile",
        type=int,
        default=None,
        help="segments per tile (default: the chunk's default tile; 1 is the programme of a "
        "single-segment call, run once per segment)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue a stopped run from its result file (same seed, chunk and dtype)",
    )
    args = parser.parse_args(argv)

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)

    dtype_name = "float64" if args.x64 else "float32"
    key = jax.random.key(args.seed)
    total, plan_s, check_s, gen_s = None, 0.0, 0.0, 0.0
    compile_s = None
    start = time.perf_counter()
    first = 0
    default = _results() / f"verify_{dtype_name}.json"
    if args.resume and (Path(args.out) if args.out else default).exists():
        total = json.loads((Path(args.out) if args.out else default).read_text())
        same = (total["seed"], total["chunk"], total["dtype"], total.get("tile")) == (
            args.seed,
            args.chunk,
            dtype_name,
            args.tile,
        )
        if not same or total["count"] % args.chunk:
            raise SystemExit(
                "--resume: the result file is of another run (seed, chunk, dtype or tile)"
            )
        first = total["count"]
        # A resumed run compiles again: that time counts as planning of its first chunk.
        plan_s = total["seconds_planning_other_chunks"]
        check_s, gen_s = total["seconds_checking"], total["seconds_generating"]
        compile_s = total["seconds_first_chunk_with_compile"]
        start -= total["seconds_total"]
    for c, offset in enumerate(range(0, args.count, args.chunk)):
        if offset < first:
            continue
        size = min(args.chunk, args.count - offset)
        t0 = time.perf_counter()
        # Each chunk has its own problem seed; the plan key is shared, with index_offset.
        fields = mixed_problems(args.seed * 1_000_003 + c, args.chunk)
        t1 = time.perf_counter()
        plan = plan_chunk(fields, key, offset, dtype_name, args.tile)  # one compiled shape
        t2 = time.perf_counter()
        fields = {k: v[:size] for k, v in fields.items()}
        plan = type(plan)(*(x[:size] for x in plan))
        v = verdict(fields, plan, dtype_name, offset)
        t3 = time.perf_counter()
        gen_s += t1 - t0
        check_s += t3 - t2
        if compile_s is None:
            compile_s = t2 - t1  # first chunk: compilation plus one chunk
        else:
            plan_s += t2 - t1
        total = merge(total, v)
        print(
            f"{offset + size:>10d} planned  feasible {total['feasible']:>9d}  "
            f"bad {total['feasible_violating']} nan {total['non_finite']} "
            f"bc {total['boundary_failures']}  max viol {total['max_violation_feasible']:.2e}  "
            f"max bc {total['max_boundary_error']:.2e}  plan {t2 - t1:.1f}s check {t3 - t2:.1f}s",
            flush=True,
        )
        write(total, args, dtype_name, compile_s, plan_s, check_s, gen_s, start,
              complete=offset + size >= args.count)  # fmt: skip
    print(json.dumps({k: v for k, v in total.items() if k != "failures"}, indent=1))
    return 0 if total["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
