"""Quality of the planner core against references that share none of its approximations.

For each problem set (the seeded test set: seed 0, 300 problems; two tuning sets: seeds 7 and
11, 1,000 problems each) and each solver mode ("exact", "swarm+exact", "swarm") at the
default degree, in float64 and float32:

* the true optimum of the degree: a dense-grid LP, limits and objective on 2,001 points
  (`reference.sampled_lp`, HiGHS), a relaxation of the continuous-time model;
* false claims: plans with `feasible=True` whose dense check (20,001 points) exceeds a limit
  by more than 1e-6 relative (float32) or 1e-9 (float64);
* missed: problems the dense LP solves with a 0.5 % margin on every limit that the planner
  does not certify;
* gap: certified peak |a| / LP optimum - 1 where both are feasible (median, p95, max);
* against the continuous optimum (piecewise-constant jerk on 1,000 intervals, the best any
  profile can do; seed 0 only): feasible problems missed, and the gap where the peak is not
  set by the boundary accelerations (non-degenerate).

LP optima are cached in bench/results/lp_cache/ together with the problems they solve, and a
run plans the cached problems. `reference.random_problems` accepts a draw only if ruckig plans
it in the drawn duration, a decision that can round differently on another CPU: the seed 11
set generated on one machine differed from problem 63 on from the one generated on another.
Planning the cached problems keeps the set, and the comparison, the same on every machine.

Usage: python bench/core_quality.py [--sets 0:300,7:1000,11:1000] [--workers 2]
       [--modes exact,swarm+exact,swarm] [--exact K=V,...] [--out core_quality]
`--exact` plans with `ExchangeSettings` fields other than the defaults (integers, as
`bench/exact_settings.py --settings`), so that a settings change is measured on these sets
before it becomes the default.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
# The LP optima and the problems they solve: the cache stays beside the committed results.
CACHE = Path(__file__).parent / "results" / "lp_cache"
DEGREE = 10
MODES = ("exact", "swarm+exact", "swarm")


def _lp_one(args):
    from jaxqpso import reference

    pr, margin = args
    pr = dict(pr)
    if margin:
        for k in ("vmax", "amax", "jmax"):
            pr[k] *= 1 - margin
    sol = reference.sampled_lp(pr, DEGREE, 2001)
    return sol.status == "optimal", sol.peak_acceleration if sol.status == "optimal" else np.inf


def _cont_one(pr):
    from jaxqpso import reference

    sol = reference.continuous_optimum(pr, 1000)
    return sol.status == "optimal", sol.peak_acceleration if sol.status == "optimal" else np.inf


def _problems(data, seed, count):
    """The set's problems: the cached ones, else a new draw (stored with its LP optima)."""
    from jaxqpso import reference

    if all(f"problem_{k}" in data for k in reference.FIELDS):
        return {k: data[f"problem_{k}"] for k in reference.FIELDS}
    if "lp_ok" in data:
        # LP optima of problems that were not stored: they may be those of another draw.
        raise SystemExit(f"lp_cache: seed {seed}, {count} problems holds optima without their "
                         "problems; delete the file to recompute it")
    ps = reference.random_problems(seed, count)
    for k in reference.FIELDS:
        data[f"problem_{k}"] = np.asarray(ps[k], np.float64)
    return _problems(data, seed, count)


def references(seed, count, workers, continuous):
    """The LP references of a set, computed once and cached (missing parts are filled in)."""
    from jaxqpso import reference

    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"seed{seed}_n{count}_deg{DEGREE}.npz"
    data = dict(np.load(path)) if path.exists() else {}
    ps = _problems(data, seed, count)
    prs = [{k: float(ps[k][i]) for k in reference.FIELDS} for i in range(count)]
    with ProcessPoolExecutor(workers) as pool:
        if "lp_ok" not in data:
            lp = list(pool.map(_lp_one, [(p, 0.0) for p in prs], chunksize=16))
            data["lp_ok"] = np.array([a for a, _ in lp])
            data["lp_peak"] = np.array([b for _, b in lp])
        if "lp5_ok" not in data:
            lp5 = list(pool.map(_lp_one, [(p, 0.005) for p in prs], chunksize=16))
            data["lp5_ok"] = np.array([a for a, _ in lp5])
        if continuous and "cont_ok" not in data:
            cont = list(pool.map(_cont_one, prs, chunksize=8))
            data["cont_ok"] = np.array([a for a, _ in cont])
            data["cont_peak"] = np.array([b for _, b in cont])
    np.savez(path, **data)
    return data


def evaluate(seed, count, mode, dtype_name, ref, exact: str = ""):
    """Run in a fresh process per dtype (x64 is a process-wide switch)."""
    import jax
    import jax.numpy as jnp
    from exact_settings import _kwargs

    from jaxqpso import ExchangeSettings, SegmentProblem, plan_segments, reference

    dtype = jnp.float64 if dtype_name == "float64" else jnp.float32
    ps = _problems(ref, seed, count)
    prob = SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))
    settings = ExchangeSettings(**_kwargs(exact))
    plan = jax.block_until_ready(
        plan_segments(prob, key=jax.random.key(0), solver=mode, exact=settings)
    )
    feasible = np.asarray(plan.feasible)
    chk = reference.dense_check(ps, np.asarray(plan.coeffs, np.float64), 20001)
    tol = 1e-9 if dtype_name == "float64" else 1e-6
    peak = np.asarray(plan.peak_acceleration, np.float64)
    both = feasible & ref["lp_ok"]
    gap = peak[both] / ref["lp_peak"][both] - 1
    out = {
        "count": count,
        "lp_feasible": int(ref["lp_ok"].sum()),
        "lp_feasible_with_0.5%_margin": int(ref["lp5_ok"].sum()),
        "certified": int(feasible.sum()),
        "false_claims": int(np.sum(feasible & (chk.max_violation > tol))),
        "largest_dense_excess_among_certified": float(chk.max_violation[feasible].max()),
        "missed_with_margin": int(np.sum(ref["lp5_ok"] & ~feasible)),
        "missed": int(np.sum(ref["lp_ok"] & ~feasible)),
        "gap_median": float(np.median(gap)),
        "gap_p95": float(np.percentile(gap, 95)),
        "gap_max": float(gap.max()),
        "certificate_over_dense_peak_p99": float(
            np.percentile(peak / chk.peak_acceleration - 1, 99)
        ),
    }
    if "cont_ok" in ref:
        bnd = np.maximum(np.abs(ps["a0"]), np.abs(ps["a1"]))
        cont_ok, cont_peak = ref["cont_ok"], ref["cont_peak"]
        nondeg = cont_ok & (cont_peak > bnd * (1 + 1e-6)) & feasible
        cgap = peak[nondeg] / cont_peak[nondeg] - 1
        lp_nondeg = cont_ok & (cont_peak > bnd * (1 + 1e-6)) & ref["lp_ok"]
        lgap = ref["lp_peak"][lp_nondeg] / cont_peak[lp_nondeg] - 1
        out["continuous"] = {
            "feasible": int(cont_ok.sum()),
            "missed": int(np.sum(cont_ok & ~feasible)),
            "missed_fraction": float(np.mean(~feasible[cont_ok])),
            "non_degenerate": int(nondeg.sum()),
            "gap_median": float(np.median(cgap)),
            "gap_p95": float(np.percentile(cgap, 95)),
            "degree_optimum_gap_median": float(np.median(lgap)),
            "degree_optimum_gap_p95": float(np.percentile(lgap, 95)),
        }
    return out


def _worker(argv):
    seed, count, mode, dtype_name, exact = argv
    ref = dict(np.load(CACHE / f"seed{seed}_n{count}_deg{DEGREE}.npz"))
    return evaluate(int(seed), int(count), mode, dtype_name, ref, exact.strip("-"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", default="0:300,7:1000,11:1000")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--exact", default="", help="ExchangeSettings fields, K=V,... (integers)")
    ap.add_argument("--out", default="core_quality")
    ap.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        if args.worker[3] == "float64":
            import jax

            jax.config.update("jax_enable_x64", True)
        print(json.dumps(_worker(args.worker)))
        return
    import jax

    results = {
        "command": "python bench/core_quality.py " + " ".join(sys.argv[1:]),
        "degree": DEGREE,
        "exact_settings": args.exact or "defaults",
        "jax": jax.__version__,
        "machine": platform.processor() or platform.machine(),
        "sets": {},
    }
    for spec in args.sets.split(","):
        seed, count = (int(v) for v in spec.split(":"))
        references(seed, count, args.workers, continuous=(seed == 0))
        entry = results["sets"][f"seed {seed}, {count} problems"] = {}
        for mode in args.modes.split(","):
            for dtype_name in ("float64", "float32"):
                cmd = [
                    sys.executable,
                    __file__,
                    "--worker",
                    str(seed),
                    str(count),
                    mode,
                    dtype_name,
                    args.exact or "-",
                ]
                env = dict(os.environ, JAX_PLATFORMS="cpu")
                line = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
                entry[f"{mode}, {dtype_name}"] = rec = json.loads(
                    line.stdout.strip().splitlines()[-1]
                )
                print(seed, mode, dtype_name, json.dumps(rec), flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.out}.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = [
        "| set | solver, dtype | false claims | missed (0.5 % margin) | gap median | gap p95 "
        "| gap max |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, entry in results["sets"].items():
        for key, rec in entry.items():
            lines.append(
                f"| {name} | {key} | {rec['false_claims']} | {rec['missed_with_margin']} of "
                f"{rec['lp_feasible_with_0.5%_margin']} | {rec['gap_median']:.2e} | "
                f"{rec['gap_p95']:.2e} | {rec['gap_max']:.2e} |"
            )
    lines += [
        "",
        "Against the continuous optimum (seed 0):",
        "",
        "| solver, dtype | feasible missed | non-degenerate gap median | p95 |",
        "|---|---|---|---|",
    ]
    for entry in results["sets"].values():
        for key, rec in entry.items():
            if "continuous" in rec:
                c = rec["continuous"]
                lines.append(
                    f"| {key} | {c['missed']} of {c['feasible']} | "
                    f"{100 * c['gap_median']:.1f} % | {100 * c['gap_p95']:.1f} % |"
                )
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
