"""The kernels' products as they are against their earlier forms, interleaved in one process.

bdffaa3, c0d1bb9, e41fd62 and the change after it changed how the exact solver computes its
small products, not what it computes: the per-segment matrix-vector products were `jnp.einsum`
(dot_generals with minor batch dimensions), the three families' constant products one dot
each, and each grid pivot's entering row a product of its own (README, "Throughput,
compilation and memory"). The earlier forms here are those, but for the grid estimate's
slopes and curvatures, which stay one product per family (two before c0d1bb9, one for all
three families now).
Separate processes differ by about +-25 % on this machine, so the change is measured here in
one process: the earlier forms are written out below and traced, in place of the current
kernels, for a second copy of the exact solve's stages. That copy is compiled apart because
its `ExchangeSettings` differ in `max_pivots` alone (129 against 128), a cap that no grid stage
reaches, so both copies plan the same problems with the same pivots; this bench checks that
their plans are the same bits. For each mode (the exact mode and the default pipeline) it
plans `--batch` seeded random problems (float32, `reference.random_problems(1, B)` as
`bench/core_speed.py`) with each copy in turn, `--calls` calls each after a warm-up call, and
reports the best and the median call as segments/s.

Usage: python bench/products_ab.py [--batch 10000] [--calls 15] [--out products_ab]
Writes bench/results/<out>.json and .md.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
from pathlib import Path

from _results import interleaved, record

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
MODES = ("exact", "swarm+exact")


@contextlib.contextmanager
def earlier_forms():
    """Trace the exact solver with its products in their forms before bdffaa3 (in this block)."""
    import jax.numpy as jnp

    from jaxqpso import _exchange as ex
    from jaxqpso import _kernels as kn

    def mv(a, x):
        return jnp.einsum("ij...,j...->i...", a, x)

    def mtv(a, x):
        return jnp.einsum("ij...,i...->j...", a, x)

    def cmv_many(ms, x):
        return [kn.cmv(m, x) for m in ms]

    def cmv_each(m, xs):
        return [kn.cmv(m, x) for x in xs]

    def grid_row(lay, prob, offsets, x, tables=None):
        # The entering grid row by `_row_at`'s product, as before e41fd62.
        r, fam, _, sgn, tau = ex._grid_pick(lay, prob, offsets, x)
        g_row, h = ex._row_at(lay, prob, fam, tau, sgn)
        return ex._Row(r, g_row, h, fam, tau, sgn)

    saved = (kn.mv, kn.mtv, kn.cmv_many, kn.cmv_each, ex._grid_row)
    kn.mv, kn.mtv, kn.cmv_many, kn.cmv_each, ex._grid_row = mv, mtv, cmv_many, cmv_each, grid_row
    try:
        yield
    finally:
        kn.mv, kn.mtv, kn.cmv_many, kn.cmv_each, ex._grid_row = saved


def run(batch: int, calls: int) -> tuple[list[dict], dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import ExchangeSettings, SegmentProblem, plan_segments, reference

    ps = reference.random_problems(1, batch)
    prob = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))
    key = jax.random.key(0)
    copies = {"now": ExchangeSettings(), "earlier forms": ExchangeSettings(max_pivots=129)}

    def call(mode, name):
        return jax.block_until_ready(plan_segments(prob, key=key, solver=mode, exact=copies[name]))

    rows, same = [], {}
    for mode in MODES:
        plans = {"now": call(mode, "now")}  # compile (traced with the current kernels)
        with earlier_forms():
            plans["earlier forms"] = call(mode, "earlier forms")  # traced with the earlier ones
        same[mode] = all(
            np.array_equal(np.asarray(a).view(np.uint8), np.asarray(b).view(np.uint8))
            for a, b in zip(jax.tree_util.tree_leaves(plans["now"]),
                            jax.tree_util.tree_leaves(plans["earlier forms"]), strict=True)
        )  # fmt: skip
        fns = {name: functools.partial(call, mode, name) for name in copies}
        for name, (best, median) in interleaved(calls, fns).items():
            rows.append({"mode": mode, "kernels": name, "best_segments_per_s": batch / best,
                         "median_segments_per_s": batch / median})  # fmt: skip
    return rows, same


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--calls", type=int, default=15)
    ap.add_argument("--out", default="products_ab")
    args = ap.parse_args()
    rows, same = run(args.batch, args.calls)
    _, head = record("products_ab.py", RESULTS, args.out, batch=args.batch,
                       calls=args.calls, rows=rows, same_bits=same)
    lines = [
        head,
        "",
        f"Segments/s, the best and the median of {args.calls} calls per copy, the two copies "
        "called in turn in one process.",
        "",
        "| mode | kernels | best | median |",
        "|---|---|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['mode']} | {r['kernels']} | {r['best_segments_per_s']:,.0f} "
                     f"| {r['median_segments_per_s']:,.0f} |")  # fmt: skip
    by = {(r["mode"], r["kernels"]): r for r in rows}
    lines.append("")
    for mode in MODES:
        a, b = by[(mode, "now")], by[(mode, "earlier forms")]
        best = a["best_segments_per_s"] / b["best_segments_per_s"]
        median = a["median_segments_per_s"] / b["median_segments_per_s"]
        lines.append(f"{mode}: now / earlier forms = {best:.2f}x (best), {median:.2f}x "
                     f"(median); the plans the same bits: {'yes' if same[mode] else 'no'}.")
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
