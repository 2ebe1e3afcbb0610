"""What the quick compile of small tiles trades: first calls against later calls, and the plans.

`set_quick_compile_tile` (default 8) compiles the CPU tile programmes of up to 8 segments with
XLA:CPU's legacy emitters, larger ones with the fusion emitters. This bench measures both
settings, 8 (quick) and 0 (none), at the planner's defaults (float32 unless said):

* first call: 10 segments in a fresh process (compile + run, tiles of 8), with the process's
  CPU time and peak RSS; `--pairs` pairs of processes, the two settings taking turns;
* calls: one process, both programmes compiled first, then interleaved blocks (5 rounds, each
  round every (batch, setting) pair 10 calls, median per block) for batches of 1 (tile of 1),
  10 and 32 segments (tiles of 8); the figure is the median of the block medians;
* plans: `reference.random_problems(9, 1000)` in tiles of 8 under both settings, float32 and
  float64: rows whose coefficients or certified peak differ in any bit, the largest relative
  difference of the peaks, and verdicts that differ.

Usage: python bench/quick_compile.py [--pairs 4]
Writes bench/results/quick_compile.json and .md.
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
BATCHES = (1, 10, 32)


def _problem(seed, count, dtype):
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, reference

    ps = reference.random_problems(seed, count)
    return SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS))


def task_first_call(quick: int) -> dict:
    import resource

    import jax
    import jax.numpy as jnp

    from jaxqpso import plan_segments, set_quick_compile_tile

    set_quick_compile_tile(quick)
    prob = _problem(0, 10, jnp.float32)
    key = jax.random.key(0)
    start = time.perf_counter()
    jax.block_until_ready(plan_segments(prob, key=key))
    wall = time.perf_counter() - start
    use = resource.getrusage(resource.RUSAGE_SELF)
    return {"quick_tile": quick, "first_call_s": wall, "cpu_s": use.ru_utime + use.ru_stime,
            "peak_rss_gb": use.ru_maxrss / 2**20}  # fmt: skip


def _fresh(quick: int) -> dict:
    here = str(Path(__file__).parent)
    code = (f"import json, sys; sys.path.insert(0, {here!r}); import quick_compile as q; "
            f"print(json.dumps(q.task_first_call({quick})))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def calls() -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import plan_segments, set_quick_compile_tile

    key = jax.random.key(0)
    probs = {n: _problem(6, n, jnp.float32) for n in BATCHES}
    previous = set_quick_compile_tile(8)
    try:
        for quick in (8, 0):
            set_quick_compile_tile(quick)
            for n in BATCHES:
                jax.block_until_ready(plan_segments(probs[n], key=key))
        blocks: dict = {}
        for _ in range(5):
            for n in BATCHES:
                for quick in (8, 0):
                    set_quick_compile_tile(quick)
                    times = []
                    for _ in range(10):
                        start = time.perf_counter()
                        jax.block_until_ready(plan_segments(probs[n], key=key))
                        times.append(time.perf_counter() - start)
                    blocks.setdefault((n, quick), []).append(float(np.median(times)))
    finally:
        set_quick_compile_tile(previous)
    return [{"batch": n, "ms": {str(q): 1e3 * float(np.median(blocks[(n, q)])) for q in (8, 0)}}
            for n in BATCHES]  # fmt: skip


def plans() -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import plan_segments, set_quick_compile_tile

    jax.config.update("jax_enable_x64", True)  # float32 problems stay float32 (explicit dtype)
    rows = []
    previous = set_quick_compile_tile(8)
    try:
        for dtype in ("float32", "float64"):
            prob = _problem(9, 1000, jnp.dtype(dtype))
            got = {}
            for quick in (8, 0):
                set_quick_compile_tile(quick)
                plan = plan_segments(prob, key=jax.random.key(0), tile=8)
                got[quick] = jax.tree_util.tree_map(np.asarray, plan)
            a, b = got[8], got[0]
            coeff = np.any(a.coeffs != b.coeffs, axis=-1)
            peak = a.peak_acceleration != b.peak_acceleration
            both = a.feasible & b.feasible
            rel = np.abs(a.peak_acceleration - b.peak_acceleration) / np.maximum(
                np.abs(b.peak_acceleration), np.finfo(np.float64).tiny)
            rows.append({
                "dtype": dtype, "count": int(a.feasible.size),
                "coeffs_differ": int(coeff.sum()), "peaks_differ": int(peak.sum()),
                "any_differ": int((coeff | peak).sum()),
                "peak_rel_diff_max": float(rel[both].max()) if both.any() else 0.0,
                "verdicts_differ": int((a.feasible != b.feasible).sum()),
                "feasible": [int(a.feasible.sum()), int(b.feasible.sum())],
            })  # fmt: skip
    finally:
        set_quick_compile_tile(previous)
    return rows


def main():
    import jax

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=4)
    args = parser.parse_args()
    first = []
    for i in range(args.pairs):
        for quick in ((8, 0) if i % 2 == 0 else (0, 8)):
            first.append(_fresh(quick))
            print("first call", first[-1], flush=True)
    timed = calls()
    print("calls", timed, flush=True)
    agree = plans()
    print("plans", agree, flush=True)
    res = {
        "command": f"python bench/quick_compile.py --pairs {args.pairs}",
        "device": f"{jax.devices()[0]} ({os.cpu_count()} cores, {platform.machine()})",
        "jax": jax.__version__,
        "dtype": "float32 (plans: float32 and float64)",
        "first_call": first,
        "calls": timed,
        "plans": agree,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "quick_compile.json").write_text(json.dumps(res, indent=2) + "\n")

    def med(q, field):
        import numpy as np

        return float(np.median([f[field] for f in first if f["quick_tile"] == q]))

    lines = [f"`{res['command']}`: {res['device']}, jax {res['jax']}, defaults.", "",
             "First call, 10 segments in a fresh process (median of the processes; range):",
             "", "| setting | first call s | CPU s | peak RSS GB |", "|---|---:|---:|---:|"]
    for q, name in ((8, "quick (8, default)"), (0, "none (0)")):
        walls = [f["first_call_s"] for f in first if f["quick_tile"] == q]
        lines.append(f"| {name} | {med(q, 'first_call_s'):.2f} ({min(walls):.2f}-{max(walls):.2f})"
                     f" | {med(q, 'cpu_s'):.1f} | {med(q, 'peak_rss_gb'):.2f} |")  # fmt: skip
    lines += ["", "Milliseconds per call (median of 5 interleaved blocks of 10 calls, float32):",
              "", "| segments | tile | quick (8) | none (0) | ratio |",
              "|---:|---:|---:|---:|---:|"]
    for row in timed:
        q, n = row["ms"]["8"], row["ms"]["0"]
        tile = 1 if row["batch"] == 1 else 8
        lines.append(f"| {row['batch']} | {tile} | {q:.2f} | {n:.2f} | {q / n:.2f} |")
    lines += ["", "Plans of `reference.random_problems(9, 1000)`, tiles of 8, quick against none:",
              "", "| dtype | rows differing (coeffs or peak) | coeffs | peaks |"
              " peak rel. diff max | verdicts differ |", "|---|---:|---:|---:|---:|---:|"]
    for row in agree:
        lines.append(f"| {row['dtype']} | {row['any_differ']} | {row['coeffs_differ']} | "
                     f"{row['peaks_differ']} | {row['peak_rel_diff_max']:.2g} | "
                     f"{row['verdicts_differ']} |")  # fmt: skip
    (RESULTS / "quick_compile.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
