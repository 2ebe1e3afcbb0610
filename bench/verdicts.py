"""Where two exact-solver settings certify differently, and whether the dense LP could.

Plans `bench/verify.py`'s mixed problems (`reference.mixed_problems`, half random and half
stress problems) at two `ExchangeSettings` (by default the defaults and those before the fine
grid stage, as `bench/exact_settings.py`), in one dtype and tile, and counts the verdicts
(`feasible`) that differ. For each problem certified by one setting only it solves the dense LP
of the degree with every limit shrunk by 0.5 % (`reference.sampled_lp`, 2,001 points, HiGHS):
where that LP is feasible, the other setting missed a problem the planner should certify
(`bench/core_quality.py`'s "missed" count).

Usage: python bench/verdicts.py [--count 100000] [--seed 0] [--tile 8] [--x64]
       [--settings K=V,...] [--against K=V,...] [--out NAME]
Writes bench/results/<NAME>.json (default verdicts_<dtype>_tile<tile>).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from exact_settings import BEFORE, _kwargs

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
MARGIN = 0.005
DEGREE = 10


def _solvable_with_margin(ps, i: int) -> bool:
    from jaxqpso import reference

    pr = {k: float(ps[k][i]) for k in reference.FIELDS}
    for k in ("vmax", "amax", "jmax"):
        pr[k] *= 1 - MARGIN
    return reference.sampled_lp(pr, DEGREE, 2001).status == "optimal"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tile", type=int, default=None)
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--settings", default="")
    ap.add_argument("--against", default=BEFORE)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import ExchangeSettings, SegmentProblem, plan_segments, reference

    dtype = "float64" if args.x64 else "float32"
    ps = reference.mixed_problems(args.seed, args.count)
    prob = SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))
    feasible, seconds = {}, {}
    for name, text in (("settings", args.settings), ("against", args.against)):
        start = time.perf_counter()
        plan = plan_segments(prob, key=jax.random.key(0), tile=args.tile,
                             exact=ExchangeSettings(**_kwargs(text)))  # fmt: skip
        feasible[name] = np.asarray(plan.feasible)
        seconds[name] = time.perf_counter() - start
    only = {"settings": np.nonzero(feasible["settings"] & ~feasible["against"])[0],
            "against": np.nonzero(feasible["against"] & ~feasible["settings"])[0]}  # fmt: skip
    solvable = {k: int(sum(_solvable_with_margin(ps, int(i)) for i in v)) for k, v in only.items()}
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()  # fmt: skip
    res = {
        "command": " ".join(["python bench/verdicts.py", *sys.argv[1:]]), "commit": commit,
        "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(), "jax": jax.__version__,
        "dtype": dtype, "tile": args.tile, "count": args.count, "seed": args.seed,
        "settings": _kwargs(args.settings), "against": _kwargs(args.against),
        "certified": {k: int(v.sum()) for k, v in feasible.items()},
        "differing_verdicts": int(sum(len(v) for v in only.values())),
        "certified_by_one_only": {k: int(len(v)) for k, v in only.items()},
        "of_those_dense_lp_solvable_with_0.5%_margin": solvable,
        "seconds_planning_with_compile": seconds,
    }  # fmt: skip
    out = args.out or f"verdicts_{dtype}_tile{args.tile or 'default'}"
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{out}.json").write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
