"""Reference solutions for one segment, in NumPy and SciPy (a test and benchmark extra).

Why one long file: the oracle is kept whole and imports nothing from the planner, so that
it can be audited as one unit against the paper.

This module is the independent cross-check of the JAX planner. It re-derives the Bernstein model
of the paper's Section 3 (Eq. 36-44) from scratch and solves it exactly, one segment at a time,
with plain floats and NumPy arrays in and out:

- `hull_lp`: the exact optimum of the planner's conservative model (Bernstein convex hull after
  uniform subdivision) as a linear programme (HiGHS).
- `sampled_lp`: the same polynomial model with limits and objective imposed only at sample times:
  a relaxation, so a lower bound on the true degree-n optimum. `sampled_lp <= true <= hull_lp`.
- `least_jerk_lp`: on the same samples, the least peak |jerk| among plans within a given peak
  |a|: the second stage of the lexicographic optimum that the planner's tie-break approximates.
- `continuous_optimum`: piecewise-constant jerk on a fine grid, the continuous-time reference
  that shows what restricting a(t) to one polynomial costs.
- `time_optimal_duration`, `ruckig_fixed_duration`: the jerk-limited time-optimal generator
  ruckig, at its own minimum duration or stretched to a given duration.
- `random_problems`: a seeded set of problems that have a feasible continuous trajectory.
- `evaluate`, `dense_check`: dense NumPy evaluation of p, v, a, jerk of Bernstein coefficients.
- `check_plans`, `verdict` (with `continuous_max_abs`, `mixed_problems`, `stress_problems`): the
  independent verification of planned segments (grid plus golden-section maxima) that
  bench/verify.py runs at scale and the tests run per CI (README, "Guarantees").

The model (Eq. 44 and its integrals, Eq. 42-43), with τ = t/T and B_k^n the Bernstein basis:

    a(τ) = Σ_{k=0..n} β_k B_k^n(τ)
    v(τ) = v0 + T ∫_0^τ a  = Σ_{j=0..n+1} V_j B_j^{n+1}(τ),  V_j = v0 + T/(n+1) Σ_{k<j} β_k
    p(τ) = p0 + T ∫_0^τ v  = Σ_{j=0..n+2} P_j B_j^{n+2}(τ),  P_j = p0 + T/(n+2) Σ_{i<j} V_i
    jerk(τ) = (1/T) da/dτ  = Σ_{k=0..n-1} n (β_{k+1} - β_k)/T · B_k^{n-1}(τ)

(the integral of B_k^n over [0, τ] is (1/(n+1)) Σ_{j>k} B_j^{n+1}(τ)). The boundary conditions
are therefore linear in β: β_0 = a0, β_n = a1, v0 + T/(n+1) Σ_k β_k = v1 and
p0 + v0 T + T²/((n+1)(n+2)) Σ_k (n+1-k) β_k = p1.

SciPy and ruckig are imported inside the functions, so importing this module needs neither.
Install them with ``pip install jaxqpso[test]`` (or ``[bench]``).

>>> from jaxqpso import reference
>>> table1 = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, duration=6.0,
...               vmax=800.0, amax=400.0, jmax=200.0)
>>> sol = reference.hull_lp(table1, degree=7, subdivisions=4)
>>> sol.status, round(sol.peak_acceleration, 3)
('optimal', 350.0)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "BOUNDARY_TOL",
    "FIELDS",
    "VIOLATION_TOL",
    "ContinuousSolution",
    "DenseCheck",
    "LPSolution",
    "ProblemSet",
    "RuckigSolution",
    "check_plans",
    "continuous_max_abs",
    "continuous_optimum",
    "dense_check",
    "derived_coeffs",
    "evaluate",
    "hull_lp",
    "least_jerk_lp",
    "merge_verdicts",
    "mixed_problems",
    "random_problems",
    "ruckig_fixed_duration",
    "sampled_lp",
    "stress_problems",
    "time_optimal_duration",
    "verdict",
    "verdict_passed",
]

FIELDS = ("p0", "v0", "a0", "p1", "v1", "a1", "duration", "vmax", "amax", "jmax")
_LIMITS = ("duration", "vmax", "amax", "jmax")
# HiGHS tolerances in the normalised units below (where the optimum is of order 1).
_HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def _require_scipy():
    try:
        import scipy.optimize
        import scipy.sparse
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "jaxqpso.reference needs scipy: pip install jaxqpso[test] (or jaxqpso[bench])"
        ) from err
    return scipy


def _highs(what: str, cost, a_ub, b_ub, a_eq, b_eq, bounds, allowed=(0,)):
    """One LP by scipy's HiGHS at this module's tolerances.

    RuntimeError naming `what` unless the status is in `allowed` (0 optimal, 2 infeasible).
    """
    scipy = _require_scipy()
    res = scipy.optimize.linprog(
        cost,
        A_ub=a_ub,
        b_ub=b_ub,
        A_eq=a_eq,
        b_eq=b_eq,
        bounds=bounds,
        method="highs",
        options=_HIGHS_OPTIONS,
    )
    if res.status not in allowed:
        raise RuntimeError(f"HiGHS failed on the {what}: {res.message}")
    return res


def _require_ruckig():
    try:
        import ruckig
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "jaxqpso.reference needs ruckig: pip install jaxqpso[test] (or jaxqpso[bench])"
        ) from err
    return ruckig


class LPSolution(NamedTuple):
    """Result of `hull_lp` or `sampled_lp` for one segment.

    Attributes:
      status: "optimal", or "infeasible" when no degree-n polynomial meets the limits in the model.
      peak_acceleration: the LP objective: the model's max |a| (for `hull_lp` the largest |acc
        coefficient| over all pieces, an upper bound on the true max_t |a(t)|; for `sampled_lp`
        the max over samples). For an infeasible problem: the same quantity for the solution of
        least violation.
      coeffs: Bernstein coefficients β of a(τ), shape (degree+1,), in the problem's units.
      max_violation: 0 when optimal; otherwise the least achievable max relative violation r,
        i.e. the model's limits hold with vmax, amax, jmax scaled by (1 + r).
      degree: n.
    """

    status: str
    peak_acceleration: float
    coeffs: np.ndarray
    max_violation: float
    degree: int


class ContinuousSolution(NamedTuple):
    """Result of `continuous_optimum`: piecewise-constant jerk on a uniform grid.

    Attributes:
      status: "optimal" or "infeasible".
      peak_acceleration: max |a(t)| (exact: a is piecewise linear, its extrema are grid values).
      max_violation: 0 when optimal, else the least max relative violation (as in `LPSolution`).
      times: grid times, shape (num_intervals+1,).
      position, velocity, acceleration: states at the grid times, shape (num_intervals+1,).
      jerk: the jerk on each interval, shape (num_intervals,).
      velocity_error_bound: how far |v(t)| can exceed its largest grid value between grid points,
        jmax·h²/8 with h the grid step (zero excess is guaranteed when velocity_margin=True).
    """

    status: str
    peak_acceleration: float
    max_violation: float
    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    velocity_error_bound: float


class RuckigSolution(NamedTuple):
    """Result of `ruckig_fixed_duration`.

    Attributes:
      duration: the duration ruckig returned (>= the requested one).
      exact_duration: whether it equals the requested duration to 1e-9 relative.
      peak_acceleration: max |a(t)| of the trajectory, exact (from the profile's knots).
      times: sample times, shape (num_samples,), over [0, duration].
      position, velocity, acceleration, jerk: samples, shape (num_samples,).
    """

    duration: float
    exact_duration: bool
    peak_acceleration: float
    times: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


class DenseCheck(NamedTuple):
    """Result of `dense_check`, each of shape (*batch,).

    Attributes:
      peak_acceleration: max |a| over the dense times.
      max_velocity, max_jerk: max |v| and max |jerk| over the dense times.
      max_violation: max over v, a, jerk of (max |x| / limit - 1), floored at 0.
      boundary_error: max of |p(T)-p1|, |v(T)-v1|·T, |a(0)-a0|·T², |a(T)-a1|·T² over the scale
        max(|p0|, |p1|, |v0|T, |v1|T, amax·T²): a relative error of the four boundary conditions.
    """

    peak_acceleration: np.ndarray
    max_velocity: np.ndarray
    max_jerk: np.ndarray
    max_violation: np.ndarray
    boundary_error: np.ndarray


class ProblemSet(dict):
    """A dict of the ten `SegmentProblem` fields (arrays of shape (count,)), so that
    ``jaxqpso.SegmentProblem(**problems)`` works, with the extra attributes `t_opt` (ruckig's
    time-optimal duration, shape (count,)) and `duration_factor` (duration / t_opt)."""

    t_opt: np.ndarray
    duration_factor: np.ndarray


# --------------------------------------------------------------------------------------------
# Input handling
# --------------------------------------------------------------------------------------------


def _get(problem: Any, name: str):
    if isinstance(problem, Mapping):
        if name not in problem:
            raise ValueError(f"problem: missing field {name!r}")
        return problem[name]
    if hasattr(problem, name):
        return getattr(problem, name)
    raise ValueError(f"problem: missing field {name!r}")


def _scalar_problem(problem: Any, *, need_duration: bool = True) -> dict[str, float]:
    """The fields of one segment as Python floats, validated."""
    out = {}
    for name in FIELDS:
        if name == "duration" and not need_duration:
            continue
        value = np.asarray(_get(problem, name), dtype=np.float64)
        if value.size != 1:
            raise ValueError(f"problem.{name}: one segment expected, got shape {value.shape}")
        value = float(value.reshape(()))
        if not math.isfinite(value):
            raise ValueError(f"problem.{name}: must be finite, got {value}")
        if name in _LIMITS and value <= 0.0:
            raise ValueError(f"problem.{name}: must be > 0, got {value}")
        out[name] = value
    return out


def _batch_problem(problem: Any) -> dict[str, np.ndarray]:
    """All fields as float64 arrays of one broadcast shape, validated row by row."""
    arrays = {name: np.asarray(_get(problem, name), dtype=np.float64) for name in FIELDS}
    try:
        shape = np.broadcast_shapes(*(a.shape for a in arrays.values()))
    except ValueError as err:
        raise ValueError(f"problem: fields do not broadcast: {err}") from None
    out = {}
    for name, value in arrays.items():
        value = np.broadcast_to(value, shape)
        bad = ~np.isfinite(value)
        if name in _LIMITS:
            bad |= ~(value > 0.0)
        if bad.any():
            row = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"problem.{name}: row {row} is {value[row]}; must be finite"
                + (" and > 0" if name in _LIMITS else "")
            )
        out[name] = value
    return out


def _check_degree(degree: int) -> int:
    if int(degree) != degree or degree < 3:
        raise ValueError(f"degree: must be an integer >= 3 (4 boundary conditions), got {degree}")
    return int(degree)


# --------------------------------------------------------------------------------------------
# Bernstein algebra (own derivation; see the module docstring)
# --------------------------------------------------------------------------------------------


def _binomials(n: int) -> np.ndarray:
    return np.array([math.comb(n, k) for k in range(n + 1)], dtype=np.float64)


def _basis(n: int, tau: np.ndarray) -> np.ndarray:
    """B_k^n(τ) = C(n,k) (1-τ)^(n-k) τ^k, shape (*tau.shape, n+1)."""
    tau = np.asarray(tau, dtype=np.float64)[..., None]
    k = np.arange(n + 1)
    return _binomials(n) * tau**k * (1.0 - tau) ** (n - k)


def _integral_matrix(n: int) -> np.ndarray:
    """Maps degree-n coefficients c to degree-(n+1) coefficients of ∫_0^τ (shape (n+2, n+1))."""
    return np.tril(np.ones((n + 2, n + 1)), k=-1) / (n + 1)


def _derivative_matrix(n: int) -> np.ndarray:
    """Maps degree-n coefficients to degree-(n-1) coefficients of d/dτ (shape (n, n+1))."""
    d = np.zeros((n, n + 1))
    idx = np.arange(n)
    d[idx, idx] = -n
    d[idx, idx + 1] = n
    return d


def _restriction_matrix(n: int, lo: float, hi: float) -> np.ndarray:
    """Maps coefficients on [0, 1] to those of the same polynomial on [lo, hi] (n+1, n+1).

    Two de Casteljau splits applied to the identity (the map is linear): at `hi`, keeping the
    left part (coefficients on [0, hi]), then at lo/hi of that, keeping the right part.
    """

    def split(c: np.ndarray, t: float, keep_left: bool) -> np.ndarray:
        levels = [c]
        while len(levels[-1]) > 1:
            prev = levels[-1]
            levels.append((1.0 - t) * prev[:-1] + t * prev[1:])
        if keep_left:
            return np.stack([lev[0] for lev in levels])
        return np.stack([levels[n - i][i] for i in range(n + 1)])

    c = np.eye(n + 1)
    if hi < 1.0:
        c = split(c, hi, keep_left=True)
    if lo > 0.0:
        c = split(c, lo / hi, keep_left=False)
    return c


class _Normalised(NamedTuple):
    """One segment in units where time is τ = t/T and accelerations are in units of `aref`."""

    aref: float
    a0: float
    a1: float
    v0: float
    v1: float
    dp: float  # (p1 - p0) / (aref T²)
    vlim: float
    alim: float
    jlim: float


def _normalise(pr: dict[str, float]) -> _Normalised:
    # The reference acceleration is the size of what the boundary data demand, so the optimum is
    # of order 1 whatever the units; loose limits only become large right-hand sides.
    t = pr["duration"]
    aref = max(
        abs(pr["a0"]),
        abs(pr["a1"]),
        abs(pr["v1"] - pr["v0"]) / t,
        abs(pr["p1"] - pr["p0"] - pr["v0"] * t) / t**2,
    )
    if not aref > 0.0 or not math.isfinite(aref):
        aref = pr["amax"]
    return _Normalised(
        aref=aref,
        a0=pr["a0"] / aref,
        a1=pr["a1"] / aref,
        v0=pr["v0"] / (aref * t),
        v1=pr["v1"] / (aref * t),
        dp=(pr["p1"] - pr["p0"]) / (aref * t**2),
        vlim=pr["vmax"] / (aref * t),
        alim=pr["amax"] / aref,
        jlim=pr["jmax"] * t / aref,
    )


def _boundary_rows(n: int, z: _Normalised) -> tuple[np.ndarray, np.ndarray]:
    """Equalities E β = e for a(0), a(T), v(T), p(T) in normalised units."""
    mv = _integral_matrix(n)  # velocity coefficients minus v0
    mp = _integral_matrix(n + 1) @ mv  # position coefficients minus p0 + v0 τ
    e = np.zeros((4, n + 1))
    e[0, 0] = 1.0
    e[1, n] = 1.0
    e[2] = mv[-1]
    e[3] = mp[-1]
    # ∫_0^1 of the constant v0 contributes v0 to p(1) (last coefficient of its integral is v0).
    rhs = np.array([z.a0, z.a1, z.v1 - z.v0, z.dp - z.v0])
    return e, rhs


def _solve_model(n, z, g_acc, g_vel, g_jerk):
    """min s s.t. |g_acc β| <= s <= alim, |v0 + g_vel β| <= vlim, |g_jerk β| <= jlim, E β = e.

    Returns (status, s, β, r): r is the least max relative violation when infeasible.
    """
    e, rhs = _boundary_rows(n, z)
    m = n + 1
    na, nv, nj = len(g_acc), len(g_vel), len(g_jerk)
    col = np.ones((na, 1))
    a_ub = np.block(
        [
            [g_acc, -col],
            [-g_acc, -col],
            [g_vel, np.zeros((nv, 1))],
            [-g_vel, np.zeros((nv, 1))],
            [g_jerk, np.zeros((nj, 1))],
            [-g_jerk, np.zeros((nj, 1))],
        ]
    )
    b_ub = np.concatenate(
        [
            np.zeros(2 * na),
            np.full(nv, z.vlim - z.v0),
            np.full(nv, z.vlim + z.v0),
            np.full(2 * nj, z.jlim),
        ]
    )
    a_eq = np.hstack([e, np.zeros((4, 1))])
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    bounds = [(None, None)] * m + [(0.0, z.alim)]
    res = _highs("segment LP", cost, a_ub, b_ub, a_eq, rhs, bounds, allowed=(0, 2))
    if res.status == 0:
        return "optimal", float(res.x[-1]), res.x[:m], 0.0
    # Least violation: the limits scaled by (1 + r), r >= 0 minimised; always feasible because
    # the boundary equalities alone are (degree >= 3).
    a_ub = np.block(
        [
            [g_acc, -np.full((na, 1), z.alim)],
            [-g_acc, -np.full((na, 1), z.alim)],
            [g_vel, -np.full((nv, 1), z.vlim)],
            [-g_vel, -np.full((nv, 1), z.vlim)],
            [g_jerk, -np.full((nj, 1), z.jlim)],
            [-g_jerk, -np.full((nj, 1), z.jlim)],
        ]
    )
    b_ub = np.concatenate(
        [
            np.full(2 * na, z.alim),
            np.full(nv, z.vlim - z.v0),
            np.full(nv, z.vlim + z.v0),
            np.full(2 * nj, z.jlim),
        ]
    )
    bounds = [(None, None)] * m + [(0.0, None)]
    res = _highs("least-violation LP", cost, a_ub, b_ub, a_eq, rhs, bounds)
    beta = res.x[:m]
    return "infeasible", float(np.max(np.abs(g_acc @ beta))), beta, float(res.x[-1])


def _finish(status, s, beta, r, z, n) -> LPSolution:
    return LPSolution(
        status=status,
        peak_acceleration=s * z.aref,
        coeffs=beta * z.aref,
        max_violation=r,
        degree=n,
    )


def hull_lp(problem: Any, degree: int, subdivisions: int = 1) -> LPSolution:
    """Exact optimum of the convex-hull model (paper Eq. 36-44), by linear programming.

    [0, 1] is cut into `subdivisions` equal pieces; on each, the Bernstein coefficients of a
    (degree n), v (n+1) and jerk (n-1) restricted to the piece must lie within the limits, and
    the objective is the largest |acceleration coefficient|. By the convex-hull property a
    feasible solution meets every limit for all t in [0, T], and the objective bounds the true
    max_t |a(t)| from above; both tighten as `subdivisions` grows.

    Args:
      problem: one segment: a `SegmentProblem` of scalars, or a mapping with its ten fields.
      degree: n >= 3, degree of the acceleration polynomial.
      subdivisions: S >= 1, number of equal pieces.

    Returns:
      `LPSolution` with coeffs of shape (degree+1,).

    >>> sol = hull_lp(dict(p0=0.0, v0=0.0, a0=0.0, p1=1.0, v1=0.0, a1=0.0, duration=1.0,
    ...                    vmax=10.0, amax=10.0, jmax=100.0), degree=3)
    >>> (sol.coeffs.round(6) + 0.0).tolist()  # the quintic: a(τ) = 60τ - 180τ² + 120τ³
    [0.0, 20.0, -20.0, 0.0]
    """
    _require_scipy()  # the ImportError before any work
    n = _check_degree(degree)
    if int(subdivisions) != subdivisions or subdivisions < 1:
        raise ValueError(f"subdivisions: must be an integer >= 1, got {subdivisions}")
    z = _normalise(_scalar_problem(problem))
    edges = np.linspace(0.0, 1.0, int(subdivisions) + 1)
    pieces = list(zip(edges[:-1], edges[1:], strict=True))
    g_acc = np.vstack([_restriction_matrix(n, lo, hi) for lo, hi in pieces])
    mv = _integral_matrix(n)
    # The restriction of the constant v0 is v0 in every coefficient (partition of unity).
    g_vel = np.vstack([_restriction_matrix(n + 1, lo, hi) @ mv for lo, hi in pieces])
    dj = _derivative_matrix(n)
    g_jerk = np.vstack([_restriction_matrix(n - 1, lo, hi) @ dj for lo, hi in pieces])
    return _finish(*_solve_model(n, z, g_acc, g_vel, g_jerk), z, n)


def sampled_lp(problem: Any, degree: int, num_samples: int = 1001) -> LPSolution:
    """The degree-n model with limits and objective imposed only at sample times.

    The samples are `num_samples` equally spaced times in [0, T], ends included. This relaxes
    the semi-infinite problem, so its optimum is a lower bound on the true degree-n optimum (and
    "infeasible" here proves the degree-n problem infeasible); `hull_lp` gives the upper bound.

    Args:
      problem: one segment (see `hull_lp`).
      degree: n >= 3.
      num_samples: >= 2.

    Returns:
      `LPSolution` with coeffs of shape (degree+1,).

    >>> table1 = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, duration=6.0,
    ...               vmax=800.0, amax=400.0, jmax=200.0)
    >>> round(sampled_lp(table1, degree=6, num_samples=201).peak_acceleration, 3)
    350.0
    """
    _require_scipy()  # the ImportError before any work
    n = _check_degree(degree)
    z = _normalise(_scalar_problem(problem))
    return _finish(*_solve_model(n, z, *_sampled_rows(n, num_samples)), z, n)


def _sampled_rows(n: int, num_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Acceleration, velocity (minus v0) and jerk rows of the degree-n model at `num_samples`
    equally spaced times of [0, 1], ends included (normalised units)."""
    if int(num_samples) != num_samples or num_samples < 2:
        raise ValueError(f"num_samples: must be an integer >= 2, got {num_samples}")
    tau = np.linspace(0.0, 1.0, int(num_samples))
    g_acc = _basis(n, tau)
    g_vel = _basis(n + 1, tau) @ _integral_matrix(n)
    g_jerk = _basis(n - 1, tau) @ _derivative_matrix(n)
    return g_acc, g_vel, g_jerk


def least_jerk_lp(
    problem: Any, degree: int, peak_acceleration: float, num_samples: int = 1001
) -> float:
    """The least peak |jerk| of the degree-n model among plans whose |a| stays within
    `peak_acceleration` (and the limits), all imposed at `num_samples` sample times.

    With `peak_acceleration` the optimum of `sampled_lp`, this is the second stage of the
    lexicographic optimum (least peak |a|, then least peak |jerk|): what the planner's
    tie-break approximates with a small weight on the peak jerk. Like `sampled_lp` a
    relaxation, so a lower bound on the degree-n value. NaN when no plan meets the bound.

    >>> table1 = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, duration=8.0,
    ...               vmax=800.0, amax=400.0, jmax=200.0)
    >>> least_jerk_lp(table1, 10, 350.0) < 200.0  # below jmax: the tie-break has room
    True
    """
    _require_scipy()
    n = _check_degree(degree)
    pr = _scalar_problem(problem)
    z = _normalise(pr)
    g_acc, g_vel, g_jerk = _sampled_rows(n, num_samples)
    e, rhs = _boundary_rows(n, z)
    m = n + 1
    na, nv, nj = len(g_acc), len(g_vel), len(g_jerk)
    # Variables (beta, s_j): |a| <= peak, |v| <= vlim, |jerk| <= s_j <= jlim; minimise s_j.
    a_ub = np.block([
        [g_acc, np.zeros((na, 1))],
        [-g_acc, np.zeros((na, 1))],
        [g_vel, np.zeros((nv, 1))],
        [-g_vel, np.zeros((nv, 1))],
        [g_jerk, -np.ones((nj, 1))],
        [-g_jerk, -np.ones((nj, 1))],
    ])  # fmt: skip
    peak = min(float(peak_acceleration), pr["amax"]) / z.aref
    b_ub = np.concatenate([
        np.full(2 * na, peak), np.full(nv, z.vlim - z.v0), np.full(nv, z.vlim + z.v0),
        np.zeros(2 * nj),
    ])  # fmt: skip
    cost = np.zeros(m + 1)
    cost[-1] = 1.0
    bounds = [(None, None)] * m + [(0.0, z.jlim)]
    res = _highs("least-jerk LP", cost, a_ub, b_ub, np.hstack([e, np.zeros((4, 1))]), rhs,
                 bounds, allowed=(0, 2))  # fmt: skip
    if res.status != 0:
        return float("nan")
    return float(res.x[-1]) * z.aref / pr["duration"]


def continuous_optimum(
    problem: Any, num_intervals: int = 1000, *, velocity_margin: bool = False
) -> ContinuousSolution:
    """Continuous-time reference: min max|a| over piecewise-constant jerk on a uniform grid.

    With h = T / num_intervals and jerk j_k on interval k, the exact integrals are
    a_{k+1} = a_k + h j_k, v_{k+1} = v_k + h a_k + h² j_k / 2 and
    p_{k+1} = p_k + h v_k + h² a_k / 2 + h³ j_k / 6. The jerk limit is exact, and so are the
    acceleration limit and objective (a is piecewise linear, so its extrema are grid values).
    The velocity limit is imposed at grid points; between them |v| can exceed its grid values by
    at most jmax h² / 8 (the excess of a parabola of curvature <= jmax over its nearer end).
    With ``velocity_margin=True`` the velocity limit is tightened by that amount, so the result
    is a trajectory that meets every limit at every t (an upper bound on the continuous
    optimum); with False (default) the velocity is only checked at the grid (as tight as the
    grid allows). As the grid refines both tend to the optimum over all jerk-bounded a(t).

    Args:
      problem: one segment (see `hull_lp`).
      num_intervals: N >= 1 grid intervals.
      velocity_margin: tighten the velocity limit by jmax h² / 8.

    Returns:
      `ContinuousSolution`; arrays of shape (N+1,) (jerk (N,)).

    >>> table1 = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, duration=6.0,
    ...               vmax=800.0, amax=400.0, jmax=200.0)
    >>> round(continuous_optimum(table1, num_intervals=200).peak_acceleration, 3)
    350.0
    """
    scipy = _require_scipy()
    sparse = scipy.sparse
    if int(num_intervals) != num_intervals or num_intervals < 1:
        raise ValueError(f"num_intervals: must be an integer >= 1, got {num_intervals}")
    nn = int(num_intervals)
    pr = _scalar_problem(problem)
    z = _normalise(pr)
    h = 1.0 / nn
    margin = z.jlim * h**2 / 8.0 if velocity_margin else 0.0
    vlim = z.vlim - margin
    # Variables: j (N), a (N+1), v (N+1), p (N+1), s (1). Position as a state too (rather than
    # one dense row for p(T)) keeps the constraint matrix banded, which HiGHS solves far faster.
    ja, aa, va, pa = 0, nn, 2 * nn + 1, 3 * nn + 2
    nvar = 4 * nn + 4
    k = np.arange(nn)
    rows, cols, vals = [], [], []

    def put(r, c, v):
        rows.append(np.broadcast_to(r, np.shape(c)).ravel())
        cols.append(np.ravel(c))
        vals.append(np.broadcast_to(v, np.shape(c)).ravel())

    put(k, aa + k + 1, 1.0)
    put(k, aa + k, -1.0)
    put(k, ja + k, -h)
    put(nn + k, va + k + 1, 1.0)
    put(nn + k, va + k, -1.0)
    put(nn + k, aa + k, -h)
    put(nn + k, ja + k, -(h**2) / 2)
    put(2 * nn + k, pa + k + 1, 1.0)
    put(2 * nn + k, pa + k, -1.0)
    put(2 * nn + k, va + k, -h)
    put(2 * nn + k, aa + k, -(h**2) / 2)
    put(2 * nn + k, ja + k, -(h**3) / 6)
    r0 = 3 * nn
    for row, var in enumerate((aa, aa + nn, va, va + nn, pa, pa + nn)):
        put(r0 + row, np.array([var]), 1.0)
    a_eq = sparse.csr_array(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(3 * nn + 6, nvar),
    )
    b_eq = np.concatenate([np.zeros(3 * nn), [z.a0, z.a1, z.v0, z.v1, 0.0, z.dp]])
    i = np.arange(nn + 1)
    ones = np.ones(nn + 1)
    a_ub = sparse.csr_array(
        (
            np.concatenate([ones, -ones, -ones, -ones]),
            (
                np.concatenate([i, i + nn + 1, i, i + nn + 1]),
                np.concatenate(
                    [aa + i, aa + i, np.full(nn + 1, nvar - 1), np.full(nn + 1, nvar - 1)]
                ),
            ),
        ),
        shape=(2 * nn + 2, nvar),
    )
    b_ub = np.zeros(2 * nn + 2)
    cost = np.zeros(nvar)
    cost[-1] = 1.0
    bounds = np.array(
        [(-z.jlim, z.jlim)] * nn
        + [(-z.alim, z.alim)] * (nn + 1)
        + [(-vlim, vlim)] * (nn + 1)
        + [(-np.inf, np.inf)] * (nn + 1)
        + [(0.0, z.alim)]
    )
    res = None
    if vlim > 0.0:
        res = _highs("continuous LP", cost, a_ub, b_ub, a_eq, b_eq, bounds, allowed=(0, 2))
    if res is not None and res.status == 0:
        status, r, x = "optimal", 0.0, res.x
    else:
        # Least violation: |j| <= jlim(1+r), |a| <= alim(1+r), |v| <= vlim(1+r), r >= 0.
        lim = np.concatenate([np.full(nn, z.jlim), np.full(nn + 1, z.alim), np.full(nn + 1, vlim)])
        nb = len(lim)
        idx = np.arange(nb)
        a_ub = sparse.csr_array(
            (
                np.concatenate([np.ones(nb), -lim, -np.ones(nb), -lim]),
                (
                    np.concatenate([idx, idx, idx + nb, idx + nb]),
                    np.concatenate([idx, np.full(nb, nvar - 1), idx, np.full(nb, nvar - 1)]),
                ),
            ),
            shape=(2 * nb, nvar),
        )
        b_ub = np.concatenate([lim, lim])
        bounds = [(None, None)] * (nvar - 1) + [(0.0, None)]
        res = _highs("least-violation LP", cost, a_ub, b_ub, a_eq, b_eq, bounds)
        status, r, x = "infeasible", float(res.x[-1]), res.x
    t = pr["duration"]
    jerk = x[ja : ja + nn]
    acc = x[aa : aa + nn + 1]
    vel = x[va : va + nn + 1]
    pos = x[pa : pa + nn + 1]
    return ContinuousSolution(
        status=status,
        peak_acceleration=float(np.max(np.abs(acc))) * z.aref,
        max_violation=r,
        times=np.linspace(0.0, t, nn + 1),
        position=pr["p0"] + pos * z.aref * t**2,
        velocity=vel * z.aref * t,
        acceleration=acc * z.aref,
        jerk=jerk * z.aref / t,
        velocity_error_bound=pr["jmax"] * (t / nn) ** 2 / 8.0,
    )


# --------------------------------------------------------------------------------------------
# Dense evaluation
# --------------------------------------------------------------------------------------------


def evaluate(problem: Any, coeffs: np.ndarray, t: np.ndarray):
    """Position, velocity, acceleration and jerk of Bernstein coefficients at times t.

    Direct Bernstein sums of the closed-form coefficients in the module docstring, in float64.

    Args:
      problem: segment fields broadcasting to shape (*batch,) (`SegmentProblem` or mapping);
        only p0, v0 and duration are used besides validation.
      coeffs: β, shape (*batch, n+1).
      t: times in [0, T], shape (num_times,) or (*batch, num_times).

    Returns:
      (position, velocity, acceleration, jerk), each of shape (*batch, num_times).

    >>> pr = dict(p0=1.0, v0=2.0, a0=3.0, p1=0, v1=0, a1=3.0, duration=2.0, vmax=9, amax=9,
    ...           jmax=9)
    >>> [x.tolist() for x in evaluate(pr, [3.0, 3.0, 3.0, 3.0], [2.0])]  # constant a = 3
    [[11.0], [8.0], [3.0], [0.0]]
    """
    pr = _batch_problem(problem)
    coeffs = np.asarray(coeffs, dtype=np.float64)
    if coeffs.ndim < 1 or coeffs.shape[-1] < 2:
        raise ValueError(f"coeffs: shape (*batch, n+1) with n >= 1 expected, got {coeffs.shape}")
    batch = np.broadcast_shapes(pr["duration"].shape, coeffs.shape[:-1])
    n = coeffs.shape[-1] - 1
    coeffs = np.broadcast_to(coeffs, (*batch, n + 1))
    dur = np.broadcast_to(pr["duration"], batch)[..., None]
    p0 = np.broadcast_to(pr["p0"], batch)[..., None]
    v0 = np.broadcast_to(pr["v0"], batch)[..., None]
    t = np.asarray(t, dtype=np.float64)
    tau = t / dur if t.ndim == 1 else np.broadcast_to(t, (*batch, t.shape[-1])) / dur
    fields = dict(duration=dur[..., 0], p0=p0[..., 0], v0=v0[..., 0])
    pos_c, vel_c, _, jerk_c = derived_coeffs(fields, coeffs)  # (*batch, n+3), (*batch, n+2), ...

    def bsum(c, m):
        return np.einsum("...tk,...k->...t", _basis(m, tau), c)

    return bsum(pos_c, n + 2), bsum(vel_c, n + 1), bsum(coeffs, n), bsum(jerk_c, n - 1)


def dense_check(problem: Any, coeffs: np.ndarray, num_points: int = 10001) -> DenseCheck:
    """Limits, peak |a| and boundary errors of Bernstein coefficients by dense evaluation.

    Args:
      problem: segment fields broadcasting to shape (*batch,).
      coeffs: β, shape (*batch, n+1).
      num_points: number of equally spaced evaluation times in [0, T], ends included.

    Returns:
      `DenseCheck`, fields of shape (*batch,).
    """
    pr = _batch_problem(problem)
    tau = np.linspace(0.0, 1.0, int(num_points))
    batch = np.broadcast_shapes(pr["duration"].shape, np.shape(coeffs)[:-1])
    dur = np.broadcast_to(pr["duration"], batch)
    p, v, a, j = evaluate(pr, coeffs, tau * dur[..., None])
    fields = {k: np.broadcast_to(pr[k], batch) for k in FIELDS}
    peak = np.max(np.abs(a), axis=-1)
    vm = np.max(np.abs(v), axis=-1)
    jm = np.max(np.abs(j), axis=-1)
    ends = (p[..., -1], v[..., -1], a[..., 0], a[..., -1])
    viol, err = _violation_and_boundary_error(fields, vm, peak, jm, ends)
    return DenseCheck(peak, vm, jm, viol, err)


def _violation_and_boundary_error(fields, vm, am, jm, ends):
    """The relative violation max(max|v| / vmax, max|a| / amax, max|jerk| / jmax, 1) - 1 and
    the boundary error relative to the segment's scale, max(|p0|, |p1|, |v0| T, |v1| T,
    amax T^2), of maxima (*batch,) and end values `ends` = (p(T), v(T), a(0), a(T));
    `dense_check` and `check_plans` both use it."""
    t = fields["duration"]
    viol = np.maximum.reduce(
        [vm / fields["vmax"] - 1.0, am / fields["amax"] - 1.0, jm / fields["jmax"] - 1.0,
         np.zeros(np.shape(vm))]
    )  # fmt: skip
    scale = np.maximum.reduce(
        [np.abs(fields["p0"]), np.abs(fields["p1"]), np.abs(fields["v0"]) * t,
         np.abs(fields["v1"]) * t, fields["amax"] * t**2]
    )  # fmt: skip
    p_end, v_end, a_start, a_end = ends
    err = np.maximum.reduce(
        [np.abs(p_end - fields["p1"]), np.abs(v_end - fields["v1"]) * t,
         np.abs(a_start - fields["a0"]) * t**2, np.abs(a_end - fields["a1"]) * t**2]
    )  # fmt: skip
    return viol, err / scale


# --------------------------------------------------------------------------------------------
# ruckig
# --------------------------------------------------------------------------------------------


def _ruckig_calculate(pr: dict[str, float], minimum_duration: float | None):
    ruckig = _require_ruckig()
    inp = ruckig.InputParameter(1)
    inp.current_position = [pr["p0"]]
    inp.current_velocity = [pr["v0"]]
    inp.current_acceleration = [pr["a0"]]
    inp.target_position = [pr["p1"]]
    inp.target_velocity = [pr["v1"]]
    inp.target_acceleration = [pr["a1"]]
    inp.max_velocity = [pr["vmax"]]
    inp.max_acceleration = [pr["amax"]]
    inp.max_jerk = [pr["jmax"]]
    if minimum_duration is not None:
        inp.minimum_duration = minimum_duration
    traj = ruckig.Trajectory(1)
    result = ruckig.Ruckig(1).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise ValueError(f"ruckig could not plan this segment: {result}")
    return traj


def time_optimal_duration(problem: Any) -> float:
    """Ruckig's jerk-limited time-optimal duration for one segment (its `duration` is ignored).

    >>> table1 = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0,
    ...               vmax=800.0, amax=400.0, jmax=200.0)
    >>> round(time_optimal_duration(table1), 3)
    5.238
    """
    return float(_ruckig_calculate(_scalar_problem(problem, need_duration=False), None).duration)


def _profile_pieces(traj):
    """Knot times, accelerations at knots and jerks of the piecewise-linear acceleration."""
    prof = traj.profiles[0][0]
    durations, jerks, accs = [], [], []
    for part in (prof.brake, prof.accel):
        if part.duration > 0.0:
            for dt, jj, aa in zip(part.t, part.j, part.a, strict=True):
                if dt > 0.0:
                    durations.append(dt)
                    jerks.append(jj)
                    accs.append(aa)
    durations += list(prof.t)
    jerks += list(prof.j)
    accs += list(prof.a[:-1])
    knots = np.concatenate([[0.0], np.cumsum(durations)])
    acc_knots = np.concatenate([accs, [prof.a[-1]]])
    return knots, acc_knots, np.asarray(jerks)


def ruckig_fixed_duration(
    problem: Any, duration: float | None = None, num_samples: int = 1001
) -> RuckigSolution:
    """Ruckig with ``minimum_duration = duration``: a jerk-limited trajectory ending at T.

    Ruckig returns a longer trajectory when no profile of its family reaches the target in
    exactly T (blocked duration intervals); `exact_duration` says which happened.

    Args:
      problem: one segment; `duration` defaults to its field.
      duration: requested duration T > 0.
      num_samples: number of equally spaced samples in [0, returned duration].

    Returns:
      `RuckigSolution`, samples of shape (num_samples,).
    """
    pr = _scalar_problem(problem, need_duration=duration is None)
    if duration is None:
        duration = pr["duration"]
    duration = float(duration)
    if not duration > 0.0 or not math.isfinite(duration):
        raise ValueError(f"duration: must be finite and > 0, got {duration}")
    traj = _ruckig_calculate(pr, duration)
    total = float(traj.duration)
    times = np.linspace(0.0, total, int(num_samples))
    states = np.array([[s[0] for s in traj.at_time(float(ti))] for ti in times])
    knots, acc_knots, jerks = _profile_pieces(traj)
    if abs(knots[-1] - total) <= 1e-9 * max(total, 1.0):
        piece = np.clip(np.searchsorted(knots, times, side="right") - 1, 0, len(jerks) - 1)
        jerk = jerks[piece]
        peak = float(np.max(np.abs(acc_knots)))
    else:  # pragma: no cover - a profile layout this module does not know: fall back to samples
        jerk = np.gradient(states[:, 2], times)
        peak = float(np.max(np.abs(states[:, 2])))
    return RuckigSolution(
        duration=total,
        exact_duration=bool(abs(total - duration) <= 1e-9 * duration),
        peak_acceleration=peak,
        times=times,
        position=states[:, 0],
        velocity=states[:, 1],
        acceleration=states[:, 2],
        jerk=jerk,
    )


# --------------------------------------------------------------------------------------------
# Random problems
# --------------------------------------------------------------------------------------------


def random_problems(
    seed: int,
    count: int,
    *,
    duration_factor: tuple[float, float] = (1.2, 3.0),
    scales: tuple[float, float] = (0.1, 1000.0),
    time_scales: tuple[float, float] = (0.1, 10.0),
    zero_fraction: float = 0.5,
) -> ProblemSet:
    """A seeded set of segments that each have a feasible continuous trajectory.

    Per problem: a length scale L log-uniform in `scales` and a time scale θ log-uniform in
    `time_scales`; limits vmax = u_v L/θ, amax = u_a L/θ², jmax = u_j L/θ³ with u log-uniform in
    [0.5, 2]; p0 = L·U(-1, 1), p1 = p0 + L·U(-4, 4). Each of v0, a0, v1, a1 is zero with
    probability `zero_fraction`, else uniform in ±0.8 of its limit; a state is redrawn unless the
    velocity stays strictly inside the limit while the boundary acceleration is ramped to zero at
    jmax (so no limit must be exceeded near either end). The duration is factor × t_opt, factor
    uniform in `duration_factor`, t_opt from ruckig; a problem is redrawn unless ruckig also
    plans it in exactly that duration, so a trajectory meeting every limit is known to exist.

    The draws are NumPy's and the same everywhere, but ruckig's accept-or-redraw decision on a
    problem at the edge of feasibility is floating-point arithmetic compiled for the machine, so
    a set can differ between CPUs from its first borderline draw on (seed 11, 300 problems:
    from problem 63 on, between two of the machines this project ran on). Keep the problems
    themselves where a set must be the same on every machine (`bench/core_quality.py` caches
    them with their LP optima).

    Args:
      seed: seed of numpy.random.default_rng.
      count: number of problems.
      duration_factor, scales, time_scales: (low, high) ranges as above.
      zero_fraction: probability of each zero boundary velocity or acceleration.

    Returns:
      `ProblemSet`: the ten `SegmentProblem` fields as float64 arrays of shape (count,), with
      attributes t_opt and duration_factor.

    >>> ps = random_problems(0, 3)
    >>> sorted(ps)[:3], ps["duration"].shape, bool(((ps["duration"] / ps.t_opt) >= 1.2).all())
    (['a0', 'a1', 'amax'], (3,), True)
    """
    for name, (lo, hi) in (
        ("duration_factor", duration_factor),
        ("scales", scales),
        ("time_scales", time_scales),
    ):
        if not (0.0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"{name}: need 0 < low <= high, got {(lo, hi)}")
    if duration_factor[0] < 1.0:
        raise ValueError(f"duration_factor: low must be >= 1, got {duration_factor}")
    if not 0.0 <= zero_fraction <= 1.0:
        raise ValueError(f"zero_fraction: must be in [0, 1], got {zero_fraction}")
    rng = np.random.default_rng(seed)
    rows: list[dict[str, float]] = []
    t_opts, factors = [], []

    def loguniform(lo, hi):
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    def boundary_state(vmax, amax, jmax, sign):
        while True:
            v = 0.0 if rng.uniform() < zero_fraction else rng.uniform(-0.8, 0.8) * vmax
            a = 0.0 if rng.uniform() < zero_fraction else rng.uniform(-0.8, 0.8) * amax
            # Velocity reached when a is ramped to 0 at full jerk (forward at the start,
            # backward at the end): must stay strictly inside the limit.
            v_ramp = v + sign * a * abs(a) / (2.0 * jmax)
            if abs(v_ramp) < 0.95 * vmax:
                return v, a

    while len(rows) < count:
        length = loguniform(*scales)
        theta = loguniform(*time_scales)
        vmax = loguniform(0.5, 2.0) * length / theta
        amax = loguniform(0.5, 2.0) * length / theta**2
        jmax = loguniform(0.5, 2.0) * length / theta**3
        v0, a0 = boundary_state(vmax, amax, jmax, +1.0)
        v1, a1 = boundary_state(vmax, amax, jmax, -1.0)
        p0 = length * rng.uniform(-1.0, 1.0)
        p1 = p0 + length * rng.uniform(-4.0, 4.0)
        pr = dict(p0=p0, v0=v0, a0=a0, p1=p1, v1=v1, a1=a1, vmax=vmax, amax=amax, jmax=jmax)
        factor = rng.uniform(*duration_factor)
        try:
            t_opt = float(_ruckig_calculate(pr, None).duration)
            t = factor * t_opt
            if abs(_ruckig_calculate(pr, t).duration - t) > 1e-9 * t:
                continue
        except (ValueError, _require_ruckig().RuckigError):
            # ruckig rejects some drawn states with its own error: draw again.
            continue
        pr["duration"] = t
        rows.append(pr)
        t_opts.append(t_opt)
        factors.append(factor)
    out = ProblemSet({k: np.array([r[k] for r in rows], dtype=np.float64) for k in FIELDS})
    out.t_opt = np.array(t_opts, dtype=np.float64)
    out.duration_factor = np.array(factors, dtype=np.float64)
    return out


# --------------------------------------------------------------------------------------------
# Independent verification (bench/verify.py, tests/test_reliability.py, tests/test_properties.py)
# --------------------------------------------------------------------------------------------
# Every plan is checked by a float64 evaluator written from the model's definition (Eq. 42-44):
# the continuous maxima of |v|, |a| and |jerk| over [0, T] (the largest of 257 equally spaced
# samples, then golden-section searches in the cells around the largest local maxima: a lower
# bound on the true maximum, at least the sampled one), the relative violation and the boundary
# error. It shares only the Bernstein basis with the LPs above.

# Tolerances of the guarantee, relative to the limit (violation) and to the segment's scale
# (boundary conditions). float32 plans are certified in float32 arithmetic, so the exact
# polynomial of the returned float32 coefficients may exceed a limit by rounding: a few hundred
# ulps of the largest term (|v0| + T sum|coeffs| / (n + 1) for the velocity).
VIOLATION_TOL = {"float32": 1e-5, "float64": 1e-9}
BOUNDARY_TOL = {"float32": 1e-5, "float64": 1e-11}
_CHECK_GRID = 257  # grid of `continuous_max_abs`
_GOLDEN_STEPS = 40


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
    """count problems: the first half from `random_problems`, the rest `stress_problems`."""
    half = count // 2
    blocks, sub = [], 0
    while sum(len(b["duration"]) for b in blocks) < half:
        # random_problems raises ruckig.RuckigError on about 1 problem in 1000 (its retry loop
        # catches only ValueError), so it is called in small blocks and a raising block's
        # seed is skipped; the result still depends only on `seed`.
        try:
            blocks.append(
                random_problems(seed * 100_003 + sub, 250, duration_factor=(1.0, 3.0))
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


def derived_coeffs(fields: dict[str, np.ndarray], coeffs: np.ndarray):
    """Bernstein coefficients of p, v, a and jerk in tau = t / T (Eq. 42-44), float64, for
    coefficients (*batch, n + 1) and fields p0, v0, duration of shape (*batch,); `evaluate`
    and `check_plans` both use it.

    v = v0 + T int_0^tau a: the antiderivative of sum_k c_k B_k^n is
    sum_{j} (sum_{k<j} c_k / (n + 1)) B_j^{n+1}; jerk = (1/T) da/dtau, da/dtau has coefficients
    n (c_{k+1} - c_k).
    """
    c = np.asarray(coeffs, np.float64)
    n = c.shape[-1] - 1
    t = np.asarray(fields["duration"])[..., None]
    zero = np.zeros_like(c[..., :1])
    v0, p0 = (np.asarray(fields[k])[..., None] for k in ("v0", "p0"))
    vel = v0 + t / (n + 1) * np.concatenate([zero, np.cumsum(c, -1)], -1)
    pos = p0 + t / (n + 2) * np.concatenate([zero, np.cumsum(vel, -1)], -1)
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
    grid = np.linspace(0.0, 1.0, _CHECK_GRID)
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
    h = 1.0 / (_CHECK_GRID - 1)
    lo = np.maximum(grid[i] - h, 0.0)
    hi = np.minimum(grid[i] + h, 1.0)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0

    def f(tau):
        return np.abs(np.einsum("bk,bk->b", _basis(m, tau), c))

    x1 = hi - ratio * (hi - lo)
    x2 = lo + ratio * (hi - lo)
    f1, f2 = f(x1), f(x2)
    best = np.maximum(f1, f2)
    for _ in range(_GOLDEN_STEPS):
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
    """Independent measurements of planned segments (this section's comment), each (B,)."""
    f = {k: np.asarray(fields[k], np.float64) for k in FIELDS}
    pos, vel, acc, jerk = derived_coeffs(f, coeffs)
    vm, am, jm = (continuous_max_abs(x) for x in (vel, acc, jerk))
    # End values of Bernstein polynomials are their last (first) coefficients.
    ends = (pos[:, -1], vel[:, -1], acc[:, 0], acc[:, -1])
    violation, err = _violation_and_boundary_error(f, vm, am, jm, ends)
    return dict(
        max_velocity=vm, peak_acceleration=am, max_jerk=jm, violation=violation,
        boundary_error=err,
    )  # fmt: skip


def verdict(fields, plan, dtype_name: str, index_offset: int = 0) -> dict:
    """Counts and extremes of one checked chunk of plans of `fields` (`merge_verdicts`
    combines chunks): the guarantee of README, "Guarantees", checked by `check_plans`."""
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


def merge_verdicts(a: dict | None, b: dict) -> dict:
    """Two chunks' verdicts as one (counts added, extremes kept, at most 20 failures)."""
    if a is None:
        return b
    out = {k: a[k] + b[k] for k in ("count", "feasible", "non_finite", "feasible_violating",
                                     "boundary_failures", "bound_failures")}  # fmt: skip
    for k in ("max_violation_feasible", "max_boundary_error", "max_peak_relative_error"):
        out[k] = max(a[k], b[k])
    out["failures"] = (a["failures"] + b["failures"])[:20]
    return out


def verdict_passed(v: dict) -> bool:
    """No non-finite output, false claim, boundary failure or bound below the measured."""
    return (v["non_finite"] == 0 and v["feasible_violating"] == 0 and v["boundary_failures"] == 0
            and v["bound_failures"] == 0)  # fmt: skip
