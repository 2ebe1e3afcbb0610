"""Example 2 of the paper: the Table 1 segment, our plan against exact and baseline trajectories.

The segment (Table 1 read as in the reading notes): p0 = 100, v0 = 300, a0 = -350, p1 = -800,
v1 = -50, a1 = 0, vmax = 800, amax = 400, jmax = 200. The paper does not give the duration; we
take T = 6 as the reference case and sweep T from ruckig's time-optimal duration (5.238) to 3x it.

For every T:

* ours: `plan_segments` (solver "swarm+exact") at degree 8 with 50 swarm iterations for every
  variant (`NUM_ITERS`; the convergence figure follows the swarm that long), and at degree 10
  and degree 3 (the quintic, no free coefficient, solver "swarm") for comparison; also degree 8
  with solver="swarm" (the swarm alone). The committed results/example2.json predates the
  exact solver (it was made with the barrier refinement and the hull certificate);
* `reference.hull_lp` (degree 8 and 10, 4 subdivisions): the exact optimum of the same
  conservative model the planner searches;
* `reference.sampled_lp` (degree 8, 1001 samples): the sampled relaxation, a lower bound on the
  exact degree-8 optimum;
* `reference.continuous_optimum` (1000 intervals): min max|a| over all jerk-limited a(t);
* the quintic (`quintic_coeffs`): its peak |a| and whether it breaks a limit;
* ruckig at the fixed duration (`reference.ruckig_fixed_duration`): its peak |a|.

For each trajectory we also record the forward (positive) peak max_t a(t), which the paper
compares in its Figure 8, and the backward peak max_t (-a(t)). Peaks of Bernstein trajectories
are taken by dense evaluation (`reference.dense_check`, 10001 points) as an independent check of
the planner's own continuous-time peak.

Writes bench/results/example2.json and the figures example2_curves.png (Figure 8: acceleration,
velocity and position at T = 6), example2_sweep.png (peak |a| and forward peak against T) and
example2_convergence.png (Figure 7: best fitness and violation per iteration at T = 6 and
T = 1.05 t_opt).

Usage (from the repository root, about a minute on a laptop CPU):

    python bench/example2.py [--key 0] [--float32]

No timings are taken; the numbers depend only on the key and the dtype.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = pathlib.Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or ROOT / "bench" / "results")

TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, vmax=800.0, amax=400.0, jmax=200.0
)
REFERENCE_DURATION = 6.0
# Multiples of the time-optimal duration: dense near it, where the Bernstein model stops being
# feasible, sparse towards 3x where every method ties on the boundary acceleration |a0| = 350.
FACTORS = (1.0, 1.01, 1.02, 1.03, 1.05, 1.075, 1.1, 1.2, 1.3, 1.5, 1.75, 2.0, 2.5, 3.0)
DEGREE, SUBDIVISIONS = 8, 4  # the planner's defaults
NUM_ITERS = 50  # swarm iterations of every variant (the planner's default is 20 when refined)
COMPARE_DEGREES = (10, 3)
DEGREE_SHORTEST = 10  # the default degree of plan_segments and minimum_duration
NUM_SAMPLES = 1001
NUM_INTERVALS = 1000
DENSE_POINTS = 10001


def _peaks(problem, coeffs):
    """Dense peaks of Bernstein coefficients: |a|, forward, backward, violation, boundary error."""
    from jaxqpso import reference

    check = reference.dense_check(problem, coeffs, DENSE_POINTS)
    t = np.linspace(0.0, problem["duration"], DENSE_POINTS)
    acc = reference.evaluate(problem, coeffs, t)[2]
    return {
        "peak": float(check.peak_acceleration),
        "forward_peak": float(np.max(acc)),
        "backward_peak": float(np.max(-acc)),
        "max_velocity": float(check.max_velocity),
        "max_jerk": float(check.max_jerk),
        "violation": float(check.max_violation),
        "boundary_error": float(check.boundary_error),
    }


def _plans(durations, key, dtype):
    """Our plans for all durations in one call per degree: {degree: record list or error}."""
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments

    problems = SegmentProblem(
        **{k: jnp.full(durations.shape, v, dtype) for k, v in TABLE1.items()},
        duration=jnp.asarray(durations, dtype),
    )
    variants = {
        str(d): dict(degree=d, solver="swarm" if d < 4 else "swarm+exact")
        for d in (DEGREE, *COMPARE_DEGREES)
    }
    # The swarm alone, without the exact solver: what the LP solver buys.
    variants[f"{DEGREE}_swarm_only"] = dict(degree=DEGREE, solver="swarm")
    out = {}
    for name, kwargs in variants.items():
        try:
            plan = plan_segments(
                problems, key=key, num_particles=16, num_iters=NUM_ITERS, **kwargs
            )
        except ValueError as err:  # recorded, so that the JSON says what the planner did
            out[name] = {"error": f"{type(err).__name__}: {err}"}
            continue
        plan = jax.tree_util.tree_map(np.asarray, plan)
        recs = []
        for i, duration in enumerate(durations):
            pr = dict(TABLE1, duration=float(duration))
            coeffs = plan.coeffs[i].astype(np.float64)
            recs.append(
                {
                    "feasible": bool(plan.feasible[i]),
                    "planner_peak": float(plan.peak_acceleration[i]),
                    "peak_bound": float(plan.peak_acceleration[i]),
                    "planner_violation": float(plan.max_violation[i]),
                    "coeffs": coeffs.tolist(),
                    "history": plan.history[i].astype(np.float64).tolist(),
                    "history_violation": plan.history_violation[i].astype(np.float64).tolist(),
                    **_peaks(pr, coeffs),
                }
            )
        out[name] = recs
    return out


def _references(duration):
    """Exact and baseline trajectories for one duration."""
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, quintic_coeffs, reference

    pr = dict(TABLE1, duration=float(duration))
    rec = {"duration": float(duration)}
    for degree in (DEGREE, *COMPARE_DEGREES[:1]):
        lp = reference.hull_lp(pr, degree, SUBDIVISIONS)
        rec[f"hull_lp_{degree}"] = {
            "status": lp.status,
            "lp_peak": lp.peak_acceleration,
            "lp_violation": lp.max_violation,
            "coeffs": lp.coeffs.tolist(),
            **_peaks(pr, lp.coeffs),
        }
    sampled = reference.sampled_lp(pr, DEGREE, NUM_SAMPLES)
    rec["sampled_lp_8"] = {
        "status": sampled.status,
        "lp_peak": sampled.peak_acceleration,
        "lp_violation": sampled.max_violation,
    }
    cont = reference.continuous_optimum(pr, NUM_INTERVALS)
    rec["continuous"] = {
        "status": cont.status,
        "peak": cont.peak_acceleration,
        "forward_peak": float(np.max(cont.acceleration)),
        "backward_peak": float(np.max(-cont.acceleration)),
        "violation": cont.max_violation,
    }
    quintic = np.asarray(
        quintic_coeffs(SegmentProblem(**{k: jnp.float64(v) for k, v in pr.items()})), np.float64
    )
    rec["quintic"] = {"coeffs": quintic.tolist(), **_peaks(pr, quintic)}
    rk = reference.ruckig_fixed_duration(pr, num_samples=DENSE_POINTS)
    rec["ruckig"] = {
        "duration": rk.duration,
        "exact_duration": rk.exact_duration,
        "peak": rk.peak_acceleration,
        "forward_peak": float(np.max(rk.acceleration)),
        "backward_peak": float(np.max(-rk.acceleration)),
        "max_velocity": float(np.max(np.abs(rk.velocity))),
    }
    return rec


def _shortest(key, dtype):
    """The shortest certified duration of Table 1 per degree (`minimum_duration`)."""
    from jaxqpso import SegmentProblem, minimum_duration

    out = {}
    for degree in sorted({8, DEGREE_SHORTEST, 12}):
        problem = SegmentProblem(**{k: dtype(v) for k, v in TABLE1.items()}, duration=dtype(1))
        res = minimum_duration(problem, key=key, degree=degree)
        out[str(degree)] = {
            "duration": float(res.duration),
            "feasible": bool(res.plan.feasible),
            "peak_acceleration": float(res.plan.peak_acceleration),
            "planner_calls": res.steps,
        }
    return out


def run(key_seed: int = 0, float32: bool = False) -> dict:
    from jaxqpso import reference

    if not float32:
        jax.config.update("jax_enable_x64", True)
    dtype = np.float32 if float32 else np.float64
    t_opt = reference.time_optimal_duration(TABLE1)
    durations = np.array([REFERENCE_DURATION] + [f * t_opt for f in FACTORS])
    plans = _plans(durations, jax.random.key(key_seed), dtype)
    cases = []
    for i, duration in enumerate(durations):
        rec = _references(duration)
        rec["factor"] = float(duration / t_opt)
        for name, recs in plans.items():
            rec[f"ours_{name}"] = recs if "error" in recs else recs[i]
        ours, lp = rec[f"ours_{DEGREE}"], rec[f"hull_lp_{DEGREE}"]
        if lp["status"] == "optimal" and ours["feasible"]:
            # Same model, same quantity: the certified hull bound the LP minimises.
            rec["gap_to_lp"] = ours["peak_bound"] / lp["lp_peak"] - 1.0
        cases.append(rec)
    import scipy

    try:
        import ruckig

        ruckig_version = getattr(ruckig, "__version__", "unknown")
    except ImportError:  # pragma: no cover - ruckig is required above
        ruckig_version = None
    dev = jax.devices()[0]
    return {
        "description": "Example 2 (Table 1 segment): ours vs exact LP, sampled LP, continuous "
        "optimum, quintic and ruckig; peaks by dense evaluation (10001 points).",
        "problem": TABLE1,
        "time_optimal_duration": t_opt,
        "reference_duration": REFERENCE_DURATION,
        "settings": {
            "key": key_seed,
            "degree": DEGREE,
            "compare_degrees": list(COMPARE_DEGREES),
            "subdivisions": SUBDIVISIONS,
            "planner": f"plan_segments (16 particles, iqpso, num_iters={NUM_ITERS}, other "
            "settings default)",
            "sampled_lp_samples": NUM_SAMPLES,
            "continuous_intervals": NUM_INTERVALS,
            "dense_points": DENSE_POINTS,
        },
        "versions": {
            "jax": jax.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "ruckig": ruckig_version,
            "python": platform.python_version(),
        },
        "device": f"{dev.platform}: {dev.device_kind}",
        "dtype": np.dtype(dtype).name,
        "cases": cases,
        # The shortest duration in our model (minimum_duration, exact solver) against ruckig's
        # jerk-limited time-optimal duration.
        "shortest_duration": _shortest(jax.random.key(key_seed), dtype),
    }


def _curves(result):
    """Dense a, v, p of ours, the LP optimum, the quintic and ruckig at the reference duration."""
    from jaxqpso import reference

    case = result["cases"][0]
    pr = dict(TABLE1, duration=case["duration"])
    t = np.linspace(0.0, case["duration"], 601)
    curves = {}
    for label, coeffs in (
        ("ours (IQPSO, n = 8)", case[f"ours_{DEGREE}"]["coeffs"]),
        ("exact LP optimum (n = 8)", case[f"hull_lp_{DEGREE}"]["coeffs"]),
        ("quintic (n = 3)", case["quintic"]["coeffs"]),
    ):
        p, v, a, _ = reference.evaluate(pr, np.asarray(coeffs), t)
        curves[label] = (t, a, v, p)
    rk = reference.ruckig_fixed_duration(pr, num_samples=601)
    curves["ruckig (fixed duration)"] = (rk.times, rk.acceleration, rk.velocity, rk.position)
    return curves


def plot(result, out_dir: pathlib.Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for (label, (t, a, v, p)), ls in zip(_curves(result).items(), styles, strict=True):
        for ax, y in zip(axes, (a, v, p), strict=True):
            ax.plot(t, y, ls, label=label)
    for ax, name, lim in zip(
        axes,
        ("acceleration", "velocity", "position"),
        (TABLE1["amax"], TABLE1["vmax"], None),
        strict=True,
    ):
        ax.set_xlabel("t")
        ax.set_title(name)
        if lim is not None:
            for s in (-1, 1):
                ax.axhline(s * lim, color="grey", lw=0.6)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Table 1 segment, T = {result['reference_duration']:g} (cf. paper Fig. 8)")
    fig.tight_layout()
    fig.savefig(out_dir / "example2_curves.png", dpi=90)
    plt.close(fig)

    cases = result["cases"][1:]
    durations = np.array([c["duration"] for c in cases])

    def series(path, field):
        vals = []
        for c in cases:
            r = c
            for k in path:
                r = r[k]
            ok = r.get("status", "optimal") == "optimal" and r.get("feasible", True)
            vals.append(r[field] if ok else np.nan)
        return np.array(vals)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    lines = [
        ("ours n = 8", (f"ours_{DEGREE}",), "o-"),
        ("ours n = 10", ("ours_10",), "x-"),
        ("ours n = 8, swarm only", (f"ours_{DEGREE}_swarm_only",), "o:"),
        ("exact LP n = 8", (f"hull_lp_{DEGREE}",), "s--"),
        ("continuous optimum", ("continuous",), "k-"),
        ("quintic", ("quintic",), "v:"),
        ("ruckig", ("ruckig",), "^-."),
    ]
    for label, path, style in lines:
        if "error" in cases[0][path[0]]:
            continue
        axes[0].plot(durations, series(path, "peak"), style, label=label, ms=4)
        if path[0] != "continuous":  # its forward peak is that of an arbitrary optimal vertex
            axes[1].plot(durations, series(path, "forward_peak"), style, label=label, ms=4)
    axes[0].plot(durations, series(("sampled_lp_8",), "lp_peak"), "+", label="sampled LP n = 8")
    axes[0].axhline(TABLE1["amax"], color="grey", lw=0.6)
    axes[0].set_title("peak |a| (feasible trajectories only)")
    axes[1].set_title("forward peak max a(t)")
    for ax in axes:
        ax.axvline(result["time_optimal_duration"], color="grey", lw=0.6, ls="--")
        ax.set_xlabel("duration T")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "example2_sweep.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    picks = [result["cases"][0], min(cases, key=lambda c: abs(c["factor"] - 1.05))]
    for case, color in zip(picks, ("C0", "C1"), strict=True):
        ours = case[f"ours_{DEGREE}"]
        it = np.arange(1, len(ours["history"]) + 1)
        label = f"T = {case['duration']:.3f}"
        axes[0].plot(it, ours["history"], color=color, label=f"{label}: swarm best")
        axes[0].axhline(
            case[f"hull_lp_{DEGREE}"]["lp_peak"],
            color=color,
            ls="--",
            label=f"{label}: exact LP optimum",
        )
        axes[0].plot(
            it[-1], ours["peak_bound"], "*", color=color, ms=10, label=f"{label}: after refinement"
        )
        axes[1].semilogy(it, np.maximum(ours["history_violation"], 1e-6), color=color, label=label)
    axes[0].set_ylabel("best fitness (peak |a| bound)")
    axes[1].set_ylabel("violation of the best (floor 1e-6)")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("IQPSO convergence on the Table 1 segment (cf. paper Fig. 7)")
    fig.tight_layout()
    fig.savefig(out_dir / "example2_convergence.png", dpi=90)
    plt.close(fig)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--key", type=int, default=0)
    parser.add_argument("--float32", action="store_true")
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args()
    result = run(args.key, args.float32)
    args.out.mkdir(parents=True, exist_ok=True)
    suffix = "_float32" if args.float32 else ""
    (args.out / f"example2{suffix}.json").write_text(json.dumps(result, indent=1) + "\n")
    if not args.float32:
        plot(result, args.out)
    summary(result)


def summary(result):
    print(f"time-optimal duration {result['time_optimal_duration']:.4f}")
    for degree, rec in result["shortest_duration"].items():
        ratio = rec["duration"] / result["time_optimal_duration"]
        print(f"shortest certified duration, degree {degree}: {rec['duration']:.4f} "
              f"({ratio:.4f} x ruckig), peak |a| {rec['peak_acceleration']:.2f}")
    c0 = result["cases"][0][f"ours_{DEGREE}"]
    hist = np.asarray(c0["history"])
    reached = int(np.argmax(hist <= hist[-1] * (1 + 1e-3))) + 1
    print(f"T = 6: history within 0.1 % of its final value after {reached} iterations")
    head = (
        "T      ours8     ours10    LP8       sampled8  contin.   quintic   ruckig  "
        "| fwd: ours8 LP8 quintic ruckig"
    )
    print(head)
    for c in result["cases"]:

        def f(rec, key="peak", ok=True):
            return f"{rec[key]:8.2f}{'' if ok else '*'}".ljust(10)

        o8, o10 = c[f"ours_{DEGREE}"], c["ours_10"]
        print(
            f"{c['duration']:6.3f} "
            + f(o8, ok=o8["feasible"])
            + (f(o10, ok=o10["feasible"]) if "error" not in o10 else "error".ljust(10))
            + f(c["hull_lp_8"], "lp_peak", c["hull_lp_8"]["status"] == "optimal")
            + f(c["sampled_lp_8"], "lp_peak", c["sampled_lp_8"]["status"] == "optimal")
            + f(c["continuous"], ok=c["continuous"]["status"] == "optimal")
            + f(c["quintic"], ok=c["quintic"]["violation"] == 0)
            + f(c["ruckig"])
            + f"| {o8['forward_peak']:.1f} {c['hull_lp_8']['forward_peak']:.1f} "
            f"{c['quintic']['forward_peak']:.1f} {c['ruckig']['forward_peak']:.1f}"
            + (f" | gap {100 * c['gap_to_lp']:.3f} %" if "gap_to_lp" in c else "")
        )
    print("* = infeasible (least-violation solution)")


if __name__ == "__main__":
    main()
