"""The exact solve's derivative with its KKT solve as a linear solve, against the solve
differentiated through its elimination loops, interleaved in one process.

The derivative of the exact solve (`jaxqpso._exact`) is the tangent of one Newton step of the
local reduction at the solution; that step solves a KKT system. It now solves it with
`_kernels.solve_small_linear`, whose tangent and transpose are solves with the matrix and its
transpose; before, `solve_small` itself was differentiated, and reverse mode transposed its
elimination loops. This bench traces a second copy of `jax.grad` of the summed certified
peak with respect to p1 (`bench/core_speed.py`'s gradient task: `reference.random_problems(3,
1000)`, float64, `solver="exact"`, inside one `jax.jit` with `cpu_compiler_options()`) with the
earlier form patched in at trace time, compiled apart through a pivot cap that is never
reached (`ExchangeSettings(max_pivots=129)`), and calls the plan and the two gradients in turn.
It reports the best and median of `--calls` calls each, the gradients' ratios to the plan, and
how far the two gradients are apart.

Usage: python bench/gradient_ab.py [--calls 7]
Writes bench/results/gradient_ab.json and .md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from _results import interleaved, record

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=7)
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import (
        ExchangeSettings,
        SegmentProblem,
        cpu_compiler_options,
        plan_segments,
        reference,
    )
    from jaxqpso import _kernels as kn

    ps = reference.random_problems(3, 1000)
    prob = SegmentProblem(*(jnp.asarray(ps[k], jnp.float64) for k in reference.FIELDS))
    options = cpu_compiler_options()
    linear = kn.solve_small_linear

    def peak(p1, settings):
        return plan_segments(prob._replace(p1=p1), key=jax.random.key(0), solver="exact",
                             check=False, exact=settings).peak_acceleration  # fmt: skip

    def gradient(earlier: bool):
        settings = ExchangeSettings(max_pivots=129) if earlier else ExchangeSettings()

        def traced(p1):
            if earlier:
                kn.solve_small_linear = kn.solve_small  # the solve differentiated as it runs
            try:
                return jax.grad(lambda q: peak(q, settings).sum())(p1)
            finally:
                kn.solve_small_linear = linear

        return jax.jit(traced, compiler_options=options)

    fns = {
        "plan": jax.jit(lambda p1: peak(p1, ExchangeSettings()), compiler_options=options),
        "gradient (linear solve)": gradient(False),
        "gradient (loops differentiated)": gradient(True),
    }
    out = {name: np.asarray(jax.block_until_ready(f(prob.p1))) for name, f in fns.items()}
    mine, before = out["gradient (linear solve)"], out["gradient (loops differentiated)"]
    scale = float(np.abs(before).max())
    times = interleaved(args.calls, {k: (lambda f=f: jax.block_until_ready(f(prob.p1)))
                                     for k, f in fns.items()})  # fmt: skip
    plan_best = times["plan"][0]
    res, _ = record(
        "gradient_ab.py", RESULTS, "gradient_ab", dtype="float64", batch=1000,
        seconds={k: {"best": b, "median": m} for k, (b, m) in times.items()},
        gradient_abs_diff_max_over_largest=float(np.abs(mine - before).max()) / scale,
    )
    lines = [
        f"`{res['command']}` on {res['commit'][:7]}: {res['device']} ({res['cpu_count']} cores, "
        f"{res['machine']}), jax {res['jax']}, float64, 1,000 segments, `solver=\"exact\"`, "
        "each call one `jax.jit` compiled with `cpu_compiler_options()`, the calls in turn.",
        "",
        "| call | best ms | median ms | best / the plan's best |",
        "|---|---:|---:|---:|",
    ]
    for k, (b, m) in times.items():
        lines.append(f"| {k} | {1e3 * b:.1f} | {1e3 * m:.1f} | {b / plan_best:.2f} |")
    lines += ["", "The two gradients differ by at most "
              f"{res['gradient_abs_diff_max_over_largest']:.1e} of the largest entry."]
    (RESULTS / "gradient_ab.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
