"""The segments the first Newton finish leaves to the later exchange rounds, and what an
active-set step of the Newton finish would resolve.

The exact solve (`jaxqpso._exchange.solve`) runs the Newton finish on every segment after the
grid stages; the segments it leaves unresolved (`Solution.early` False, about 9 % of random
float32 problems) are gathered, a chunk of B / 8 at a time, for up to `exchange_pivots` = 48
continuous pivots and a second finish. A chunk's rounds run while any of its segments is
unresolved, so in a tile of 512 the later segments run all 6 rounds of 9 trips as one chunk of
64 lanes, whichever of them needs them (`bench/exact_settings.py --against exchange_pivots=16`
times what the rounds after the first two cost; `bench/verdicts.py` with the same option
counts what they buy).

For one tile of 512 (`reference.random_problems(3, 512)`, and `reference.mixed_problems(0,
512)`: half random, half stress problems), in one dtype, this bench counts:

* late: the segments the first finish leaves unresolved, and of those the rest-to-rest ones
  (v0 = v1 = a0 = a1 = 0);
* met by Newton's point: the late segments whose Newton point (from the grid stages' basis)
  meets every row to within 10 x the tolerance (`_exchange._finish`'s test);
* met after one active-set step: the same test after the most violated row at Newton's point
  (the continuous pricing's row) joins its active points in a free slot (one left by two
  basis rows merged at one maximum) with a zero multiplier, and `newton_steps` Newton steps
  run again from Newton's point; the relative difference of that point's objective from the
  full solve's, where it meets the rows;
* the full solve's result for the late segments: how many its second finish resolves.

The active-set step is not part of the planner (a probe written here from the solver's parts):
whether it resolves a segment decides whether it could replace exchange rounds. It is meant for
the late segments; the count of early segments that still meet every row after it is reported
too (where nothing is violated, the added row is made active all the same and moves the plan).

Usage: python bench/late_segments.py [--x64]
Writes bench/results/late_segments_<dtype>.json and .md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from _results import record

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
WIDTH = 512
DEGREE = 10


def _probe(lay, prob, settings):
    """Per segment: Newton's point meets the rows; after one active-set step it does; that
    point's objective (module docstring)."""
    import jax.numpy as jnp

    from jaxqpso import _exchange as ex

    offsets, st = ex.grid_stage(lay, prob, settings)
    prep = ex._finish_prepare(lay, prob, st, settings)

    def priced(x, pts):
        row = ex._continuous_row(lay, prob, offsets,
                                 st._replace(x=x, fam=pts.fam, tau=pts.tau, sgn=pts.sgn),
                                 settings.polish_steps)  # fmt: skip
        return row, ex.meets_rows(lay, x, -row.r)

    pts = prep.pts_n
    row, met_newton = priced(prep.x_n, pts)
    free = pts.kind == 0
    slot = free & (jnp.cumsum(free.astype(jnp.int32), axis=0) == 1)
    interior = (row.fam < 3) & (row.tau > 0) & (row.tau < 1)
    added = ex._Points(
        jnp.where(slot, jnp.where(interior, 1, 2)[None], pts.kind),
        jnp.where(slot, row.fam[None], pts.fam),
        jnp.where(slot, row.tau[None], pts.tau),
        jnp.where(slot, row.sgn[None], pts.sgn),
        jnp.where(slot, 0.0, pts.y),
    )
    x2, finite, obj2, pts2 = ex.newton_finish(lay, prob, st._replace(x=prep.x_n), settings,
                                              added)  # fmt: skip
    _, met_step = priced(x2, pts2)
    return met_newton, met_step & finite & jnp.any(free, axis=0), obj2


def run(name: str, ps, dtype) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import _exact, _segment, reference
    from jaxqpso import _exchange as ex
    from jaxqpso import _kernels as kn
    from jaxqpso._problem import SegmentProblem

    problems = SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))
    lay = ex.layout(DEGREE, 32)
    settings = ex.ExchangeSettings()

    def scaled(p):
        return _exact.scaled_problem(p, DEGREE, "peak_acceleration", 1e-3, _exact.MARGIN)[0]

    def jit(fn):
        # As the CPU tile programmes compile (the kernels' CPU forms, `_segment._cpu_options`).
        def traced(p):
            with kn.backend_forms(), jax.numpy_rank_promotion("allow"):
                return fn(scaled(p))

        return jax.jit(traced, compiler_options=_segment._cpu_options("exact", WIDTH))

    sol = jit(lambda prob: ex.solve(lay, prob, settings))(problems)
    probed = jit(lambda prob: _probe(lay, prob, settings))(problems)
    met_newton, met_step, obj2 = (np.asarray(a) for a in probed)
    cost = ex.cost_vector(scaled(problems), lay.d, settings.penalty)
    obj = (np.asarray(cost, np.float64) * np.asarray(sol.x, np.float64)).sum(axis=0)
    late = ~np.asarray(sol.early)
    still = ~np.asarray(ex.meets_rows(lay, sol.x, sol.violation))
    rest = (np.abs(ps["v0"]) + np.abs(ps["v1"]) + np.abs(ps["a0"]) + np.abs(ps["a1"])) == 0
    rel = (np.asarray(obj2, np.float64) - obj) / np.maximum(np.abs(obj), 1e-30)
    step = late & met_step
    return {
        "set": name,
        "segments": WIDTH,
        "late": int(late.sum()),
        "late_rest_to_rest": int((late & rest).sum()),
        "rest_to_rest": int(rest.sum()),
        "late_met_by_newton": int((late & met_newton).sum()),
        "late_met_after_one_active_set_step": int(step.sum()),
        "late_rest_to_rest_met_after_the_step": int((step & rest).sum()),
        "step_objective_over_solve_median": float(np.median(rel[step])) if step.any() else None,
        "step_objective_over_solve_max": float(rel[step].max()) if step.any() else None,
        "late_meeting_every_row_after_the_rounds": int((late & ~still).sum()),
        "early_met_after_the_step": int((~late & met_step).sum()),
        "early": int((~late).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--x64", action="store_true")
    args = ap.parse_args()
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import reference

    dtype = jnp.float64 if args.x64 else jnp.float32
    rows = [run("random_problems(3, 512)", reference.random_problems(3, WIDTH), dtype),
            run("mixed_problems(0, 512)", reference.mixed_problems(0, WIDTH), dtype)]  # fmt: skip
    dname = "float64" if args.x64 else "float32"
    result, _ = record("late_segments.py", RESULTS, f"late_segments_{dname}", dtype=dname,
                       degree=DEGREE, batch=WIDTH, sets=rows)  # fmt: skip
    device = f"{result['device']} ({result['cpu_count']} cores, {result['machine']})"
    lines = [
        f"`{result['command']}` on {result['commit'][:7]}: {device}, jax {result['jax']}, {dname}, "
        f"degree {DEGREE}, one tile of {WIDTH}.",
        "",
        "| set | late (rest-to-rest) | met by Newton's point | met after one active-set step "
        "(rest-to-rest) | its objective over the solve's, median / max | meeting every row "
        "after the 48 pivots |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        gap = ("-" if r["step_objective_over_solve_median"] is None else
               f"{r['step_objective_over_solve_median']:.1e} / "
               f"{r['step_objective_over_solve_max']:.1e}")  # fmt: skip
        lines.append(
            f"| {r['set']} | {r['late']} ({r['late_rest_to_rest']}) | {r['late_met_by_newton']} "
            f"| {r['late_met_after_one_active_set_step']} "
            f"({r['late_rest_to_rest_met_after_the_step']}) | {gap} "
            f"| {r['late_meeting_every_row_after_the_rounds']} |"
        )
    (RESULTS / f"late_segments_{dname}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
