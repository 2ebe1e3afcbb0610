"""Where the exact solve's time goes: its parts timed alone, per call and per segment.

The exact solve (`jaxqpso._exchange.solve`) is two grid stages (32 and 128 points per family),
then on chunks of B / 8 segments (64 in a tile of 512) a finish (refinement, active points, 3
Newton steps of the local reduction, the continuous violations of the exchange's point and
Newton's), and for the segments it leaves unresolved exchange rounds of 8 pivots, each round a
loop of 9 trips (8 pivots, each priced by the candidate maxima in continuous time, and one
pricing without a pivot), then a second finish. This bench times each part alone, in float32
at degree 10 on `reference.random_problems(3, B)` after the 32-point grid stage and
refinement, for B = 8, 64 and 512 segments side by side:

* grid stage: the scaled problem to the end of the 32-point grid stage's pivots (one call);
* candidates: the polished candidate maxima of one trip (`_candidates`);
* exchange trip: one pivot, the most violated candidate entering (`_continuous_row`, `_plan`,
  `_apply`);
* finish, and within it the Newton steps (`newton_finish`), one Newton step and its 20 x 20
  solve (`_kernels.solve_small`), and the two continuous violations (`_violations`);
* full solve: `_exchange.solve` on the tile (one call).

Each part but the two whole calls runs `--trips` times in one compiled `fori_loop` on a state
perturbed per trip (so that nothing is hoisted); its figure is that programme's time less the
same programme's with no part in the loop, divided by the trips; each time is the best of 5
calls. These are the costs that decide the exact mode's throughput
(README, "Throughput, compilation and memory"); they are not the planner's results.

Usage: python bench/exact_profile.py [--trips 40] [--plain]
By default the parts compile as the CPU tile programmes do (the kernels' CPU forms and
`_segment._cpu_options`); `--plain` profiles the plain programme of other backends.
Writes bench/results/exact_profile.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
WIDTHS = (8, 64, 512)
PARTS = ("candidates", "exchange trip", "finish", "Newton steps", "Newton step",
         "solve_small", "violations")  # fmt: skip


def _best(fn, repeats: int = 5) -> float:
    import jax

    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def profile(width: int, trips: int, plain: bool = False) -> dict:
    import contextlib

    import jax
    import jax.numpy as jnp

    from jaxqpso import _exact, _segment, reference
    from jaxqpso import _exchange as ex
    from jaxqpso import _kernels as kn
    from jaxqpso._problem import SegmentProblem

    dtype = jnp.float32
    ps = reference.random_problems(3, width)
    problems = SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))
    lay = ex.layout(10, 32)
    settings = ex.ExchangeSettings()
    tol = ex._tolerance(dtype)

    def setup(p):
        prob, _, _ = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-3, _exact.MARGIN)
        offsets = ex.grid_offsets(lay, prob)
        st = ex._initial_state(lay, prob, settings.penalty)
        return prob, offsets, ex._grid_jobs(lay, prob, offsets, st, settings.max_pivots, tol)

    def part(name, prob, offsets, s):
        cost = ex.cost_vector(prob, lay.d, settings.penalty)
        if name == "none":
            return s.x[0]
        if name == "candidates":
            return ex._candidates(lay, prob, offsets, s, settings.polish_steps)[3][0]
        if name == "exchange trip":
            row = ex._continuous_row(lay, prob, offsets, s, settings.polish_steps)
            new, upd = ex._plan(s, row, tol)
            return ex._apply(new, upd).x[0]
        if name == "finish":
            # The best round's own violation, unknown here: inf keeps the refined or Newton x.
            return ex._finish(lay, prob, offsets, s, settings, jnp.full_like(s.x[0], jnp.inf))[1]
        pts = ex.active_points(lay, prob, s, settings)
        if name == "Newton steps":
            return ex.newton_finish(lay, prob, s, settings, pts)[0][0]
        if name == "Newton step":
            return ex._newton_step(lay, prob, s.x, pts, cost)[0][0]
        if name == "solve_small":
            k = s.x.shape[0]
            a = jnp.eye(2 * k, dtype=dtype)[:, :, None] + 1e-3 * s.binv[:1, :1] * s.x[0]
            return kn.solve_small(a, jnp.concatenate([s.x, s.y]))[0]
        if name == "violations":
            four = (s.x, s.fam, s.tau, s.sgn)
            return ex._violations(lay, prob, offsets, s, [four, four], settings.polish_steps)[1]
        raise ValueError(name)

    # As the tile programmes of `width` segments compile on the CPU (the kernels' CPU forms,
    # `_segment._cpu_options`), or (`plain`) as other backends and a caller's jit elsewhere do.
    cpu = not plain and jax.default_backend() == "cpu"
    options = _segment._cpu_options("exact", width) if cpu else None

    def jit(fn):
        def traced(p):
            with kn.backend_forms() if not plain else contextlib.nullcontext():
                return fn(p)

        return jax.jit(traced, compiler_options=options)

    def looped(name):
        @jit
        def run(p):
            with jax.numpy_rank_promotion("allow"):
                prob, offsets, st = setup(p)
                st = ex.refine(lay, prob, st)

                def body(_, acc):
                    s = st._replace(x=st.x * (1 + 1e-7 * acc))
                    return acc + 0 * part(name, prob, offsets, s) + 1e-9

                return jax.lax.fori_loop(0, trips, body, jnp.zeros((width,), dtype))

        return run

    @jit
    def grid(p):
        with jax.numpy_rank_promotion("allow"):
            return setup(p)[2].x

    @jit
    def solve(p):
        with jax.numpy_rank_promotion("allow"):
            prob, _, _ = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-3, _exact.MARGIN)
            return ex.solve(lay, prob, settings).x

    none = looped("none")
    base = _best(lambda: none(problems))
    out = {"width": width, "grid stage": _best(lambda: grid(problems))}
    for name in PARTS:
        fn = looped(name)  # one jitted function per part: built once, compiled once
        out[name] = max((_best(lambda f=fn: f(problems)) - base) / trips, 0.0)
    out["full solve"] = _best(lambda: solve(problems))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trips", type=int, default=40)
    ap.add_argument("--plain", action="store_true",
                    help="the plain programme (no CPU forms or options), as other backends")
    args = ap.parse_args()
    import jax

    rows = [profile(w, args.trips, args.plain) for w in WIDTHS]
    result = dict(
        command=f"python bench/exact_profile.py --trips {args.trips}"
        + (" --plain" if args.plain else ""),
        programme="the plain" if args.plain else "the CPU tile programmes' (forms and options)",
        device=f"{jax.devices()[0]} ({os.cpu_count()} cores, {platform.machine()})",
        jax=jax.__version__, dtype="float32", degree=10, seconds=rows,
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "exact_profile.json").write_text(json.dumps(result, indent=1) + "\n")
    names = ("grid stage", *PARTS, "full solve")
    lines = [
        f"`{result['command']}`: {result['device']}, jax {result['jax']}, float32, degree 10, "
        f"as {result['programme']} programme.",
        "",
        "Time per call in microseconds, and per segment in brackets (`bench/exact_profile.py`).",
        "",
        "| part | " + " | ".join(f"B = {w}" for w in WIDTHS) + " |",
        "|---|" + "---:|" * len(WIDTHS),
    ]
    for name in names:
        cells = [f"{1e6 * r[name]:,.0f} ({1e6 * r[name] / r['width']:.1f})" for r in rows]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    (RESULTS / "exact_profile.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
