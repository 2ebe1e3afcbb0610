"""Tests of jaxqpso.reference: the exact LP references, ruckig baselines and random problems.

Every expected value here is derived independently of the module: boundary states by numerical
quadrature of a(t), the quintic from its own 6x6 monomial system, bounds from the ordering that
the models imply (sampled relaxation <= semi-infinite optimum <= convex-hull bound).
"""

import math

import numpy as np
import pytest
from scipy import integrate

import jaxqpso
from jaxqpso import reference

TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, vmax=800.0, amax=400.0, jmax=200.0
)
# Relative tolerance of comparisons between LP optima: HiGHS runs at 1e-10 in units where the
# optimum is of order 1.
LP_RTOL = 1e-7


def _row(ps, i):
    return {k: float(ps[k][i]) for k in reference.FIELDS}


@pytest.fixture(scope="module")
def problems():
    """A small fixed random set (seed 7) shared by several tests."""
    ps = reference.random_problems(7, 8)
    return [_row(ps, i) for i in range(8)]


def _bernstein_acc(coeffs, duration):
    """a(t) by a direct Bernstein sum written here, independent of reference.evaluate."""
    n = len(coeffs) - 1

    def acc(t):
        tau = t / duration
        return sum(
            c * math.comb(n, k) * (1 - tau) ** (n - k) * tau**k for k, c in enumerate(coeffs)
        )

    return acc


def test_boundary_conditions_by_evaluator_and_by_quadrature(problems):
    for pr in [dict(TABLE1, duration=6.0), *problems[:4]]:
        sol = reference.hull_lp(pr, degree=7, subdivisions=4)
        assert sol.status == "optimal"
        t_end = pr["duration"]
        p, v, a, _ = reference.evaluate(pr, sol.coeffs, np.array([0.0, t_end]))
        scale_p = max(abs(pr["p0"]), abs(pr["p1"]), pr["amax"] * t_end**2)
        assert a[0] == pytest.approx(pr["a0"], abs=1e-9 * pr["amax"])
        assert a[1] == pytest.approx(pr["a1"], abs=1e-9 * pr["amax"])
        assert v[1] == pytest.approx(pr["v1"], abs=1e-9 * pr["amax"] * t_end)
        assert p[1] == pytest.approx(pr["p1"], abs=1e-9 * scale_p)
        assert p[0] == pytest.approx(pr["p0"], abs=1e-12 * scale_p)
        # Independently: v(T) = v0 + ∫a and p(T) = p0 + v0 T + ∫ (T - t) a(t) dt.
        acc = _bernstein_acc(sol.coeffs, t_end)
        tol = 1e-11 * pr["amax"] * t_end
        dv, _ = integrate.quad(acc, 0.0, t_end, epsabs=tol, epsrel=1e-10)
        dp, _ = integrate.quad(
            lambda t, acc=acc, t_end=t_end: (t_end - t) * acc(t),
            0.0,
            t_end,
            epsabs=tol * t_end,
            epsrel=1e-10,
        )
        assert pr["v0"] + dv == pytest.approx(pr["v1"], abs=1e-8 * pr["amax"] * t_end)
        assert pr["p0"] + pr["v0"] * t_end + dp == pytest.approx(pr["p1"], abs=1e-8 * scale_p)


def test_evaluator_against_cumulative_simpson_and_finite_differences():
    pr = dict(TABLE1, duration=6.0)
    coeffs = reference.hull_lp(pr, degree=8, subdivisions=2).coeffs
    t = np.linspace(0.0, 6.0, 2001)
    p, v, a, j = reference.evaluate(pr, coeffs, t)
    acc = _bernstein_acc(coeffs, 6.0)
    np.testing.assert_allclose(a, [acc(x) for x in t], rtol=0, atol=1e-9 * 400)
    v_simpson = pr["v0"] + integrate.cumulative_simpson(a, x=t, initial=0.0)
    p_simpson = pr["p0"] + integrate.cumulative_simpson(v, x=t, initial=0.0)
    # Simpson's rule on a smooth degree-8 polynomial with h = 3e-3: error far below 1e-6.
    np.testing.assert_allclose(v, v_simpson, rtol=0, atol=1e-6 * 800)
    np.testing.assert_allclose(p, p_simpson, rtol=0, atol=1e-6 * 800 * 6)
    # Central differences, error O(h²) with h = 3e-3.
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(a, h)[1:-1], j[1:-1], rtol=0, atol=1e-3 * 200)
    np.testing.assert_allclose(np.gradient(p, h)[1:-1], v[1:-1], rtol=0, atol=1e-3 * 800)


def test_evaluator_batches_rows_independently(problems):
    sols = [reference.hull_lp(pr, 6, 2) for pr in problems[:3]]
    batch = {k: np.array([pr[k] for pr in problems[:3]]) for k in reference.FIELDS}
    coeffs = np.stack([s.coeffs for s in sols])
    times = np.linspace(0.0, 1.0, 7)[None, :] * batch["duration"][:, None]
    batched = reference.evaluate(batch, coeffs, times)
    for i, pr in enumerate(problems[:3]):
        single = reference.evaluate(pr, sols[i].coeffs, times[i])
        for got, want in zip(batched, single, strict=True):
            np.testing.assert_allclose(got[i], want, rtol=1e-13, atol=0)


def test_hull_solutions_meet_limits_by_dense_evaluation(problems):
    """Convex hull property: an optimal hull_lp plan meets every limit at 10,000 points, and its
    dense peak |a| is at most the LP objective (the hull bound)."""
    checked = 0
    for pr in problems:
        for n, s in ((5, 1), (6, 4), (9, 2), (10, 8)):
            sol = reference.hull_lp(pr, n, s)
            if sol.status != "optimal":
                continue
            checked += 1
            dense = reference.dense_check(pr, sol.coeffs, num_points=10_000)
            assert dense.max_violation <= 1e-9
            assert dense.peak_acceleration <= sol.peak_acceleration * (1 + 1e-9)
            assert dense.boundary_error <= 1e-10
    assert checked >= 20


def test_sampled_below_hull_and_hull_tightens_with_subdivision(problems):
    for pr in [dict(TABLE1, duration=5.5), *problems]:
        for n in (5, 7, 10):
            samp = reference.sampled_lp(pr, n, 2001)
            hulls = [reference.hull_lp(pr, n, s) for s in (8, 4, 1)]
            feasible = [h for h in hulls if h.status == "optimal"]
            if feasible:
                assert samp.status == "optimal"  # a relaxation of a feasible model
            # Once infeasible, coarser pieces stay infeasible (feasible sets are nested).
            statuses = [h.status for h in hulls]
            assert statuses == sorted(statuses, key=lambda x: x == "infeasible")
            peaks = [samp.peak_acceleration] + [h.peak_acceleration for h in feasible]
            assert all(
                lo <= hi * (1 + LP_RTOL) for lo, hi in zip(peaks[:-1], peaks[1:], strict=True)
            )
            viols = [samp.max_violation] + [h.max_violation for h in hulls]
            assert all(lo <= hi + 1e-8 for lo, hi in zip(viols[:-1], viols[1:], strict=True))
            for h in feasible:
                # The hull plan is feasible for all t, so its true peak bounds the sampled one.
                dense = reference.dense_check(pr, h.coeffs, num_points=4001)
                assert samp.peak_acceleration <= dense.peak_acceleration * (1 + LP_RTOL)


def test_least_violation_is_attained_and_minimal():
    """Table 1 at T = 5.5 is infeasible at degree 5; scaling the limits by (1 + r) makes it
    feasible, and by a little less than (1 + r) keeps it infeasible."""
    pr = dict(TABLE1, duration=5.5)
    sol = reference.hull_lp(pr, 5, 4)
    assert sol.status == "infeasible" and sol.max_violation > 1e-3
    assert np.isfinite(sol.coeffs).all() and np.isfinite(sol.peak_acceleration)

    def scaled(f):
        return dict(pr, vmax=pr["vmax"] * f, amax=pr["amax"] * f, jmax=pr["jmax"] * f)

    r = sol.max_violation
    assert reference.hull_lp(scaled((1 + r) * (1 + 1e-6)), 5, 4).status == "optimal"
    assert reference.hull_lp(scaled((1 + r) * (1 - 1e-4)), 5, 4).status == "infeasible"
    dense = reference.dense_check(scaled(1 + r), sol.coeffs, num_points=10_000)
    assert dense.max_violation <= 1e-8 and dense.boundary_error <= 1e-10


def test_continuous_optimum_below_polynomial_optima(problems):
    """Piecewise-constant jerk is at least as good as one polynomial: the grid optimum is below
    the hull bound, and below the sampled degree-10 optimum up to the grid's own error (1e-3
    relative at N = 500, where the N = 500 and N = 2000 optima differ by about 2e-4)."""
    for pr in [dict(TABLE1, duration=5.5), *problems[:4]]:
        cont = reference.continuous_optimum(pr, 500)
        assert cont.status == "optimal"
        for n in (5, 10):
            samp = reference.sampled_lp(pr, n, 2001)
            if samp.status == "optimal":
                assert cont.peak_acceleration <= samp.peak_acceleration * (1 + 1e-3)
            hull = reference.hull_lp(pr, n, 4)
            if hull.status == "optimal":
                assert cont.peak_acceleration <= hull.peak_acceleration * (1 + 1e-3)


def test_continuous_solution_is_a_valid_trajectory(problems):
    pr = problems[0]
    for margin in (False, True):
        cont = reference.continuous_optimum(pr, 400, velocity_margin=margin)
        assert cont.status == "optimal"
        h = pr["duration"] / 400
        # Integrate the returned jerk exactly here, independently of the LP's equalities.
        a = pr["a0"] + np.concatenate([[0.0], np.cumsum(h * cont.jerk)])
        v = pr["v0"] + np.concatenate([[0.0], np.cumsum(h * a[:-1] + h**2 / 2 * cont.jerk)])
        p = pr["p0"] + np.concatenate(
            [[0.0], np.cumsum(h * v[:-1] + h**2 / 2 * a[:-1] + h**3 / 6 * cont.jerk)]
        )
        scale = pr["amax"] * pr["duration"] ** 2 + abs(pr["p0"]) + abs(pr["p1"])
        np.testing.assert_allclose(a, cont.acceleration, atol=1e-7 * pr["amax"])
        assert a[-1] == pytest.approx(pr["a1"], abs=1e-7 * pr["amax"])
        assert v[-1] == pytest.approx(pr["v1"], abs=1e-7 * pr["amax"] * pr["duration"])
        assert p[-1] == pytest.approx(pr["p1"], abs=1e-7 * scale)
        assert np.abs(cont.jerk).max() <= pr["jmax"] * (1 + 1e-7)
        assert np.abs(a).max() == pytest.approx(cont.peak_acceleration, rel=1e-7)
        # Velocity between grid points: v is quadratic on each interval; check its extremes.
        tt = np.linspace(0.0, h, 11)
        v_fine = v[:-1, None] + a[:-1, None] * tt + cont.jerk[:, None] * tt**2 / 2
        excess = np.abs(v_fine).max() - pr["vmax"]
        assert excess <= (0.0 if margin else cont.velocity_error_bound) + 1e-7 * pr["vmax"]


def test_continuous_infeasible_below_time_optimal_duration(problems):
    pr = dict(problems[1])
    pr["duration"] = 0.95 * reference.time_optimal_duration(pr)
    cont = reference.continuous_optimum(pr, 300)
    assert cont.status == "infeasible"
    assert cont.max_violation > 0 and np.isfinite(cont.peak_acceleration)


def test_degree_three_is_the_classical_quintic():
    pr = dict(
        p0=0.3, v0=-1.5, a0=2.0, p1=4.0, v1=0.5, a1=-1.0, duration=2.5, vmax=1e3, amax=1e3, jmax=1e3
    )
    t_end = pr["duration"]
    # p(t) = Σ c_i t^i, i = 0..5, with p, p', p'' given at t = 0 and t = T.
    rows, rhs = [], []
    for t, (pp, vv, aa) in ((0.0, ("p0", "v0", "a0")), (t_end, ("p1", "v1", "a1"))):
        rows.append([t**i for i in range(6)])
        rows.append([i * t ** (i - 1) if i >= 1 else 0.0 for i in range(6)])
        rows.append([i * (i - 1) * t ** (i - 2) if i >= 2 else 0.0 for i in range(6)])
        rhs += [pr[pp], pr[vv], pr[aa]]
    c = np.linalg.solve(np.array(rows), np.array(rhs))
    t = np.linspace(0.0, t_end, 101)
    quintic_p = np.polynomial.polynomial.polyval(t, c)
    quintic_a = np.polynomial.polynomial.polyval(t, np.polynomial.polynomial.polyder(c, 2))
    for sol in (reference.hull_lp(pr, 3, 1), reference.sampled_lp(pr, 3, 11)):
        assert sol.status == "optimal"
        p, _, a, _ = reference.evaluate(pr, sol.coeffs, t)
        np.testing.assert_allclose(a, quintic_a, rtol=0, atol=1e-9 * np.abs(quintic_a).max())
        np.testing.assert_allclose(p, quintic_p, rtol=0, atol=1e-9 * np.abs(quintic_p).max())


def test_table1_peak_is_the_boundary_acceleration():
    """Table 1 at T = 6: |a(0)| = 350 is a lower bound for any plan, and degree 7 attains it."""
    pr = dict(TABLE1, duration=6.0)
    for sol in (reference.hull_lp(pr, 7, 4), reference.sampled_lp(pr, 7, 501)):
        assert sol.status == "optimal"
        assert sol.peak_acceleration == pytest.approx(350.0, rel=1e-8)
    cont = reference.continuous_optimum(pr, 300)
    assert cont.peak_acceleration == pytest.approx(350.0, rel=1e-8)


def test_ruckig_time_optimal_duration_reaches_the_target():
    t_opt = reference.time_optimal_duration(TABLE1)
    assert t_opt == pytest.approx(5.238, abs=1e-3)  # the value quoted in the paper notes
    for duration in (t_opt, 6.0, 9.0):
        sol = reference.ruckig_fixed_duration(TABLE1, duration, num_samples=2001)
        assert sol.exact_duration and sol.duration == pytest.approx(duration, rel=1e-12)
        assert sol.position[-1] == pytest.approx(-800.0, abs=1e-8 * 800)
        assert sol.velocity[-1] == pytest.approx(-50.0, abs=1e-8 * 800)
        assert sol.acceleration[-1] == pytest.approx(0.0, abs=1e-8 * 400)
        assert np.abs(sol.velocity).max() <= 800 * (1 + 1e-9)
        assert np.abs(sol.jerk).max() <= 200 * (1 + 1e-9)
        assert np.abs(sol.acceleration).max() <= sol.peak_acceleration * (1 + 1e-12)
        assert sol.peak_acceleration <= 400 * (1 + 1e-9)
        # The sampled jerk integrates to the sampled acceleration (trapezoid, piecewise const).
        a_int = sol.acceleration[0] + np.concatenate(
            [[0.0], np.cumsum(np.diff(sol.times) * sol.jerk[:-1])]
        )
        assert np.abs(a_int - sol.acceleration).max() <= 0.01 * 400
    # Below the time-optimal duration ruckig cannot finish in time.
    assert not reference.ruckig_fixed_duration(TABLE1, 0.9 * t_opt).exact_duration


def test_lp_scales_with_units():
    """Lengths × L and times × θ scale the optimum by L/θ² for L, θ from 1e-3 to 1e3."""
    base = dict(TABLE1, duration=6.0, a0=-200.0)
    ref7 = reference.hull_lp(base, 7, 4).peak_acceleration
    ref5 = reference.sampled_lp(base, 5, 401).peak_acceleration
    for length, theta in ((1e-3, 1e-3), (1e3, 1e-3), (1e-3, 1e3), (1e3, 1e3), (1e-3, 1.0)):
        f = {"p": length, "v": length / theta, "a": length / theta**2, "j": length / theta**3}
        # The first letter of each field names its unit (p0, v0, vmax, a0, amax, jmax).
        scaled = {k: val * f[k[0]] if k[0] in f else val for k, val in base.items()}
        scaled["duration"] = base["duration"] * theta
        got7 = reference.hull_lp(scaled, 7, 4).peak_acceleration / f["a"]
        got5 = reference.sampled_lp(scaled, 5, 401).peak_acceleration / f["a"]
        assert got7 == pytest.approx(ref7, rel=1e-7)
        assert got5 == pytest.approx(ref5, rel=1e-7)


def test_random_problems_are_feasible_for_ruckig_and_deterministic():
    ps = reference.random_problems(3, 300)
    again = reference.random_problems(3, 300)
    other = reference.random_problems(4, 300)
    for k in reference.FIELDS:
        assert ps[k].shape == (300,) and ps[k].dtype == np.float64
        np.testing.assert_array_equal(ps[k], again[k])
    assert not np.array_equal(ps["p1"], other["p1"])
    np.testing.assert_array_equal(ps.t_opt, again.t_opt)
    jaxqpso.SegmentProblem(**ps)  # the dict holds exactly the ten fields
    factor = ps["duration"] / ps.t_opt
    assert factor.min() >= 1.2 * (1 - 1e-12) and factor.max() <= 3.0 * (1 + 1e-12)
    # Boundary states strictly inside the limits; a mix of zero and non-zero states.
    for key, lim in (("v0", "vmax"), ("v1", "vmax"), ("a0", "amax"), ("a1", "amax")):
        assert (np.abs(ps[key]) < ps[lim]).all()
        zero = np.mean(ps[key] == 0.0)
        assert 0.3 < zero < 0.7  # zero_fraction = 0.5 on 300 draws
    # Length scale vmax²/amax spreads over at least three decades.
    spread = np.log10(ps["vmax"] ** 2 / ps["amax"])
    assert np.quantile(spread, 0.95) - np.quantile(spread, 0.05) > 3
    for i in range(0, 300, 15):
        pr = _row(ps, i)
        assert reference.time_optimal_duration(pr) == pytest.approx(ps.t_opt[i], rel=1e-12)
        sol = reference.ruckig_fixed_duration(pr, num_samples=501)
        assert sol.exact_duration
        assert sol.position[-1] == pytest.approx(pr["p1"], abs=1e-7 * (abs(pr["p1"]) + 1e-3))
        assert np.abs(sol.velocity).max() <= pr["vmax"] * (1 + 1e-9)
        assert sol.peak_acceleration <= pr["amax"] * (1 + 1e-9)


def test_bad_input_raises_value_error_naming_the_field():
    with pytest.raises(ValueError, match="duration"):
        reference.hull_lp(dict(TABLE1, duration=-1.0), 5)
    with pytest.raises(ValueError, match="jmax"):
        reference.sampled_lp(dict(TABLE1, duration=6.0, jmax=float("nan")), 5)
    with pytest.raises(ValueError, match="p1"):
        reference.continuous_optimum({k: v for k, v in TABLE1.items() if k != "p1"})
    with pytest.raises(ValueError, match="degree"):
        reference.hull_lp(dict(TABLE1, duration=6.0), 2)
    with pytest.raises(ValueError, match="subdivisions"):
        reference.hull_lp(dict(TABLE1, duration=6.0), 5, 0)
    batch = {k: np.full(3, v) for k, v in dict(TABLE1, duration=6.0).items()}
    batch["vmax"] = np.array([800.0, 0.0, 800.0])
    with pytest.raises(ValueError, match=r"vmax: row \(1,\)"):
        reference.dense_check(batch, np.zeros((3, 6)))
    with pytest.raises(ValueError, match="duration_factor"):
        reference.random_problems(0, 2, duration_factor=(0.5, 2.0))
