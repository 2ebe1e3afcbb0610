"""Time-optimal and synchronised planning (`minimum_duration`) against ruckig.

* Single segments: seeded random problems (`reference.random_problems`, the duration ignored),
  float64, default degree: the shortest certified duration over ruckig's jerk-limited
  time-optimal T* (median, p95, max; below T* would be a false claim), the count with no
  duration found, and every plan through the independent float64 dense check (10,001 points).
* Table 1 (paper): the shortest duration in our model against ruckig's 5.238 s.
* Synchronised 6-DoF motions (`axis=1`): random motions of 6 joints (rest to rest, and with
  the random boundary states of `random_problems` with zero boundary accelerations), against
  ruckig's time synchronisation of the same 6 joints: duration ratio, and per joint the peak
  |a| and peak |jerk| ratios (ours / ruckig's, ruckig's peaks from its profile pieces).
* Cost: `minimum_duration` against one `plan_segments` call at the default settings on the same
  batch (float32), both warm (after a first call), best of 2.

Usage: python bench/min_duration.py [--count 1000] [--motions 200] [--batch 2000]
Writes bench/results/min_duration.json and min_duration.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _problem(rows, dtype):
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, reference

    return SegmentProblem(
        *(
            jnp.asarray(rows[f] if f != "duration" else np.ones_like(rows["p0"]), dtype)
            for f in reference.FIELDS
        )
    )


def _stats(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(np.max(x)),
        "min": float(np.min(x)),
    }


def single(count):
    import jax
    import jax.numpy as jnp

    from jaxqpso import minimum_duration, reference

    ps = reference.random_problems(5, count)
    res = minimum_duration(_problem(ps, jnp.float64), key=jax.random.key(0))
    t = res.duration
    finite = np.isfinite(t)
    dense = 0
    for i in np.flatnonzero(finite):
        row = {f: float(ps[f][i]) for f in reference.FIELDS}
        row["duration"] = float(t[i])
        chk = reference.dense_check(row, res.plan.coeffs[i], 10001)
        dense += int(chk.max_violation > 1e-9 or chk.boundary_error > 1e-9)
    ratio = t / ps.t_opt
    return {
        "count": count,
        "no_duration": int((~finite).sum()),
        "plans_not_feasible": int((finite & ~res.plan.feasible).sum()),
        "dense_check_failures": dense,
        "below_time_optimal": int((ratio < 1 - 1e-9).sum()),
        "ratio_to_ruckig": _stats(ratio),
        "steps": res.steps,
    }


def table1():
    import jax

    from jaxqpso import SegmentProblem, minimum_duration, reference

    row = dict(
        p0=100.0,
        v0=300.0,
        a0=-350.0,
        p1=-800.0,
        v1=-50.0,
        a1=0.0,
        vmax=800.0,
        amax=400.0,
        jmax=200.0,
    )
    res = minimum_duration(
        SegmentProblem(*(row.get(f, 1.0) for f in reference.FIELDS)), key=jax.random.key(0)
    )
    return {
        "duration": float(res.duration),
        "ruckig": reference.time_optimal_duration(row),
        "peak_acceleration": float(res.plan.peak_acceleration),
        "feasible": bool(res.plan.feasible),
    }


def _ruckig_sync(rows, m):
    import ruckig

    dofs = 6
    inp = ruckig.InputParameter(dofs)
    get = {f: [float(rows[f][m, j]) for j in range(dofs)] for f in rows}
    inp.current_position, inp.current_velocity = get["p0"], get["v0"]
    inp.current_acceleration = get["a0"]
    inp.target_position, inp.target_velocity = get["p1"], get["v1"]
    inp.target_acceleration = get["a1"]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = get["vmax"], get["amax"], get["jmax"]
    traj = ruckig.Trajectory(dofs)
    result = ruckig.Ruckig(dofs).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        return None
    peaks_a, peaks_j = [], []
    for j in range(dofs):
        prof = traj.profiles[0][j]
        accs = list(prof.a) + [a for part in (prof.brake, prof.accel) for a in part.a]
        jerks = [jj for jj, dt in zip(prof.j, prof.t, strict=True) if dt > 0.0]
        for part in (prof.brake, prof.accel):
            jerks += [jj for jj, dt in zip(part.j, part.t, strict=True) if dt > 0.0]
        peaks_a.append(max(abs(a) for a in accs))
        peaks_j.append(max((abs(x) for x in jerks), default=0.0))
    return float(traj.duration), np.array(peaks_a), np.array(peaks_j)


def synchronised(motions, rest):
    import jax
    import jax.numpy as jnp

    from jaxqpso import minimum_duration, reference

    ps = reference.random_problems(6 if rest else 7, 6 * motions)
    rows = {f: ps[f].reshape(motions, 6).copy() for f in reference.FIELDS}
    for f in ("a0", "a1") + (("v0", "v1") if rest else ()):
        rows[f][:] = 0.0
    res = minimum_duration(_problem(rows, jnp.float64), key=jax.random.key(0), axis=1)
    own = minimum_duration(_problem(rows, jnp.float64), key=jax.random.key(0))
    dur, ra, rj = [], [], []
    for m in range(motions):
        peer = _ruckig_sync(rows, m)
        if peer is None or not np.isfinite(res.duration[m, 0]):
            continue
        dur.append(res.duration[m, 0] / peer[0])
        moving = peer[1] > 0
        ra += list(np.asarray(res.plan.peak_acceleration[m])[moving] / peer[1][moving])
        moving = peer[2] > 0
        rj += list(np.asarray(res.plan.peak_jerk[m])[moving] / peer[2][moving])
    largest = own.duration.max(axis=1)
    finite = np.isfinite(res.duration[:, 0])
    return {
        "motions": motions,
        "boundary": "rest to rest" if rest else "random v0, v1; a0 = a1 = 0",
        "no_common_duration": int((~finite).sum()),
        "equal_along_axis": bool(np.all(res.duration == res.duration[:, :1])),
        "below_largest_own": int((res.duration[finite, 0] < largest[finite]).sum()),
        "common_over_largest_own": _stats(res.duration[finite, 0] / largest[finite]),
        "all_feasible": bool(np.all(res.plan.feasible[finite])),
        "duration_ratio_to_ruckig": _stats(dur),
        "peak_acceleration_ratio": _stats(ra),
        "peak_jerk_ratio": _stats(rj),
    }


def cost(batch):
    import jax
    import jax.numpy as jnp

    from jaxqpso import minimum_duration, plan_segments, reference

    ps = reference.random_problems(8, batch)
    prob = _problem(ps, jnp.float32)._replace(duration=jnp.asarray(ps["duration"], jnp.float32))

    def best(fn):
        fn()
        times = []
        for _ in range(2):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return min(times)

    plan_s = best(lambda: jax.block_until_ready(plan_segments(prob, key=jax.random.key(0))))
    md_s = best(lambda: minimum_duration(prob, key=jax.random.key(0)))
    return {
        "batch": batch,
        "dtype": "float32",
        "plan_segments_s": plan_s,
        "minimum_duration_s": md_s,
        "ratio": md_s / plan_s,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--motions", type=int, default=200)
    parser.add_argument("--batch", type=int, default=2000)
    parser.add_argument("--md-only", action="store_true", help="rewrite the .md from the .json")
    args = parser.parse_args()
    if args.md_only:
        write_md(json.loads((RESULTS / "min_duration.json").read_text()))
        return
    import jax

    jax.config.update("jax_enable_x64", True)
    import ruckig

    out = {
        "command": f"python bench/min_duration.py --count {args.count} --motions {args.motions} "
        f"--batch {args.batch}",
        "device": f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}",
        "versions": {
            "jax": jax.__version__,
            "ruckig": getattr(ruckig, "__version__", "?"),
            "python": platform.python_version(),
        },
        "degree": 10,
        "single": single(args.count),
        "table1": table1(),
        "sync_rest": synchronised(args.motions, True),
        "sync_states": synchronised(args.motions, False),
        "cost": cost(args.batch),
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "min_duration.json").write_text(json.dumps(out, indent=2) + "\n")
    write_md(out)


def write_md(out):
    """bench/results/min_duration.md from the results (also: `--md-only` from the JSON)."""
    s, t1, c = out["single"], out["table1"], out["cost"]
    lines = [
        "# minimum_duration against ruckig",
        "",
        f"`{out['command']}`; {out['device']}; jax {out['versions']['jax']}, "
        f"ruckig {out['versions']['ruckig']}; degree 10.",
        "",
        f"Single segments (float64, {s['count']} problems): shortest certified duration / "
        f"ruckig T*: median {s['ratio_to_ruckig']['median']:.4f}, p95 "
        f"{s['ratio_to_ruckig']['p95']:.4f}, max {s['ratio_to_ruckig']['max']:.4f}, min "
        f"{s['ratio_to_ruckig']['min']:.4f}; below T*: {s['below_time_optimal']}; no duration "
        f"found: {s['no_duration']}; dense-check failures: {s['dense_check_failures']}; "
        f"planner calls: {s['steps']}.",
        "",
        f"Table 1: {t1['duration']:.4f} s (ruckig {t1['ruckig']:.4f} s, ratio "
        f"{t1['duration'] / t1['ruckig']:.4f}), peak |a| {t1['peak_acceleration']:.2f}.",
        "",
        "| 6-DoF motions | count | no common duration | common / largest own (median, max) "
        "| duration / ruckig (median, p95) | peak a / ruckig (median) | peak jerk / ruckig "
        "(median) |",
        "|---|---|---|---|---|---|---|",
    ]
    for k in ("sync_rest", "sync_states"):
        r = out[k]
        lines.append(
            f"| {r['boundary']} | {r['motions']} | {r['no_common_duration']} | "
            f"{r['common_over_largest_own']['median']:.4f}, "
            f"{r['common_over_largest_own']['max']:.4f} | "
            f"{r['duration_ratio_to_ruckig']['median']:.4f}, "
            f"{r['duration_ratio_to_ruckig']['p95']:.4f} | "
            f"{r['peak_acceleration_ratio']['median']:.3f} | "
            f"{r['peak_jerk_ratio']['median']:.3f} |"
        )
    lines += [
        "",
        "Peak ratios are over all joints: ruckig's synchronised joints keep full-jerk profiles "
        "and wait at cruise velocity, ours minimise the peak |a| at the common duration, so the "
        "joints that do not set the duration move far more gently.",
        "",
        f"Cost (float32, batch {c['batch']}): minimum_duration {c['minimum_duration_s']:.2f} s, "
        f"plan_segments {c['plan_segments_s']:.2f} s, ratio {c['ratio']:.1f}.",
        "",
    ]
    (RESULTS / "min_duration.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
