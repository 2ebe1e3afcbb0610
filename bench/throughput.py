"""Throughput of the segment planner against peers, and the fraction of the machine it uses.

One command (from the repository root):

    python bench/throughput.py            # full run (about 10 minutes on a 2-core CPU)
    python bench/throughput.py --quick    # CI-size run (batches up to 1,000, few peer segments)

Writes bench/results/throughput[_quick].json and bench/results/throughput[_quick].md.

What is measured, all in one run on one machine (so peers are compared as ratios):

* jaxqpso.plan_segments at its defaults (degree 8, 4 subdivisions, 16 particles, 20
  iterations, refinement on: the settings that meet the LP-gap targets; the swarm-only row
  keeps the same budget without the refinement) in float32 and float64,
  segments/s against batch size (fastest of `--repeats` timed calls), compile time separately
  (the first call's time less that: tracing and compilation; about 0 where a batch size pads
  to a tile count already compiled),
  `block_until_ready`, and the peak resident memory of the worker process after each batch
  size (sizes run in increasing order in one subprocess per dtype, so it is the peak so far).
  The workload is `jaxqpso.reference.random_problems(0, 2000)` tiled to the batch size.
* peers, float32 where they are JAX: (1) `bench/numpy_iqpso.py`, the same swarm and budget in
  NumPy, one segment at a time; (2) evosax's PSO (`evosax.algorithms.PSO`) driven through the
  planner's own fitness (violation as a penalty, positions clipped to the box), vmapped over the
  batch, same particles and iterations; (3) scipy HiGHS solving the exact linear programme
  (`reference.hull_lp`), one segment at a time; (4) ruckig at the fixed duration
  (`reference.ruckig_fixed_duration`), one at a time, a different objective: its peak |a| is
  reported beside ours.
* accuracy on 300 seeded problems against the exact LP: gap of the certified peak (median,
  p95, max) and feasible problems missed, for the planner with and without refinement and
  for evosax's PSO at the same budget.
* the physical limit: floating-point operations per fitness evaluation and per segment (swarm
  plus refinement, counted from the shapes; `flop_counts`), the machine's dense float32
  matmul rate (2048 x 2048 `jnp.dot`), and the fraction of it the planner reaches.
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

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
DEFAULTS = dict(degree=8, subdivisions=4, num_particles=16, num_iters=20)


def _problems(count, dtype):
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, reference

    base = reference.random_problems(0, min(count, 2000))
    reps = -(-count // len(base["duration"]))
    return SegmentProblem(
        *(jnp.asarray(np.tile(base[f], reps)[:count], dtype) for f in reference.FIELDS)
    )


def _versions():
    import jax
    import jaxlib

    return dict(
        jax=jax.__version__,
        jaxlib=jaxlib.__version__,
        python=platform.python_version(),
        device=str(jax.devices()[0].device_kind),
        platform=jax.devices()[0].platform,
        cpu_count=os.cpu_count(),
        machine=platform.processor() or platform.machine(),
    )


# ------------------------------------------------------------------------------------ worker


def worker(dtype_name, sizes, repeats, refine):
    """Time plan_segments for each batch size in this process; one JSON line per size."""
    import jax

    if dtype_name == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import _segment, plan_segments

    dtype = getattr(jnp, dtype_name)
    key = jax.random.key(0)
    for size in sizes:
        prob = _problems(size, dtype)

        def plan(prob=prob):
            out = plan_segments(prob, key=key, refine=refine, check=False, **DEFAULTS)
            return jax.block_until_ready(out)

        first_s = _timed(plan)  # tracing and compilation (or a compilation-cache hit) + a run
        runs = [_timed(plan) for _ in range(repeats)]
        run_s = min(runs)
        compile_s = max(first_s - run_s, 0.0)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print(
            json.dumps(
                dict(
                    method="jaxqpso" if refine else "jaxqpso (swarm only, refine=False)",
                    dtype=dtype_name,
                    batch_size=size,
                    padded_batch=_segment.padded_size(size, 512),
                    compile_s=compile_s,
                    run_s=run_s,
                    runs_s=runs,
                    segments_per_s=size / run_s,
                    peak_rss_mib=rss,
                )
            ),
            flush=True,
        )


def _run_worker(dtype, sizes, repeats, refine=True):
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        dtype,
        "--sizes",
        ",".join(map(str, sizes)),
        "--repeats",
        str(repeats),
    ]
    if not refine:
        cmd.append("--no-refine")
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


# ------------------------------------------------------------------------------------ peers


def matmul_rate(n=2048, repeats=5):
    """Dense float32 matmul rate of this machine in flop/s (best of `repeats`)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(jnp.dot)
    jax.block_until_ready(f(a, b))
    best = min(_timed(lambda: jax.block_until_ready(f(a, b))) for _ in range(repeats))
    return 2.0 * n**3 / best


def _timed(fn):
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def flop_counts(degree=8, subdivisions=4, num_particles=16, num_iters=20, refine=True):
    """Floating-point operations per fitness evaluation and per segment, counted from the shapes.

    A multiply-add counts 2, a compare, abs, max or select 1, a divide or sqrt 1. Fitness:
    h = h0 + M z (2 R d), b = bp + N z (2 (n+1) d), the tie-break sqrt(b'Gb) (2 (n+1)^2 + 1),
    the peak over the R_a acceleration rows (2 R_a) and the violation max(|h| c - 1, 0) over R
    rows (4 R). Swarm update per particle and coordinate about 20 (attractor, step, log,
    re-draw, bests). Refinement per Newton step, with R rows, d + 1 = k unknowns and R_a
    objective rows: u = M z and the candidate's slacks (2 R d + 6 R + 4 R_a), inverses and
    weights (about 12 R + 8 R_a), the reductions M' r, M' e and the d (d + 1) / 2 Hessian
    entries (2 R (2 d + d (d + 1) / 2)), the Cholesky solve (k^3 / 3 + 2 k^2).
    """
    n, s = degree, subdivisions
    d = n - 3
    r_a, r_v, r_j = s * (n + 1), s * (n + 2), s * n
    rows = r_a + r_v + r_j
    fitness = 2 * rows * d + 2 * (n + 1) * d + 2 * (n + 1) ** 2 + 1 + 2 * r_a + 4 * rows
    evaluations = num_particles * (num_iters + 1)
    swarm = evaluations * fitness + num_iters * num_particles * d * 20
    k = d + 1
    newton = (
        2 * rows * d
        + 6 * rows
        + 4 * r_a
        + 12 * rows
        + 8 * r_a
        + 2 * rows * (2 * d + d * (d + 1) // 2)
        + k**3 / 3
        + 2 * k**2
    )
    from jaxqpso._refine import Refinement

    settings = Refinement()
    steps = (settings.stages + settings.phase1_stages) * settings.newton_steps
    refinement = steps * newton if refine else 0
    return dict(
        rows=rows,
        free_coefficients=d,
        fitness_evaluation=fitness,
        evaluations_per_segment=evaluations,
        swarm_per_segment=swarm,
        newton_step=newton,
        newton_steps=steps,
        refinement_per_segment=refinement,
        per_segment=swarm + refinement,
    )


def _model(problems):
    """Normalised model data of the planner for a batch (the peers use the same fitness)."""
    import numpy as np

    from jaxqpso import _bernstein as bz
    from jaxqpso import _segment

    n, s = DEFAULTS["degree"], DEFAULTS["subdivisions"]
    lay = _segment._layout(n, s)
    m = _segment._normalised_model(problems, n, s, problems.duration.dtype)
    layout = dict(
        hull=lay.rows @ lay.null,
        null=lay.null,
        acc=lay.kind == 0,
        gram=bz.gram_matrix(n),
        radius=lay.z_radius,
        tie_break=1e-4,
    )
    return m, layout, np


def numpy_peer(problems, count):
    import numpy as np

    sys.path.insert(0, str(ROOT / "bench"))
    from numpy_iqpso import iqpso_segment

    m, lay, _ = _model(problems)
    segs = [
        dict(
            h0=np.asarray(m.h0[i], np.float64),
            bp=np.asarray(m.bp[i], np.float64),
            inv_limit=np.asarray(m.inv_limit[i], np.float64),
        )
        for i in range(count)
    ]
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for seg in segs:
        iqpso_segment(seg, lay, rng, DEFAULTS["num_particles"], DEFAULTS["num_iters"])
    elapsed = time.perf_counter() - start
    return dict(
        method="numpy IQPSO (one segment at a time)",
        batch_size=count,
        segments_per_s=count / elapsed,
        run_s=elapsed,
    )


def evosax_peer(problems, key):
    """evosax PSO, vmapped over the batch, through the planner's fitness; returns plans' z."""
    import jax
    import jax.numpy as jnp
    from evosax.algorithms import PSO

    m, lay, np = _model(problems)
    dtype = problems.duration.dtype
    hull = jnp.asarray(lay["hull"], dtype)
    null = jnp.asarray(lay["null"], dtype)
    gram = jnp.asarray(lay["gram"], dtype)
    acc = jnp.asarray(lay["acc"])
    radius = jnp.asarray(lay["radius"], dtype)
    pop, iters = DEFAULTS["num_particles"], DEFAULTS["num_iters"]

    def fitness(z, h0, bp, inv_limit):
        h = h0 + hull @ z
        b = bp + null @ z
        f = jnp.max(jnp.where(acc, jnp.abs(h), 0.0)) + 1e-4 * jnp.sqrt(b @ gram @ b)
        v = jnp.max(jnp.maximum(jnp.abs(h) * inv_limit - 1.0, 0.0))
        return f, v

    def one(k, h0, bp, inv_limit):
        es = PSO(population_size=pop, solution=jnp.zeros(radius.shape, dtype))
        params = es.default_params
        k0, k1 = jax.random.split(k)
        x0 = jax.random.uniform(k0, (pop,) + radius.shape, dtype, -radius, radius)
        x0 = x0.at[0].set(0.0)  # the planner's warm start

        def penalised(x):
            f, v = jax.vmap(fitness, in_axes=(0, None, None, None))(x, h0, bp, inv_limit)
            return f + 100.0 * v, f, v

        fit0, _, _ = penalised(x0)
        state = es.init(k1, x0, fit0, params)

        def body(state, kk):
            ka, kt = jax.random.split(kk)
            x, state = es.ask(ka, state, params)
            x = jnp.clip(x, -radius, radius)
            fit, _, _ = penalised(x)
            state, _ = es.tell(kt, x, fit, state, params)
            return state, None

        state, _ = jax.lax.scan(body, state, jax.random.split(k, iters))
        return jnp.clip(state.best_solution, -radius, radius)

    keys = jax.random.split(key, problems.duration.shape[0])
    run = jax.jit(jax.vmap(one))
    args = (keys, m.h0, m.bp, m.inv_limit)
    start = time.perf_counter()
    jax.block_until_ready(run(*args))
    first = time.perf_counter() - start
    start = time.perf_counter()
    z = jax.block_until_ready(run(*args))
    run_s = time.perf_counter() - start
    b = m.bp + z @ null.T
    h = m.h0 + z @ hull.T
    peak = jnp.max(jnp.where(acc, jnp.abs(h), 0.0), axis=-1) * m.scale
    viol = jnp.max(jnp.maximum(jnp.abs(h) * m.inv_limit - 1.0, 0.0), axis=-1)
    del b
    return dict(compile_s=first - run_s, run_s=run_s), np.asarray(peak), np.asarray(viol) <= 0


def _gap_stats(peak, feasible, lp_peak, lp_feasible):
    import numpy as np

    gap = (np.asarray(peak, np.float64) - lp_peak)[lp_feasible] / lp_peak[lp_feasible]
    ok = np.asarray(feasible)[lp_feasible]
    g = gap[ok]
    return dict(
        missed_feasible=int(np.sum(~ok)),
        gap_median=float(np.median(g)) if g.size else None,
        gap_p95=float(np.percentile(g, 95)) if g.size else None,
        gap_max=float(g.max()) if g.size else None,
    )


def accuracy_and_serial_peers(count):
    """HiGHS and ruckig one at a time on `count` problems; accuracy of planner and evosax."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import plan_segments, reference

    ps = reference.random_problems(0, count)
    rows = [{f: float(ps[f][i]) for f in reference.FIELDS} for i in range(count)]
    start = time.perf_counter()
    lps = [reference.hull_lp(r, DEFAULTS["degree"], DEFAULTS["subdivisions"]) for r in rows]
    highs_s = time.perf_counter() - start
    start = time.perf_counter()
    ruck = [reference.ruckig_fixed_duration(r, num_samples=2) for r in rows]
    ruckig_s = time.perf_counter() - start
    lp_feasible = np.array([s.status == "optimal" for s in lps])
    lp_peak = np.array([s.peak_acceleration for s in lps])
    prob = _problems(count, jnp.float32)
    key = jax.random.key(0)
    out = dict(count=count)
    for label, refine in (("jaxqpso", True), ("jaxqpso (swarm only, refine=False)", False)):
        plan = plan_segments(prob, key=key, refine=refine, check=False, **DEFAULTS)
        out[label] = _gap_stats(plan.peak_bound, plan.feasible, lp_peak, lp_feasible)
        if refine:
            ours = np.asarray(plan.peak_acceleration, np.float64)
            feas = np.asarray(plan.feasible)
    timing, peak, feas_e = evosax_peer(prob, key)
    out["evosax PSO"] = _gap_stats(peak, feas_e, lp_peak, lp_feasible)
    exact = np.array([r.exact_duration for r in ruck])
    ruckig_peak = np.array([r.peak_acceleration for r in ruck])
    both = exact & feas
    ratio = ruckig_peak[both] / ours[both]
    peers = [
        dict(
            method="scipy HiGHS exact LP (one segment at a time)",
            batch_size=count,
            segments_per_s=count / highs_s,
            run_s=highs_s,
        ),
        dict(
            method="ruckig fixed duration (one segment at a time)",
            batch_size=count,
            segments_per_s=count / ruckig_s,
            run_s=ruckig_s,
            peak_acceleration_ratio_ruckig_to_ours=dict(
                median=float(np.median(ratio)),
                p5=float(np.percentile(ratio, 5)),
                p95=float(np.percentile(ratio, 95)),
                count=int(both.sum()),
            ),
        ),
    ]
    return out, peers


# ------------------------------------------------------------------------------------ main


def _fmt(x, digits=3):
    if x is None:
        return "-"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def markdown(res):
    lines = [
        f"# Throughput ({'quick' if res['quick'] else 'full'} run)",
        "",
        f"Device: {res['info']['platform']} {res['info']['device']} "
        f"({res['info']['cpu_count']} cores), jax {res['info']['jax']}, jaxlib "
        f"{res['info']['jaxlib']}. Settings: {res['settings']}. Command: "
        f"`python bench/throughput.py{' --quick' if res['quick'] else ''}`.",
        "",
        "| method | dtype | batch | segments/s | compile s | peak RSS MiB |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in res["planner"]:
        lines.append(
            f"| {r['method']} | {r['dtype']} | {r['batch_size']:,} | {_fmt(r['segments_per_s'])}"
            f" | {_fmt(r['compile_s'])} | {_fmt(r['peak_rss_mib'])} |"
        )
    ref = res["reference_rate"]
    swarm = res["swarm_only_rate"]
    lines += [
        "",
        f"Peers (ratios against jaxqpso float32 at batch {ref['batch_size']:,}: "
        f"{_fmt(ref['segments_per_s'])} segments/s with refinement, "
        f"{_fmt(swarm['segments_per_s'])} swarm only):",
        "",
        "| peer | batch | segments/s | jaxqpso / peer | jaxqpso swarm only / peer |",
        "|---|---:|---:|---:|---:|",
    ]
    for p in res["peers"]:
        lines.append(
            f"| {p['method']} | {p['batch_size']:,} | {_fmt(p['segments_per_s'])} | "
            f"{_fmt(ref['segments_per_s'] / p['segments_per_s'])} | "
            f"{_fmt(swarm['segments_per_s'] / p['segments_per_s'])} |"
        )
    acc = res["accuracy"]
    lines += [
        "",
        f"Accuracy on {acc['count']} seeded problems against the exact LP (float32, "
        "gap of the certified peak among found-feasible):",
        "",
        "| method | missed feasible | gap median | gap p95 | gap max |",
        "|---|---:|---:|---:|---:|",
    ]
    for k, v in acc.items():
        if isinstance(v, dict):
            lines.append(
                f"| {k} | {v['missed_feasible']} | {_fmt(v['gap_median'])} | "
                f"{_fmt(v['gap_p95'])} | {_fmt(v['gap_max'])} |"
            )
    rk = next(p for p in res["peers"] if p["method"].startswith("ruckig"))
    r = rk["peak_acceleration_ratio_ruckig_to_ours"]
    lines += [
        "",
        f"ruckig's peak |a| / ours (both exact and feasible, {r['count']} problems): "
        f"median {r['median']:.3f}, p5 {r['p5']:.3f}, p95 {r['p95']:.3f}.",
        "",
    ]
    lim = res["limit"]
    lines += [
        f"Physical limit: {lim['flops']['fitness_evaluation']} flop per fitness evaluation, "
        f"{_fmt(lim['flops']['per_segment'] / 1e6)} Mflop per segment (swarm "
        f"{_fmt(lim['flops']['swarm_per_segment'] / 1e6)}, refinement "
        f"{_fmt(lim['flops']['refinement_per_segment'] / 1e6)}); dense float32 matmul "
        f"{_fmt(lim['matmul_flops'] / 1e9)} Gflop/s; the planner reaches "
        f"{_fmt(lim['achieved_flops'] / 1e9)} Gflop/s = {100 * lim['fraction']:.2g} % of it.",
        "",
    ]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--worker")
    ap.add_argument("--sizes")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-refine", action="store_true")
    args = ap.parse_args()
    if args.worker:
        worker(
            args.worker, [int(s) for s in args.sizes.split(",")], args.repeats, not args.no_refine
        )
        return
    import jax
    import jax.numpy as jnp

    quick = args.quick
    sizes32 = [1, 10, 100, 1000] if quick else [1, 10, 100, 1000, 10_000, 100_000]
    sizes64 = [1, 100] if quick else [1, 100, 1000, 10_000]
    ref_batch = 1000 if quick else 10_000
    planner = _run_worker("float32", sizes32, 2)
    planner += _run_worker("float64", sizes64, 1)
    planner += _run_worker("float32", [ref_batch], 2, refine=False)
    info = _versions()
    mm = matmul_rate()
    count = 50 if quick else 300
    accuracy, peers = accuracy_and_serial_peers(count)
    peers.insert(0, numpy_peer(_problems(20 if quick else 50, jnp.float32), 20 if quick else 50))
    evo_timing, _, _ = evosax_peer(_problems(ref_batch, jnp.float32), jax.random.key(1))
    peers.insert(
        1,
        dict(
            method="evosax PSO (vmapped, same fitness and budget)",
            batch_size=ref_batch,
            segments_per_s=ref_batch / evo_timing["run_s"],
            **evo_timing,
        ),
    )
    ref = next(
        r
        for r in planner
        if r["dtype"] == "float32" and r["batch_size"] == ref_batch and r["method"] == "jaxqpso"
    )
    swarm = next(r for r in planner if r["method"] != "jaxqpso")
    flops = flop_counts(**DEFAULTS)
    achieved = flops["per_segment"] * ref["segments_per_s"]
    res = dict(
        quick=quick,
        info=info,
        settings=dict(DEFAULTS, refine=True, tie_break=1e-4, method="iqpso", tile=512),
        workload="jaxqpso.reference.random_problems(0, 2000) tiled to the batch size",
        planner=planner,
        reference_rate=dict(batch_size=ref_batch, segments_per_s=ref["segments_per_s"]),
        swarm_only_rate=dict(batch_size=ref_batch, segments_per_s=swarm["segments_per_s"]),
        peers=peers,
        accuracy=accuracy,
        limit=dict(flops=flops, matmul_flops=mm, achieved_flops=achieved, fraction=achieved / mm),
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "throughput_quick" if quick else "throughput"
    (RESULTS / f"{stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    (RESULTS / f"{stem}.md").write_text(markdown(res))
    print(markdown(res))


if __name__ == "__main__":
    main()
