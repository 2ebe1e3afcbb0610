"""How far plans of the same problems agree between two tile sizes (README, "Guarantees").

With one tile size plans are bitwise the same in any batch size; across tile sizes XLA may
vectorise differently and the rounding can send the exact solver's exchange down another path.
Per dtype this plans `reference.random_problems(seed, count)` with solver="exact" at two tile
sizes and reports: verdicts that differ (and the larger max_violation of each such row), the
certified peaks of rows feasible in both (relative difference), the coefficients (relative to
their largest), and false claims under a dense check (10,001 points, 1e-5 relative float32,
1e-9 float64) in either tiling.

Writes results/tile_agreement.{json,md} for tiles 8 and 64, results/tile_agreement_A_B.* for
other tiles A, B (a tile of 1 is what one segment per call plans in).

Usage: python bench/tile_agreement.py [--seed 9] [--count 1000] [--tiles 8,64]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--tiles", default="8,64")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments, reference

    t1, t2 = (int(t) for t in args.tiles.split(","))
    ps = reference.random_problems(args.seed, args.count)
    out = {"command": "python bench/tile_agreement.py " + " ".join(
        f"--{k} {v}" for k, v in vars(args).items()), "jax": jax.__version__,
        "machine": _cpu_name(), "cpu_count": os.cpu_count(),
        "problems": f"reference.random_problems({args.seed}, {args.count})", "solver": "exact",
        "tiles": [t1, t2], "rows": {}}  # fmt: skip
    for name, tol in (("float32", 1e-5), ("float64", 1e-9)):
        dt = jnp.dtype(name)
        p = SegmentProblem(*(jnp.asarray(ps[f], dt) for f in reference.FIELDS))
        kw = dict(key=jax.random.key(0), solver="exact")
        a, b = (jax.tree_util.tree_map(np.asarray, plan_segments(p, tile=t, **kw))
                for t in (t1, t2))  # fmt: skip
        differ = a.feasible != b.feasible
        both = a.feasible & b.feasible
        worst = np.maximum(a.max_violation, b.max_violation)
        peak = np.abs(a.peak_acceleration - b.peak_acceleration) / b.peak_acceleration
        coef = np.abs(a.coeffs - b.coeffs).max(axis=1) / np.abs(b.coeffs).max(axis=1)
        false = 0
        for plan in (a, b):
            chk = reference.dense_check(ps, plan.coeffs.astype(np.float64))
            false += int(np.sum(chk.max_violation[plan.feasible] > tol))
        out["rows"][name] = {
            "feasible": [int(a.feasible.sum()), int(b.feasible.sum())],
            "verdicts_differ": int(differ.sum()),
            "violation_of_differing_rows": sorted(float(w) for w in worst[differ])[::-1],
            "peak_rel_diff_max": float(peak[both].max()),
            "peak_rel_diff_p99": float(np.quantile(peak[both], 0.99)),
            "rows_with_peak_rel_diff_over_5e-3": int(np.sum(peak[both] > 5e-3)),
            "coeff_rel_diff_max": float(coef.max()),
            "false_claims": false,
        }
        print(name, json.dumps(out["rows"][name]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    stem = "tile_agreement" if (t1, t2) == (8, 64) else f"tile_agreement_{t1}_{t2}"
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [f"`{out['command']}`, jax {out['jax']}, {out['machine']} ({out['cpu_count']} "
             f"cores), {out['problems']}, solver=exact, tiles {t1} and {t2}.", "",
             "| dtype | verdicts differ | their larger violation | peak rel. diff max | p99 | "
             "rows > 5e-3 | coeff rel. diff max | false claims |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in out["rows"].items():
        v = ", ".join(f"{w:.2g}" for w in r["violation_of_differing_rows"]) or "-"
        lines.append(f"| {name} | {r['verdicts_differ']} of {args.count} | {v} | "
                     f"{r['peak_rel_diff_max']:.2g} | {r['peak_rel_diff_p99']:.2g} | "
                     f"{r['rows_with_peak_rel_diff_over_5e-3']} | {r['coeff_rel_diff_max']:.2g} | "
                     f"{r['false_claims']} |")  # fmt: skip
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
