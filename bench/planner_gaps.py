"""How far the segment planner is from the exact optimum, and what its swarm budget changes.

For seeded random problem sets (`jaxqpso.reference.random_problems`) the exact optimum of the
planner's own model (degree 8, S = 4 hull rows) comes from scipy's HiGHS (`reference.hull_lp`);
each planner setting is scored by the relative gap of its certified peak (`peak_bound`) to it
(median, 95th and 99th percentile, worst, over the problems HiGHS finds feasible; a missed
feasible problem counts as an infinite gap) and by missed / false feasibility.

Settings compared, float32 unless named: the defaults (16 particles, 20 iterations with the
refinement), the old default budget 16 x 50, a token swarm 2 x 1 (the refinement alone), the
swarm alone at 16 x 20 and 16 x 50 (refine=False), the defaults without the RMS tie-break,
two shorter refinements (fewer barrier stages), and the defaults in float64.

Sets: seed 0 with 300 problems (the test set of tests/test_segment.py) and seeds 7 and 11 with
1,000 problems each (the tuning sets the defaults were chosen on).

Usage: python bench/planner_gaps.py [--quick]
Writes bench/results/planner_gaps.json and .md. No timings are taken.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
SETS = ((0, 300), (7, 1000), (11, 1000))
SETTINGS = {
    "defaults (16 x 20, refined)": dict(),
    "16 x 50, refined": dict(num_iters=50),
    "2 x 1, refined": dict(num_particles=2, num_iters=1),
    "swarm only 16 x 20": dict(refine=False, num_iters=20),
    "swarm only 16 x 50": dict(refine=False, num_iters=50),
    "defaults, tie_break=0": dict(tie_break=0.0),
    # Shorter refinements (Refinement fields; the default is 10 + 8 stages of 6 Newton steps).
    "refinement 10 + 6 stages": dict(refinement=dict(phase1_stages=6)),
    "refinement 8 + 6 stages": dict(refinement=dict(stages=8, phase1_stages=6)),
}


def _stats(peak, feasible, lp_peak, lp_feasible) -> dict:
    gap = (np.asarray(peak, np.float64) - lp_peak)[lp_feasible] / lp_peak[lp_feasible]
    gap = np.where(feasible[lp_feasible], gap, np.inf)
    return dict(
        missed_feasible=int((~feasible[lp_feasible]).sum()),
        false_feasible=int(feasible[~lp_feasible].sum()),
        gap_median=float(np.median(gap)),
        gap_p95=float(np.percentile(gap, 95)),
        gap_p99=float(np.percentile(gap, 99)),
        gap_max=float(np.max(gap)),
    )


def worker(seed: int, count: int, x64: bool) -> list[dict]:
    import jax

    if x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments, reference
    from jaxqpso._refine import Refinement

    ps = reference.random_problems(seed, count)
    lp = [
        reference.hull_lp({f: float(ps[f][i]) for f in reference.FIELDS}, 8, 4)
        for i in range(count)
    ]
    lp_feasible = np.array([s.status == "optimal" for s in lp])
    lp_peak = np.array([s.peak_acceleration for s in lp])
    dtype = jnp.float64 if x64 else jnp.float32
    prob = SegmentProblem(*(jnp.asarray(ps[f], dtype) for f in reference.FIELDS))
    settings = {"defaults (16 x 20, refined)": {}} if x64 else SETTINGS
    rows = []
    for label, kw in settings.items():
        kw = dict(kw)
        if "refinement" in kw:
            kw["refine"] = Refinement(**kw.pop("refinement"))
        plan = plan_segments(prob, key=jax.random.key(0), **kw)
        feasible = np.asarray(plan.feasible)
        rows.append(
            dict(
                seed=seed,
                count=count,
                dtype="float64" if x64 else "float32",
                setting=label,
                lp_feasible_fraction=float(lp_feasible.mean()),
                **_stats(plan.peak_bound, feasible, lp_peak, lp_feasible),
            )
        )
    return rows


def _fmt(x: float) -> str:
    return "inf" if not np.isfinite(x) else f"{x:.2g}"


def markdown(res: dict) -> str:
    lines = [
        "# Planner against the exact LP optimum (HiGHS), degree 8, S = 4",
        "",
        f"Command: `python bench/planner_gaps.py`; jax {res['info']['jax']}, "
        f"scipy {res['info']['scipy']}. Gap = (certified peak - LP optimum) / LP optimum over "
        "LP-feasible problems; a missed feasible problem counts as an infinite gap.",
        "",
        "| set | dtype | setting | missed / false feasible | median | p95 | p99 | max |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| seed {r['seed']}, {r['count']} | {r['dtype']} | {r['setting']} | "
            f"{r['missed_feasible']} / {r['false_feasible']} | {_fmt(r['gap_median'])} | "
            f"{_fmt(r['gap_p95'])} | {_fmt(r['gap_p99'])} | {_fmt(r['gap_max'])} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="seed 0 with 100 problems only")
    ap.add_argument("--worker", nargs=3, metavar=("SEED", "COUNT", "X64"))
    args = ap.parse_args()
    if args.worker:
        seed, count, x64 = args.worker
        for row in worker(int(seed), int(count), x64 == "1"):
            print(json.dumps(row), flush=True)
        return
    import jax
    import scipy

    sets = ((0, 100),) if args.quick else SETS
    rows = []
    for seed, count in sets:
        for x64 in ("0", "1"):
            out = subprocess.run(
                [sys.executable, __file__, "--worker", str(seed), str(count), x64],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            rows += [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    info = dict(jax=jax.__version__, scipy=scipy.__version__, python=platform.python_version())
    res = dict(info=info, rows=rows)
    stem = "planner_gaps_quick" if args.quick else "planner_gaps"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    (RESULTS / f"{stem}.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
