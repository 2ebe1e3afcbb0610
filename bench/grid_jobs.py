"""The grid stage as jobs against the chunks' loops it replaced, in one process.

The exact solve's grid stage runs as jobs of 8 pivot trips on the first B / 8 unfinished
segments (`jaxqpso._exchange._grid_jobs`). Before, each chunk of B / 8 segments looped until its
slowest segment was done (`_pivot_loop` per chunk). Both are compiled here as the CPU tile
programme of the grid stage (`_segment._tile_exact_grid`, the tile programme's compiler
options) on `reference.random_problems(1, B)`. They are called in turn, `--calls` times each,
and the figure is the median call. The exchange rounds that follow (`_tile_exact_rounds`) are
timed in the same loop, for scale. Separate processes differ by about +-25 % on this machine,
which hides a change of a few per cent in the whole exact mode; interleaved calls in one
process do not. The bench also checks that both forms give the same bits.

Usage: python bench/grid_jobs.py [--calls 15] [--batch 512]
Writes bench/results/grid_jobs.json and .md.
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

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _chunk_loops(lay, prob, offsets, st, count, tol):
    """The grid stage's earlier form: each chunk's until-done loop (`_pivot_loop`)."""
    import jax
    import jax.numpy as jnp

    from jaxqpso import _exchange as ex

    width, chunks = ex._chunking(st.done.shape[0])
    tables = ex.grid_tables(lay, st.x.dtype)

    def chunk(j, st):
        idx = j * width + jnp.arange(width)
        sub_prob, sub_offsets, sub_st = ex._columns((prob, offsets, st), idx)
        sub_st = ex._pivot_loop(
            sub_st, lambda s: ex._grid_row(lay, sub_prob, sub_offsets, s.x, tables), count, tol
        )
        return jax.tree_util.tree_map(lambda a, b: a.at[..., idx].set(b), st, sub_st)

    return jax.lax.fori_loop(0, chunks, chunk, st)


def task(dtype_name: str, batch: int, calls: int) -> dict:
    import jax

    if dtype_name == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, reference
    from jaxqpso import _exchange as ex
    from jaxqpso import _segment as sg

    dtype = jnp.dtype(dtype_name)
    ps = reference.random_problems(1, batch)
    prob = SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))
    settings = ex.ExchangeSettings()
    kw = dict(degree=10, objective="peak_acceleration", tie_break=1e-5, margin=1e-4,
              exact=settings)  # fmt: skip
    opts = sg._cpu_options("exact", batch)
    data = {"j0": jnp.zeros(batch, dtype), "j1": jnp.zeros(batch, dtype)}
    jobs = jax.jit(lambda p, d: sg._tile_exact_grid(p, d, **kw), compiler_options=opts)
    loops = jax.jit(lambda p, d: sg._tile_exact_grid(p, d, **kw), compiler_options=opts)
    a = jax.block_until_ready(jobs(prob, data))
    keep, ex._grid_jobs = ex._grid_jobs, _chunk_loops  # traced with the earlier form
    try:
        b = jax.block_until_ready(loops(prob, data))
    finally:
        ex._grid_jobs = keep
    leaves = zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
    same = all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in leaves)
    rounds = jax.jit(lambda g: sg._tile_exact_rounds(g, degree=10, exact=settings),
                     compiler_options=opts)  # fmt: skip
    jax.block_until_ready(rounds(a))
    times = {"jobs": [], "loops": [], "rounds": []}
    for _ in range(calls):
        for name, call in (("jobs", lambda: jobs(prob, data)), ("loops", lambda: loops(prob, data)),
                           ("rounds", lambda: rounds(a))):  # fmt: skip
            start = time.perf_counter()
            jax.block_until_ready(call())
            times[name].append(time.perf_counter() - start)
    med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
    pivots = np.asarray(a[-1].pivots)
    return {"dtype": dtype_name, "batch": batch, "calls": calls, "same_bits": bool(same),
            "grid_jobs_ms": med["jobs"], "grid_chunk_loops_ms": med["loops"],
            "rounds_ms": med["rounds"], "grid_pivots_mean": float(pivots.mean()),
            "grid_pivots_max": int(pivots.max())}  # fmt: skip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=15)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--task", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.task:
        print(json.dumps(task(args.task[0], int(args.task[1]), int(args.task[2]))))
        return
    import jax
    import jaxlib

    rows = []
    for dtype in ("float32", "float64"):  # a fresh process each: x64 is process-wide
        out = subprocess.run(
            [sys.executable, __file__, "--task", dtype, str(args.batch), str(args.calls)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()  # fmt: skip
    res = {"command": " ".join(["python bench/grid_jobs.py", *sys.argv[1:]]), "commit": commit,
           "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
           "machine": platform.processor() or platform.machine(), "jax": jax.__version__,
           "jaxlib": jaxlib.__version__, "rows": rows}  # fmt: skip
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "grid_jobs.json").write_text(json.dumps(res, indent=2) + "\n")
    lines = [
        f"`{res['command']}` on {commit[:7]}: {res['device']} ({res['cpu_count']} cores, "
        f"{res['machine']}), jax {res['jax']}, degree 10, a tile of {args.batch}.",
        "",
        f"Medians of {args.calls} interleaved calls in one process, ms per call of the tile.",
        "",
        "| dtype | same bits | grid stage, jobs | grid stage, chunks' loops | jobs / loops | "
        "exchange rounds | grid pivots, mean / max |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['dtype']} | {'yes' if r['same_bits'] else 'NO'} | {r['grid_jobs_ms']:.2f} | "
            f"{r['grid_chunk_loops_ms']:.2f} | {r['grid_jobs_ms'] / r['grid_chunk_loops_ms']:.2f} "
            f"| {r['rounds_ms']:.2f} | {r['grid_pivots_mean']:.1f} / {r['grid_pivots_max']} |"
        )
    (RESULTS / "grid_jobs.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
