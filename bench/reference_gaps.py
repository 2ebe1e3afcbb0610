"""What the Bernstein model costs: exact LP optima (jaxqpso.reference) per degree and subdivision.

Two parts, written to bench/results/reference_gaps.json:

1. The paper's Table 1 case at T = 5.5, 6, 8, 12: hull_lp (S = 1, 2, 4, 8), sampled_lp and the
   continuous optimum for degrees 5..10.
2. Seeded random problems (reference.random_problems): per degree (S = 4) the fraction feasible
   in the hull model and in the sampled relaxation, and the gap of the degree-n optimum over the
   continuous optimum (median, 95th percentile, worst), the hull optimum checked by dense
   evaluation.

Usage: python bench/reference_gaps.py [--count 300] [--seed 0] [--workers 2]
No timings are taken; the numbers depend only on the seed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import scipy

from jaxqpso import reference

DEGREES = tuple(range(5, 11))
SUBDIVISIONS = (1, 2, 4, 8)
NUM_SAMPLES = 1001
NUM_INTERVALS = 1000
TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, vmax=800.0, amax=400.0, jmax=200.0
)


def _lp_record(sol):
    return {"status": sol.status, "peak": sol.peak_acceleration, "violation": sol.max_violation}


def table1_case(duration):
    pr = dict(TABLE1, duration=duration)
    cont = reference.continuous_optimum(pr, NUM_INTERVALS)
    out = {
        "duration": duration,
        "continuous": {
            "status": cont.status,
            "peak": cont.peak_acceleration,
            "violation": cont.max_violation,
        },
        "degrees": {},
    }
    for n in DEGREES:
        out["degrees"][n] = {
            "sampled": _lp_record(reference.sampled_lp(pr, n, NUM_SAMPLES)),
            "hull": {s: _lp_record(reference.hull_lp(pr, n, s)) for s in SUBDIVISIONS},
        }
    return out


def random_case(pr):
    cont = reference.continuous_optimum(pr, NUM_INTERVALS)
    rec = {
        "continuous": cont.peak_acceleration,
        "continuous_status": cont.status,
        "amax": pr["amax"],
    }
    for n in DEGREES:
        hull = reference.hull_lp(pr, n, 4)
        samp = reference.sampled_lp(pr, n, NUM_SAMPLES)
        dense = reference.dense_check(pr, hull.coeffs)
        rec[n] = {
            "hull": _lp_record(hull),
            "sampled": _lp_record(samp),
            "dense_peak": float(dense.peak_acceleration),
            "dense_violation": float(dense.max_violation),
            "boundary_error": float(dense.boundary_error),
        }
    return rec


def _quantiles(x):
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return None
    return {
        "median": float(np.median(x)),
        "p95": float(np.quantile(x, 0.95)),
        "max": float(np.max(x)),
        "count": int(x.size),
    }


def summarise(records, ps):
    """Per-degree summary; "binding" is the subset where the continuous optimum exceeds the
    boundary accelerations max(|a0|, |a1|) by more than 1e-6 (elsewhere every model ties at the
    boundary value and the gap is 0 by construction)."""
    summary = {}
    cont = np.array([r["continuous"] for r in records])
    bound = np.maximum(np.abs(ps["a0"]), np.abs(ps["a1"]))[: len(records)]
    binding = cont > bound * (1 + 1e-6)
    summary["binding_fraction"] = float(binding.mean())
    for n in DEGREES:
        n = str(n) if str(n) in records[0] else n
        hull_ok = np.array([r[n]["hull"]["status"] == "optimal" for r in records])
        samp_ok = np.array([r[n]["sampled"]["status"] == "optimal" for r in records])
        hull_peak = np.array([r[n]["hull"]["peak"] for r in records])
        samp_peak = np.array([r[n]["sampled"]["peak"] for r in records])
        dense_viol = np.array([r[n]["dense_violation"] for r in records])
        bnd = np.array([r[n]["boundary_error"] for r in records])
        summary[n] = {
            "hull_feasible_fraction": float(hull_ok.mean()),
            "sampled_feasible_fraction": float(samp_ok.mean()),
            "hull_gap_over_continuous": _quantiles(hull_peak[hull_ok] / cont[hull_ok] - 1.0),
            "sampled_gap_over_continuous": _quantiles(samp_peak[samp_ok] / cont[samp_ok] - 1.0),
            "hull_over_sampled": _quantiles(hull_peak[hull_ok] / samp_peak[hull_ok] - 1.0),
            "binding_feasible_fraction": float(hull_ok[binding].mean()),
            "binding_hull_gap_over_continuous": _quantiles(
                hull_peak[hull_ok & binding] / cont[hull_ok & binding] - 1.0
            ),
            "binding_sampled_gap_over_continuous": _quantiles(
                samp_peak[samp_ok & binding] / cont[samp_ok & binding] - 1.0
            ),
            "dense_violation_of_hull_feasible": float(dense_viol[hull_ok].max(initial=0.0)),
            "boundary_error_max": float(bnd.max()),
        }
    return summary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    results = os.environ.get("JAXQPSO_BENCH_RESULTS") or "bench/results"
    parser.add_argument("--out", default=os.path.join(results, "reference_gaps.json"))
    parser.add_argument("--resummarise", action="store_true", help="reuse the records in --out")
    args = parser.parse_args()

    ps = reference.random_problems(args.seed, args.count)
    if args.resummarise:
        # Recompute only the summary from the records of an earlier run (same seed and count).
        with open(args.out) as f:
            old = json.load(f)
        assert old["seed"] == args.seed and old["count"] == args.count
        table1, records = old["table1"], old["random_records"]
    else:
        problems = [{k: float(ps[k][i]) for k in reference.FIELDS} for i in range(args.count)]
        with ProcessPoolExecutor(args.workers) as pool:
            table1 = list(pool.map(table1_case, (5.5, 6.0, 8.0, 12.0)))
            records = list(pool.map(random_case, problems, chunksize=4))

    summary = summarise(records, ps)
    result = {
        "description": "exact LP optima of the Bernstein segment model vs the continuous optimum",
        "seed": args.seed,
        "count": args.count,
        "subdivisions_random": 4,
        "num_samples_sampled_lp": NUM_SAMPLES,
        "num_intervals_continuous": NUM_INTERVALS,
        "continuous_feasible_fraction": float(
            np.mean([r["continuous_status"] == "optimal" for r in records])
        ),
        "versions": {
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "python": platform.python_version(),
        },
        "table1": table1,
        "random_summary": summary,
        "random_records": records,
    }
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps({"table1": table1, "random_summary": summary}, indent=1))


if __name__ == "__main__":
    main()
