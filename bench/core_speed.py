"""Speed of the planner core: throughput per solver mode, peers, compile time, memory, latency.

Each measurement runs in a fresh process (compile time and peak RSS are per process):

* throughput: `plan_segments` on `--batch` seeded random problems (default 10,000), float32,
  default settings, per solver mode; the best of 3 timed calls after a warm-up call;
* ruckig at the fixed duration, one segment at a time from Python floats (numpy scalars make
  its binding ~100x slower), in the same run;
* first call in a fresh process on 10 segments (compile + run), at the default degree and at
  degree 12, with the process's peak RSS; the better of 2 processes;
* one segment per call after warm-up (median of 50 calls, the key made once like the
  problem); the best of 3 processes; beside it, in the same process and interleaved, the
  median of 50 calls that make a fresh key each, and of 50 calls in a tile of 8;
* `jax.grad` of the summed certified peak over 1,000 plans (float64, solver="exact") against
  planning them inside the same kind of jit (best of 3 each; both jits compile with
  `cpu_compiler_options()`, the planner inside them), and against planning them by a direct
  call (the CPU tile programmes, `_segment._cpu_options`).

Usage: python bench/core_speed.py [--batch 10000] [--baseline REV]
Writes bench/results/core_speed.json and core_speed.md. With `--baseline REV` the throughput,
first-call and latency tasks also run on that git revision of this repository (exported with
`git archive`, imported through PYTHONPATH) in the same run, since this machine's speed varies
from day to day by more than most changes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _problem(seed, count, dtype):
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, reference

    ps = reference.random_problems(seed, count)
    return SegmentProblem(*(jnp.asarray(ps[k], dtype) for k in reference.FIELDS)), ps


def _best(fn, repeats=3):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def task_throughput(mode, batch):
    import jax
    import jax.numpy as jnp

    from jaxqpso import plan_segments

    prob, _ = _problem(1, batch, jnp.float32)

    def run():
        jax.block_until_ready(plan_segments(prob, key=jax.random.key(0), solver=mode))

    start = time.perf_counter()
    run()
    first = time.perf_counter() - start
    best = _best(run)
    return {
        "mode": mode,
        "batch": batch,
        "segments_per_s": batch / best,
        "run_s": best,
        "first_call_s": first,
    }


def task_ruckig(batch):
    from jaxqpso import reference

    _, ps = _problem(1, batch, "float32")
    rows = [{k: float(ps[k][i]) for k in reference.FIELDS} for i in range(batch)]
    start = time.perf_counter()
    for r in rows:
        reference._ruckig_calculate(r, r["duration"])
    run = time.perf_counter() - start
    return {"segments_per_s": batch / run, "run_s": run, "batch": batch}


def task_first_call(degree):
    import jax
    import jax.numpy as jnp

    from jaxqpso import plan_segments

    prob, _ = _problem(2, 10, jnp.float32)
    start = time.perf_counter()
    jax.block_until_ready(plan_segments(prob, key=jax.random.key(0), degree=degree))
    first = time.perf_counter() - start
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    return {"degree": degree, "first_call_s": first, "peak_rss_gb": rss}


def task_latency():
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, plan_segments

    p = SegmentProblem(
        *(jnp.float32(v) for v in (0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 1.3, 2.0, 6.0, 60.0))
    )
    # The key is an input like the problem, made once: `jax.random.key(0)` in every call
    # adds its own dispatch and, measured in the same process, the "fresh_key" figure. The
    # default tile, and a tile of 8 for comparison: their calls interleaved in one process,
    # since this machine's speed drifts within minutes.
    key = jax.random.key(0)
    calls = {
        "default": lambda q: plan_segments(q, key=key),
        "fresh_key": lambda q: plan_segments(q, key=jax.random.key(0)),
        "tile8": lambda q: plan_segments(q, key=key, tile=8),
    }
    for call in calls.values():
        jax.block_until_ready(call(p))
    times = {name: [] for name in calls}
    for i in range(50):
        q = p._replace(p1=jnp.float32(1.0 + 1e-3 * i))
        for name, call in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(call(q))
            times[name].append(time.perf_counter() - start)
    return {
        "one_segment_ms_median": 1e3 * float(np.median(times["default"])),
        "one_segment_fresh_key_ms_median": 1e3 * float(np.median(times["fresh_key"])),
        "one_segment_tile8_ms_median": 1e3 * float(np.median(times["tile8"])),
    }


def task_gradient(batch):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from jaxqpso import cpu_compiler_options, plan_segments

    prob, _ = _problem(3, batch, jnp.float64)
    options = cpu_compiler_options()  # as README advises for a caller's jit on the CPU

    def peak(p1):
        return plan_segments(
            prob._replace(p1=p1), key=jax.random.key(0), solver="exact", check=False
        ).peak_acceleration

    plan = jax.jit(peak, compiler_options=options)
    grad = jax.jit(jax.grad(lambda p1: peak(p1).sum()), compiler_options=options)
    jax.block_until_ready(plan(prob.p1))
    jax.block_until_ready(grad(prob.p1))
    t_plan = _best(lambda: jax.block_until_ready(plan(prob.p1)))
    t_grad = _best(lambda: jax.block_until_ready(grad(prob.p1)))
    # The same plans by a direct call (the CPU tile programmes, `_segment._cpu_options`),
    # where `plan` compiles them inside its jit, as `grad` does.
    def direct():
        return jax.block_until_ready(plan_segments(
            prob, key=jax.random.key(0), solver="exact", check=False).peak_acceleration)

    direct()
    t_direct = _best(direct)
    return {"batch": batch, "plan_s": t_plan, "grad_s": t_grad, "ratio": t_grad / t_plan,
            "plan_direct_s": t_direct, "ratio_direct": t_grad / t_direct}


def _sub(name, *args, tree=None):
    """One task in a fresh process; with `tree`, importing jaxqpso from that source tree."""
    cmd = [sys.executable, __file__, "--task", name, *map(str, args)]
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", ""))
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([tree, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    print(name, args, "baseline" if tree else "", rec, flush=True)
    return rec


def _export(commit: str, folder: str) -> str:
    """`commit` (a git revision of this repository) exported into `folder`; its full hash."""
    root = Path(__file__).resolve().parent.parent
    full = subprocess.run(["git", "-C", str(root), "rev-parse", commit], capture_output=True,
                          text=True, check=True).stdout.strip()  # fmt: skip
    archive = subprocess.run(["git", "-C", str(root), "archive", full], capture_output=True,
                             check=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
    return full


def _alternating(trees: dict, name: str, *args, repeats: int = 1, best=min, field=None):
    """`name` run `repeats` times per tree, the trees taking turns (so that a slow spell of the
    machine falls on both alike); per tree the best record by `field`."""
    runs = {label: [] for label in trees}
    for _ in range(repeats):
        for label, tree in trees.items():
            runs[label].append(_sub(name, *args, tree=tree))
    return {label: best(recs, key=lambda r: r[field]) for label, recs in runs.items()}


MODES = ("exact", "swarm+exact", "swarm")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--task", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--out", default="core_speed")
    ap.add_argument("--baseline", help="a git revision to measure alongside (throughput, "
                    "first calls, latency)")  # fmt: skip
    args = ap.parse_args()
    if args.task:
        name, *rest = args.task
        fn = globals()[f"task_{name}"]
        conv = [int(v) if v.isdigit() else v for v in rest]
        print(json.dumps(fn(*conv)))
        return
    import jax
    import jaxlib

    res = {
        "command": "python bench/core_speed.py " + " ".join(sys.argv[1:]),
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "dtype": "float32 (gradient: float64)",
    }
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        trees = {"this": None}
        if args.baseline:
            trees["baseline"] = folder
            res["baseline"] = {"commit": _export(args.baseline, folder)}
        per = {label: {"throughput": [], "first_call": []} for label in trees}
        for m in MODES:
            got = _alternating(trees, "throughput", m, args.batch, best=max,
                               field="segments_per_s")  # fmt: skip
            for label, rec in got.items():
                per[label]["throughput"].append(rec)
        for d in (10, 12):
            got = _alternating(trees, "first_call", d, repeats=2, field="first_call_s")
            for label, rec in got.items():
                per[label]["first_call"].append(rec)
        got = _alternating(trees, "latency", repeats=3, field="one_segment_ms_median")
        for label, rec in got.items():
            per[label]["latency"] = rec
    res.update(per["this"])
    if args.baseline:
        res["baseline"].update(per["baseline"])
    res["ruckig_fixed_duration"] = _sub("ruckig", args.batch)
    res["gradient"] = _sub("gradient", 1000)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.out}.json").write_text(json.dumps(res, indent=2) + "\n")
    rk = res["ruckig_fixed_duration"]["segments_per_s"]
    lines = [
        f"Device: {res['device']} ({res['cpu_count']} cores), jax {res['jax']}, float32.",
        "",
        "| solver | segments/s | / ruckig fixed duration |",
        "|---|---|---|",
    ]
    for t in res["throughput"]:
        lines.append(
            f"| {t['mode']} | {t['segments_per_s']:,.0f} | {t['segments_per_s'] / rk:.3f} |"
        )
    lines.append(f"| ruckig, fixed duration, one at a time | {rk:,.0f} | 1 |")
    lines += ["", "| first call, 10 segments | s | peak RSS GB |", "|---|---|---|"]
    for f in res["first_call"]:
        lines.append(f"| degree {f['degree']} | {f['first_call_s']:.1f} | {f['peak_rss_gb']:.2f} |")
    lines += [
        "",
        f"One segment per call: {res['latency']['one_segment_ms_median']:.2f} ms (median; "
        f"the same process, with a fresh key per call: "
        f"{res['latency']['one_segment_fresh_key_ms_median']:.2f} ms, in a tile of 8: "
        f"{res['latency']['one_segment_tile8_ms_median']:.2f} ms).",
        f"Gradient over 1,000 plans (float64): {res['gradient']['ratio']:.2f} x planning them "
        f"inside the same jit ({res['gradient']['ratio_direct']:.2f} x a direct call's plans).",
    ]
    if args.baseline:
        base = res["baseline"]
        lines += [
            "",
            f"Baseline measured in the same run: commit {base['commit'][:7]}.",
            "",
            "| | baseline | this tree |",
            "|---|---|---|",
        ]
        for b, t in zip(base["throughput"], res["throughput"], strict=True):
            lines.append(f"| {t['mode']}, segments/s | {b['segments_per_s']:,.0f} | "
                         f"{t['segments_per_s']:,.0f} |")  # fmt: skip
        for b, t in zip(base["first_call"], res["first_call"], strict=True):
            lines.append(f"| first call, degree {t['degree']}, s | {b['first_call_s']:.1f} | "
                         f"{t['first_call_s']:.1f} |")  # fmt: skip
        lines.append(f"| one segment per call, ms | "
                     f"{base['latency']['one_segment_ms_median']:.2f} | "
                     f"{res['latency']['one_segment_ms_median']:.2f} |")  # fmt: skip
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
