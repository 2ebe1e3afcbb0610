"""Exact-solver settings against each other, interleaved in one process.

`plan_segments(..., exact=ExchangeSettings(...))` takes the solver's settings as a static
argument, so two settings are two compiled programmes of one tree and can be timed side by
side in one process: separate processes differ by about +-25 % on this machine, which hides
a change of 10-20 %. For each setting this bench plans `--batch` seeded random problems
(float32, `reference.random_problems(1, B)` as `bench/core_speed.py`) in the exact mode and
in the default pipeline, `--calls` calls each in turn after a warm-up call, and reports the
best and the median call as segments/s. Beside it, on `reference.random_problems(3, 512)`
(one tile), the share of segments the first Newton finish resolves (`Solution.early`), so the
later exchange rounds run on the rest.

The settings compared by default are the defaults and those before the fine grid stage
(`fine_grid=0, first_pivots=16`; README, "Throughput, compilation and memory"); `--settings`
and `--against` name others as `ExchangeSettings` fields (integers).

Usage: python bench/exact_settings.py [--batch 10000] [--calls 8] [--settings K=V,...]
       [--against K=V,...] [--out exact_settings]
Writes bench/results/<out>.json and .md.
"""

from __future__ import annotations

import argparse
import functools
import os
from pathlib import Path

from _results import interleaved, record

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
BEFORE = "fine_grid=0,first_pivots=16"  # the settings before the fine grid stage (6ff15bb)
MODES = ("exact", "swarm+exact")


def _resolved(settings) -> float:
    """Share of one tile's segments that the first Newton finish resolves."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import _exact, _segment, reference
    from jaxqpso import _exchange as ex
    from jaxqpso import _kernels as kn
    from jaxqpso._problem import SegmentProblem

    ps = reference.random_problems(3, 512)
    problems = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))

    def early(p):
        with kn.backend_forms(), jax.numpy_rank_promotion("allow"):
            prob, _, _ = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-3, _exact.MARGIN)
            return ex.solve(ex.layout(10, settings.grid), prob, settings).early

    fn = jax.jit(early, compiler_options=_segment._cpu_options("exact", 512))
    return float(np.mean(np.asarray(fn(problems))))


def _kwargs(text: str) -> dict:
    """ExchangeSettings fields from "k=v,k=v" (integers; "" is the defaults)."""
    return {k: int(v) for k, v in (kv.split("=") for kv in text.split(",") if kv)}


def run(batch: int, calls: int, variants: dict) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from jaxqpso import ExchangeSettings, SegmentProblem, plan_segments, reference

    ps = reference.random_problems(1, batch)
    prob = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))
    settings = {name: ExchangeSettings(**kw) for name, kw in variants.items()}
    key = jax.random.key(0)

    def call(mode, s):
        return jax.block_until_ready(plan_segments(prob, key=key, solver=mode, exact=s))

    rows = []
    for mode in MODES:
        for s in settings.values():
            call(mode, s)  # compile
        fns = {name: functools.partial(call, mode, s) for name, s in settings.items()}
        for name, (best, median) in interleaved(calls, fns).items():
            rows.append({"mode": mode, "settings": name, "kwargs": variants[name],
                         "best_segments_per_s": batch / best,
                         "median_segments_per_s": batch / median})  # fmt: skip
    share = {name: _resolved(s) for name, s in settings.items()}
    for r in rows:
        r["resolved_at_first_finish"] = share[r["settings"]]
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--calls", type=int, default=8)
    ap.add_argument("--settings", default="")
    ap.add_argument("--against", default=BEFORE)
    ap.add_argument("--out", default="exact_settings")
    args = ap.parse_args()
    first = "defaults" if not args.settings else "settings"
    second = "before the fine grid stage" if args.against == BEFORE else "against"
    variants = {first: _kwargs(args.settings), second: _kwargs(args.against)}
    rows = run(args.batch, args.calls, variants)
    _, head = record("exact_settings.py", RESULTS, args.out, batch=args.batch,
                       calls=args.calls, rows=rows)
    lines = [
        head,
        "",
        f"Segments/s, the best and the median of {args.calls} calls per setting, the settings "
        "called in turn in one process; resolved: the share of a tile of 512 "
        "(`reference.random_problems(3, 512)`) that the first Newton finish resolves.",
        "",
        "| mode | settings | best | median | resolved at the first finish |",
        "|---|---|---:|---:|---:|",
    ]
    for r in rows:
        kw = ", ".join(f"{k}={v}" for k, v in r["kwargs"].items()) or "ExchangeSettings()"
        lines.append(f"| {r['mode']} | {r['settings']} ({kw}) | {r['best_segments_per_s']:,.0f} "
                     f"| {r['median_segments_per_s']:,.0f} | "
                     f"{100 * r['resolved_at_first_finish']:.1f} % |")  # fmt: skip
    by = {(r["mode"], r["settings"]): r for r in rows}
    names = list(variants)
    lines.append("")
    for mode in MODES:
        a, b = by[(mode, names[0])], by[(mode, names[1])]
        best = a["best_segments_per_s"] / b["best_segments_per_s"]
        median = a["median_segments_per_s"] / b["median_segments_per_s"]
        lines.append(f"{mode}: {names[0]} / {names[1]} = {best:.2f}x (best), "
                     f"{median:.2f}x (median).")  # fmt: skip
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
