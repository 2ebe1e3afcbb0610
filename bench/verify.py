"""Randomised verification of the segment planner, checked independently in NumPy.

Every plan of `jaxqpso.plan_segments` (default settings) is checked by a float64 NumPy evaluator
written here from the model's definition (paper, Eq. 42-44), not from `jaxqpso._bernstein`:

- the continuous maxima of |v|, |a| and |jerk| over [0, T]: the largest of 257 equally spaced
  samples, then a golden-section search in the two grid cells around it (the largest value seen
  is kept, so the result is a lower bound on the true maximum and at least the sampled one);
- the relative violation max(max|v| / vmax, max|a| / amax, max|jerk| / jmax) - 1;
- the boundary error max(|p(T) - p1|, |v(T) - v1| T, |a(0) - a0| T^2, |a(T) - a1| T^2) / scale,
  scale = max(|p0|, |p1|, |v0| T, |v1| T, amax T^2), as in `jaxqpso.reference.dense_check`.

The guarantee under test (README, "Guarantees"): a plan with feasible=True meets every limit for
every t in [0, T] up to `VIOLATION_TOL` (relative to the limit), its boundary conditions hold to
`BOUNDARY_TOL`, and no output of a valid problem is NaN or infinite. Also checked: the reported
max_violation bounds the measured one from above (it is the hull bound), and the reported
peak_acceleration agrees with the measured max |a|.

Problems: half from `jaxqpso.reference.random_problems` (each has a feasible jerk-limited
trajectory, duration 1.0-3.0 x ruckig's time-optimal one), half from `stress_problems` below
(boundary states up to and on the limits, zero-length moves, durations from far too short to
long, scales 1e-3..1e3), so both feasible and infeasible claims are exercised.

Usage: python bench/verify.py [--count 10000000] [--chunk 100000] [--seed 0] [--x64]
Writes bench/results/verify_<dtype>.json with counts, the largest measured violation among
claimed-feasible plans, the largest boundary error, the failures (at most 20 reproducers) and
the run's timing (planning and checking separately).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

FIELDS = ("p0", "v0", "a0", "p1", "v1", "a1", "duration", "vmax", "amax", "jmax")

# Tolerances of the guarantee, relative to the limit (violation) and to the segment's scale
# (boundary conditions). float32 plans are certified in float32 arithmetic, so the exact
# polynomial of the returned float32 coefficients may exceed a limit by rounding: a few hundred
# ulps of the largest term (|v0| + T sum|coeffs| / (n + 1) for the velocity).
VIOLATION_TOL = {"float32": 1e-5, "float64": 1e-9}
BOUNDARY_TOL = {"float32": 1e-5, "float64": 1e-11}
NUM_GRID = 257
GOLDEN_STEPS = 40


# --------------------------------------------------------------------------------------------
# Problems
# --------------------------------------------------------------------------------------------


def stress_problems(seed: int, count: int) -> dict[str, np.ndarray]:
    """Valid but demanding segments, vectorised (no ruckig; feasibility is not required).

    Length scale L log-uniform in [1e-3, 1e3], time scale log-uniform in [1e-2, 1e2]; limits
    log-uniform within a factor 2 of L/theta^k; each boundary velocity and acceleration is 0
    (probability 0.3), exactly +-its limit (0.1), or uniform within it; 5 % zero-length moves
    (p1 = p0); the duration is a crude move time (max of |dp|/vmax, 2 sqrt(|dp|/amax),
    2 amax/jmax) times a factor log-uniform in [0.3, 4].
    """
    rng = np.random.default_rng(seed)

    def logu(lo, hi, size=count):
        return np.exp(rng.uniform(np.log(lo), np.log(hi), size))

    length = logu(1e-3, 1e3)
    theta = logu(1e-2, 1e2)
    vmax = logu(0.5, 2.0) * length / theta
    amax = logu(0.5, 2.0) * length / theta**2
    jmax = logu(0.5, 2.0) * length / theta**3

    def state(limit):
        u = rng.uniform(size=count)
        x = rng.uniform(-1.0, 1.0, count) * limit
        x = np.where(u < 0.3, 0.0, x)
        return np.where(u > 0.9, np.sign(rng.uniform(-1, 1, count)) * limit, x)

    p0 = length * rng.uniform(-1.0, 1.0, count)
    dp = length * rng.uniform(-4.0, 4.0, count)
    dp = np.where(rng.uniform(size=count) < 0.05, 0.0, dp)
    t_move = np.maximum.reduce(
        [np.abs(dp) / vmax, 2.0 * np.sqrt(np.abs(dp) / amax), 2.0 * amax / jmax]
    )
    return dict(
        p0=p0,
        v0=state(vmax),
        a0=state(amax),
        p1=p0 + dp,
        v1=state(vmax),
        a1=state(amax),
        duration=t_move * logu(0.3, 4.0),
        vmax=vmax,
        amax=amax,
        jmax=jmax,
    )


def mixed_problems(seed: int, count: int) -> dict[str, np.ndarray]:
    """count problems: the first half from reference.random_problems, the rest stress_problems."""
    from jaxqpso import reference

    half = count // 2
    blocks, sub = [], 0
    while sum(len(b["duration"]) for b in blocks) < half:
        # random_problems raises ruckig.RuckigError on about 1 problem in 1000 (its retry loop
        # catches only ValueError), so it is called in small blocks and a raising block's
        # seed is skipped; the result still depends only on `seed`.
        try:
            blocks.append(
                reference.random_problems(seed * 100_003 + sub, 250, duration_factor=(1.0, 3.0))
            )
        except Exception as err:  # noqa: BLE001 - ruckig.RuckigError has no ValueError base
            if type(err).__name__ != "RuckigError":
                raise
        sub += 1
    stress = stress_problems(seed, count - half)
    return {
        k: np.concatenate([np.concatenate([b[k] for b in blocks])[:half], stress[k]])
        for k in FIELDS
    }


# --------------------------------------------------------------------------------------------
# Independent evaluator (float64 NumPy)
# --------------------------------------------------------------------------------------------


def _basis(m: int, tau: np.ndarray) -> np.ndarray:
    """Degree-m Bernstein basis C(m,k) tau^k (1 - tau)^(m-k): (*tau.shape, m + 1)."""
    k = np.arange(m + 1)
    binom = np.array([math.comb(m, i) for i in k], dtype=np.float64)
    tau = tau[..., None]
    return binom * tau**k * (1.0 - tau) ** (m - k)


def derived_coeffs(fields: dict[str, np.ndarray], coeffs: np.ndarray):
    """Bernstein coefficients of p, v, a and jerk in tau = t / T (Eq. 42-44), float64.

    v = v0 + T int_0^tau a: the antiderivative of sum_k c_k B_k^n is
    sum_{j} (sum_{k<j} c_k / (n + 1)) B_j^{n+1}; jerk = (1/T) da/dtau, da/dtau has coefficients
    n (c_{k+1} - c_k).
    """
    c = np.asarray(coeffs, np.float64)
    n = c.shape[-1] - 1
    t = fields["duration"][:, None]
    zero = np.zeros_like(c[:, :1])
    vel = fields["v0"][:, None] + t / (n + 1) * np.concatenate([zero, np.cumsum(c, -1)], -1)
    pos = fields["p0"][:, None] + t / (n + 2) * np.concatenate([zero, np.cumsum(vel, -1)], -1)
    jerk = n * np.diff(c, axis=-1) / t
    return pos, vel, c, jerk


def continuous_max_abs(c: np.ndarray, candidates: int = 3) -> np.ndarray:
    """Lower bound (tight to ~1e-12 relative) of max over [0, 1] of |Bernstein poly c|: (B,).

    A 257-point grid brackets the extrema; the `candidates` largest local grid maxima are each
    refined by golden-section search in their two neighbouring cells. Refining only the largest
    grid value is not enough: with two near-equal peaks the grid can rank them the wrong way
    round (it reported peaks up to 3.5e-5 low in float64).
    """
    m = c.shape[-1] - 1
    grid = np.linspace(0.0, 1.0, NUM_GRID)
    values = np.abs(c @ _basis(m, grid).T)
    best = values.max(axis=-1)
    padded = np.pad(values, ((0, 0), (1, 1)), constant_values=-np.inf)
    local = (values >= padded[:, :-2]) & (values >= padded[:, 2:])
    order = np.argsort(np.where(local, -values, np.inf), axis=-1, kind="stable")
    for i in order[:, :candidates].T:
        best = np.maximum(best, _golden(c, grid, i, m))
    return best


def _golden(c: np.ndarray, grid: np.ndarray, i: np.ndarray, m: int) -> np.ndarray:
    """Golden-section max of |poly| on [grid[i - 1], grid[i + 1]] per row: (B,)."""
    h = 1.0 / (NUM_GRID - 1)
    lo = np.maximum(grid[i] - h, 0.0)
    hi = np.minimum(grid[i] + h, 1.0)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0

    def f(tau):
        return np.abs(np.einsum("bk,bk->b", _basis(m, tau), c))

    x1 = hi - ratio * (hi - lo)
    x2 = lo + ratio * (hi - lo)
    f1, f2 = f(x1), f(x2)
    best = np.maximum(f1, f2)
    for _ in range(GOLDEN_STEPS):
        best = np.maximum(best, np.maximum(f1, f2))
        left = f1 > f2  # the maximum is in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new = np.where(left, hi - ratio * (hi - lo), lo + ratio * (hi - lo))
        fn = f(new)
        x1, x2, f1, f2 = (
            np.where(left, new, x2),
            np.where(left, x1, new),
            np.where(left, fn, f2),
            np.where(left, f1, fn),
        )
    return np.maximum(best, np.maximum(f1, f2))


def check_plans(fields: dict[str, np.ndarray], coeffs: np.ndarray) -> dict[str, np.ndarray]:
    """Independent measurements of planned segments (module docstring), each (B,)."""
    f = {k: np.asarray(fields[k], np.float64) for k in FIELDS}
    pos, vel, acc, jerk = derived_coeffs(f, coeffs)
    vm, am, jm = (continuous_max_abs(x) for x in (vel, acc, jerk))
    violation = np.maximum.reduce(
        [vm / f["vmax"] - 1.0, am / f["amax"] - 1.0, jm / f["jmax"] - 1.0, np.zeros(len(vm))]
    )
    t = f["duration"]
    # End values of Bernstein polynomials are their last (first) coefficients.
    err = np.maximum.reduce(
        [
            np.abs(pos[:, -1] - f["p1"]),
            np.abs(vel[:, -1] - f["v1"]) * t,
            np.abs(acc[:, 0] - f["a0"]) * t**2,
            np.abs(acc[:, -1] - f["a1"]) * t**2,
        ]
    )
    scale = np.maximum.reduce(
        [np.abs(f["p0"]), np.abs(f["p1"]), np.abs(f["v0"]) * t, np.abs(f["v1"]) * t,
         f["amax"] * t**2]
    )  # fmt: skip
    return dict(
        max_velocity=vm, peak_acceleration=am, max_jerk=jm, violation=violation,
        boundary_error=err / scale,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Planning and the verdict
# --------------------------------------------------------------------------------------------


def _results() -> Path:
    """bench/results, or JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`)."""
    return Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def plan_chunk(fields: dict[str, np.ndarray], key, index_offset: int, dtype):
    """Plan one chunk at the default settings; returns the plan as NumPy arrays."""
    import jax
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments

    problems = SegmentProblem(*(jnp.asarray(fields[k], dtype) for k in FIELDS))
    plan = plan_segments(problems, key=key, index_offset=index_offset)
    return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(plan))


def verdict(fields, plan, dtype_name: str, index_offset: int = 0) -> dict:
    """Counts and extremes of one checked chunk (see `merge` for combining chunks)."""
    rounded = {k: np.asarray(np.asarray(fields[k], dtype_name), np.float64) for k in FIELDS}
    meas = check_plans(rounded, plan.coeffs)
    feasible = np.asarray(plan.feasible)
    outputs = [plan.coeffs, plan.peak_velocity, plan.peak_acceleration, plan.peak_jerk,
               plan.max_violation, plan.objective]  # fmt: skip
    finite = np.all([np.all(np.isfinite(x.reshape(len(feasible), -1)), -1) for x in outputs], 0)
    vtol, btol = VIOLATION_TOL[dtype_name], BOUNDARY_TOL[dtype_name]
    bad_limit = feasible & ~(meas["violation"] <= vtol)
    bad_boundary = ~(meas["boundary_error"] <= btol)
    # The reported max_violation is the certificate's bound: at least the measured violation
    # (both are ratios max|x| / limit - 1, compared as ratios to the relative tolerance).
    bad_bound = ~(1.0 + meas["violation"] <= (1.0 + plan.max_violation) * (1.0 + vtol))
    peak = meas["peak_acceleration"]
    peak_err = np.abs(plan.peak_acceleration - peak) / np.maximum(peak, rounded["amax"] * 1e-6)
    failures = []
    for name, mask in (
        ("non-finite output", ~finite),
        ("feasible=True but a limit is violated", bad_limit),
        ("boundary condition error", bad_boundary),
        ("max_violation below the measured violation", bad_bound),
    ):
        for i in np.flatnonzero(mask)[:5]:
            failures.append(
                dict(
                    kind=name,
                    index=int(index_offset + i),
                    problem={k: float(rounded[k][i]) for k in FIELDS},
                    measured_violation=float(meas["violation"][i]),
                    reported_violation=float(plan.max_violation[i]),
                    boundary_error=float(meas["boundary_error"][i]),
                )
            )
    fv = meas["violation"][feasible]
    return dict(
        count=int(len(feasible)),
        feasible=int(feasible.sum()),
        non_finite=int((~finite).sum()),
        feasible_violating=int(bad_limit.sum()),
        boundary_failures=int(bad_boundary.sum()),
        bound_failures=int(bad_bound.sum()),
        max_violation_feasible=float(fv.max()) if fv.size else 0.0,
        max_boundary_error=float(np.max(meas["boundary_error"])),
        max_peak_relative_error=float(np.max(peak_err)),
        failures=failures,
    )


def merge(a: dict | None, b: dict) -> dict:
    if a is None:
        return b
    out = {k: a[k] + b[k] for k in ("count", "feasible", "non_finite", "feasible_violating",
                                     "boundary_failures", "bound_failures")}  # fmt: skip
    for k in ("max_violation_feasible", "max_boundary_error", "max_peak_relative_error"):
        out[k] = max(a[k], b[k])
    out["failures"] = (a["failures"] + b["failures"])[:20]
    return out


def passed(v: dict) -> bool:
    return (v["non_finite"] == 0 and v["feasible_violating"] == 0 and v["boundary_failures"] == 0
            and v["bound_failures"] == 0)  # fmt: skip


def write(total, args, dtype_name, compile_s, plan_s, check_s, gen_s, start, complete):
    """Write the result so far (after every chunk, so that a stopped run leaves its count)."""
    import jax

    import jaxqpso

    total.update(
        passed=passed(total),
        complete=complete,
        requested_count=args.count,
        dtype=dtype_name,
        seed=args.seed,
        chunk=args.chunk,
        settings="plan_segments defaults",
        violation_tolerance=VIOLATION_TOL[dtype_name],
        boundary_tolerance=BOUNDARY_TOL[dtype_name],
        seconds_first_chunk_with_compile=compile_s,
        seconds_planning_other_chunks=plan_s,
        seconds_checking=check_s,
        seconds_generating=gen_s,
        seconds_total=time.perf_counter() - start,
        device=str(jax.devices()[0]),
        jax_version=jax.__version__,
        jaxqpso_version=jaxqpso.__version__,
        numpy_version=np.__version__,
        python=platform.python_version(),
    )
    default = _results() / f"verify_{dtype_name}.json"
    out = Path(args.out) if args.out else default
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(total, indent=1) + "\n")
    tmp.replace(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--count", type=int, default=1_000_000)
    parser.add_argument("--chunk", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--x64", action="store_true", help="plan in float64")
    parser.add_argument("--out", default=None, help="result file (default bench/results/...)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue a stopped run from its result file (same seed, chunk and dtype)",
    )
    args = parser.parse_args(argv)

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)

    dtype_name = "float64" if args.x64 else "float32"
    key = jax.random.key(args.seed)
    total, plan_s, check_s, gen_s = None, 0.0, 0.0, 0.0
    compile_s = None
    start = time.perf_counter()
    first = 0
    default = _results() / f"verify_{dtype_name}.json"
    if args.resume and (Path(args.out) if args.out else default).exists():
        total = json.loads((Path(args.out) if args.out else default).read_text())
        same = (total["seed"], total["chunk"], total["dtype"]) == (
            args.seed,
            args.chunk,
            dtype_name,
        )
        if not same or total["count"] % args.chunk:
            raise SystemExit("--resume: the result file is of another run (seed, chunk or dtype)")
        first = total["count"]
        # A resumed run compiles again: that time counts as planning of its first chunk.
        plan_s = total["seconds_planning_other_chunks"]
        check_s, gen_s = total["seconds_checking"], total["seconds_generating"]
        compile_s = total["seconds_first_chunk_with_compile"]
        start -= total["seconds_total"]
    for c, offset in enumerate(range(0, args.count, args.chunk)):
        if offset < first:
            continue
        size = min(args.chunk, args.count - offset)
        t0 = time.perf_counter()
        # Each chunk has its own problem seed; the plan key is shared, with index_offset.
        fields = mixed_problems(args.seed * 1_000_003 + c, args.chunk)
        t1 = time.perf_counter()
        plan = plan_chunk(fields, key, offset, dtype_name)  # full chunk: one compiled shape
        t2 = time.perf_counter()
        fields = {k: v[:size] for k, v in fields.items()}
        plan = type(plan)(*(x[:size] for x in plan))
        v = verdict(fields, plan, dtype_name, offset)
        t3 = time.perf_counter()
        gen_s += t1 - t0
        check_s += t3 - t2
        if compile_s is None:
            compile_s = t2 - t1  # first chunk: compilation plus one chunk
        else:
            plan_s += t2 - t1
        total = merge(total, v)
        print(
            f"{offset + size:>10d} planned  feasible {total['feasible']:>9d}  "
            f"bad {total['feasible_violating']} nan {total['non_finite']} "
            f"bc {total['boundary_failures']}  max viol {total['max_violation_feasible']:.2e}  "
            f"max bc {total['max_boundary_error']:.2e}  plan {t2 - t1:.1f}s check {t3 - t2:.1f}s",
            flush=True,
        )
        write(total, args, dtype_name, compile_s, plan_s, check_s, gen_s, start,
              complete=offset + size >= args.count)  # fmt: skip
    print(json.dumps({k: v for k, v in total.items() if k != "failures"}, indent=1))
    return 0 if total["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
