"""The CPU tile programmes' compiler options against others, interleaved in one process.

`_segment._cpu_options` picks each tile programme's XLA:CPU options: YNNPACK's fusions off
everywhere, and the legacy emitters with LLVM at -O1 for the swarm alone and the quick tiles
(`_LEGACY_CPU_OPTIONS`); the other tiles keep the fusion emitters at XLA's default LLVM level.
This bench plans `--batch` seeded random problems (float32, `reference.random_problems(1, B)`
as `bench/core_speed.py`, the default tile) in each solver mode with those options ("as
planned") and with others added on top, each a programme of its own (the options are part of
a tile programme's key), called in turn `--calls` times after a warm-up call. For each it
reports the best and median call as segments/s and whether the plans are the bits of "as
planned".

Usage: python bench/cpu_options.py [--batch 10000] [--calls 5]
Writes bench/results/cpu_options.json and .md.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from _results import interleaved, record

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
LEVEL = "xla_backend_optimization_level"
LEGACY = {"xla_cpu_use_fusion_emitters": False}
# Options added to the planned ones, per mode (the tiles of 512 at batch 10,000).
VARIANTS = {
    "exact": {"-O1": {LEVEL: 1}, "-O2": {LEVEL: 2}, "-O3": {LEVEL: 3},
              "legacy emitters": LEGACY, "legacy emitters, -O1": {**LEGACY, LEVEL: 1}},
    "swarm+exact": {"-O1": {LEVEL: 1}, "-O3": {LEVEL: 3}},
    "swarm": {"-O3 (as before e4ae6cf)": {LEVEL: 3}, "-O2": {LEVEL: 2}},
}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--calls", type=int, default=5)
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, _segment, plan_segments, reference

    ps = reference.random_problems(1, args.batch)
    prob = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))
    planned = _segment._cpu_options

    def call(mode, extra):
        _segment._cpu_options = lambda solver, tile: {**planned(solver, tile), **extra}
        try:
            return jax.block_until_ready(plan_segments(prob, key=jax.random.key(0), solver=mode))
        finally:
            _segment._cpu_options = planned

    rows = []
    for mode, variants in VARIANTS.items():
        variants = {"as planned": {}, **variants}
        plans = {name: call(mode, extra) for name, extra in variants.items()}  # warm-up
        times = interleaved(args.calls, {name: (lambda e=extra, m=mode: call(m, e))
                                         for name, extra in variants.items()})  # fmt: skip
        for name, extra in variants.items():
            pairs = zip(jax.tree.leaves(plans["as planned"]), jax.tree.leaves(plans[name]),
                        strict=True)
            same = all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in pairs)
            best, median = times[name]
            rows.append({"mode": mode, "variant": name, "added": extra,
                         "options": {**planned(mode, 512), **extra},
                         "segments_per_s_best": args.batch / best,
                         "segments_per_s_median": args.batch / median, "same_bits": same})
    res, head = record("cpu_options.py", RESULTS, "cpu_options", batch=args.batch,
                       calls=args.calls, rows=rows)  # fmt: skip
    lines = [head, "", "Segments/s, the best and the median call, the variants of a mode called "
             "in turn; bits: the plans against \"as planned\".", "",
             "| mode | options added | best | median | same bits |", "|---|---|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['mode']} | {r['variant']} | {r['segments_per_s_best']:,.0f} | "
                     f"{r['segments_per_s_median']:,.0f} | {'yes' if r['same_bits'] else 'no'} |")
    (RESULTS / "cpu_options.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
