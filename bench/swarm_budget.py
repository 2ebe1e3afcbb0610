"""What the swarm's budget costs beside the exact solver (solver="swarm+exact").

The exact plan does not start from the swarm's (a dual method starts from a dual-feasible
basis), so in the default pipeline the swarm is a second candidate, and its budget (particles
x iterations) is pure cost unless its plan is chosen. This bench plans one batch of random
problems (float32, `reference.random_problems(1, batch)`, the core_speed problems) at several
budgets and with the exact solver alone, all compiled in one process first; then it times
every configuration once per round, in turn, for `--rounds` rounds, so that this machine's
slow and fast spells fall on all of them alike. It reports the median and the best round.

It also counts, on 10,240 mixed problems (`reference.mixed_problems(5, 10240)`: half random,
half stress problems, the verification's mix), how often Deb's rules keep the swarm's plan
rather than the exact one, in tiles of 512 as the default plans them: where the exact plan's
certificate fails and the swarm's passes (a rescue), where both pass and the swarm's certified
peak is lower, and where both fail and the swarm's violation is lower.

Usage: python bench/swarm_budget.py [--batch 10000] [--rounds 5]
       [--budgets 16x8,8x8,8x4,8x1,4x8,2x1]  (16 x 8 was the default before 8 x 1)
Writes bench/results/swarm_budget.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _choices(num_particles: int, num_iters: int) -> dict[str, int]:
    """How often swarm+exact keeps the swarm's plan, by Deb's case (module docstring)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, _certificate, reference
    from jaxqpso import _segment as sg
    from jaxqpso._exact import MARGIN
    from jaxqpso._swarm_common import deb_better

    # The candidates of `_segment._plan_tile` (`_segment._candidates`), each certified alone.
    @jax.jit
    def tile(prob, key, offset):
        cands = sg._candidates(
            prob, key, offset, None, degree=sg.DEFAULT_DEGREE, objective="peak_acceleration",
            solver="swarm+exact", num_particles=num_particles, num_iters=num_iters,
            subdivisions=4, method="iqpso", tie_break=1e-5, margin=MARGIN,
            exact=sg.DEFAULT_EXACT, options=(),
        )  # fmt: skip
        swarm, exact = cands.plans
        cs, ce = _certificate.certify(cands.safe, swarm), _certificate.certify(cands.safe, exact)
        take = deb_better(
            cs.peak_acceleration, cs.max_violation, ce.peak_acceleration, ce.max_violation
        )
        return take & cands.valid, cs.max_violation > 0, ce.max_violation > 0

    ps = reference.mixed_problems(5, 10240)
    parts = []
    for start in range(0, 10240, 512):
        prob = SegmentProblem(
            *(jnp.asarray(ps[k][start : start + 512], jnp.float32) for k in reference.FIELDS)
        )
        parts.append([np.asarray(x) for x in tile(prob, jax.random.key(0), jnp.uint32(start))])
    take, swarm_bad, exact_bad = (np.concatenate(z) for z in zip(*parts, strict=True))
    return {
        "kept": int(take.sum()),
        "rescues": int((take & exact_bad & ~swarm_bad).sum()),
        "lower_peak": int((take & ~exact_bad & ~swarm_bad).sum()),
        "lower_violation": int((take & exact_bad & swarm_bad).sum()),
    }


def _kept(row) -> str:
    c = row["swarm_kept_of_10240_mixed"]
    if c is None:
        return "-"
    return f"{c['kept']}: {c['rescues']}, {c['lower_peak']}, {c['lower_violation']}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=10000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--budgets", default="16x8,8x8,8x4,8x1,4x8,2x1")  # 8x1: the default
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import (
        SegmentProblem,
        default_num_iters,
        default_num_particles,
        plan_segments,
        reference,
    )

    ps = reference.random_problems(1, args.batch)
    prob = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))
    configs = [("exact", None, None)]
    for b in args.budgets.split(","):
        p, i = (int(v) for v in b.split("x"))
        configs.append(("swarm+exact", p, i))

    def call(cfg):
        mode, p, i = cfg
        kw = {} if mode == "exact" else {"num_particles": p, "num_iters": i}
        return jax.block_until_ready(
            plan_segments(prob, key=jax.random.key(0), solver=mode, **kw)
        )

    choice = {cfg[1:]: _choices(*cfg[1:]) for cfg in configs[1:]}

    first, feasible = {}, {}
    for cfg in configs:
        start = time.perf_counter()
        plan = call(cfg)
        first[cfg] = time.perf_counter() - start
        feasible[cfg] = int(np.asarray(plan.feasible).sum())
    times = {cfg: [] for cfg in configs}
    for _ in range(args.rounds):
        for cfg in configs:
            start = time.perf_counter()
            call(cfg)
            times[cfg].append(time.perf_counter() - start)

    default = ("swarm+exact", default_num_particles(), default_num_iters())
    rows = []
    exact_median = float(np.median(times[configs[0]]))
    for cfg in configs:
        mode, p, i = cfg
        med = float(np.median(times[cfg]))
        rows.append(
            {
                "solver": mode,
                "num_particles": p,
                "num_iters": i,
                "default": cfg == default,
                "segments_per_s_median": args.batch / med,
                "segments_per_s_best": args.batch / min(times[cfg]),
                "us_per_segment_over_exact": (med - exact_median) / args.batch * 1e6,
                "first_call_s": first[cfg],
                "feasible": feasible[cfg],
                "swarm_kept_of_10240_mixed": choice.get((p, i)),
                "seconds": times[cfg],
            }
        )
    out = {
        "command": "python bench/swarm_budget.py " + " ".join(
            f"--{k} {v}" for k, v in vars(args).items()
        ),
        "batch": args.batch,
        "rounds": args.rounds,
        "dtype": "float32",
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "jax_version": jax.__version__,
        "rows": rows,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "swarm_budget.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [
        f"`{out['command']}`: {out['device']} ({out['cpu_count']} cores, {out['machine']}), "
        f"jax {out['jax_version']}, float32, batch {args.batch}, median and best of "
        f"{args.rounds} interleaved rounds.",
        "",
        "| solver | particles x iterations | segments/s (median) | best | µs per segment over "
        "exact (median) | feasible | first call (s) | swarm's plan kept: rescues, lower peak, "
        "lower violation (of 10,240 mixed) |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        budget = "-" if r["solver"] == "exact" else f"{r['num_particles']} x {r['num_iters']}"
        if r["default"]:
            budget += " (default)"
        lines.append(
            f"| {r['solver']} | {budget} | {r['segments_per_s_median']:,.0f} | "
            f"{r['segments_per_s_best']:,.0f} | {r['us_per_segment_over_exact']:.1f} | "
            f"{r['feasible']:,} | {r['first_call_s']:.1f} | {_kept(r)} |"
        )
    (RESULTS / "swarm_budget.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
