"""Property tests (hypothesis) of the Bernstein segment model and of planned segments.

Each property is checked against an independent computation: power-basis polynomials from
NumPy (`numpy.polynomial`), Gauss-Legendre quadrature, dense float64 evaluation, and the NumPy
evaluator `jaxqpso.reference.check_plans` (which bench/verify.py runs at scale). Examples are
derandomised (fixed) and few, to keep the file within its time budget; thresholds are stated
next to each assertion.
"""

from math import comb

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial

from jaxqpso import SegmentProblem, _bernstein, evaluate, plan_segments, reference

FIELDS = reference.FIELDS
PROPERTY = settings(
    derandomize=True,
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# ---------------------------------------------------------------------------------------------
# Strategies
# ---------------------------------------------------------------------------------------------


def log_uniform(lo, hi):
    return st.floats(np.log10(lo), np.log10(hi)).map(lambda e: float(10.0**e))


@st.composite
def problems(draw):
    """One valid segment: limits over six decades, boundary states within (or on) the limits,
    durations from too short to long (feasibility is not required)."""
    length = draw(log_uniform(1e-3, 1e3))
    theta = draw(log_uniform(1e-2, 1e2))
    vmax = draw(st.floats(0.5, 2.0)) * length / theta
    amax = draw(st.floats(0.5, 2.0)) * length / theta**2
    jmax = draw(st.floats(0.5, 2.0)) * length / theta**3

    def state(limit):
        return draw(st.one_of(st.just(0.0), st.floats(-1.0, 1.0).map(lambda u: u * limit)))

    p0 = draw(st.floats(-1.0, 1.0)) * length
    p1 = p0 + draw(st.floats(-4.0, 4.0)) * length
    duration = theta * draw(st.floats(0.5, 6.0))
    return dict(
        p0=p0, v0=state(vmax), a0=state(amax), p1=p1, v1=state(vmax), a1=state(amax),
        duration=duration, vmax=vmax, amax=amax, jmax=jmax,
    )  # fmt: skip


coefficients = st.integers(3, 12).flatmap(
    lambda n: st.lists(st.floats(-1e3, 1e3), min_size=n + 1, max_size=n + 1)
)


def as_problem(rows, dtype):
    return SegmentProblem(*(jnp.asarray([r[k] for r in rows], dtype) for k in FIELDS))


def power_basis(c):
    """The Bernstein polynomial sum_k c_k C(n,k) (1-x)^(n-k) x^k in the power basis (NumPy)."""
    n = len(c) - 1
    x = Polynomial([0.0, 1.0])
    return sum(ck * comb(n, k) * (1 - x) ** (n - k) * x**k for k, ck in enumerate(c))


# ---------------------------------------------------------------------------------------------
# The closed-form model
# ---------------------------------------------------------------------------------------------


@PROPERTY
@given(problem=problems(), degree=st.integers(3, 12), z=st.lists(st.floats(-10, 10), min_size=9))
def test_particular_solution_and_null_space_meet_the_boundary_conditions(x64, problem, degree, z):
    """The minimum-norm particular solution meets a(0), a(T), v(T), p(T) (Eq. 37-39), and so does
    every point of the affine set c_p + N z the swarm searches: relative error <= 1e-9 of the
    segment's scale (float64), measured by the independent NumPy evaluator."""
    prob = as_problem([problem], jnp.float64)
    c_p = np.asarray(_bernstein.particular_coeffs(prob, degree, jnp.float64))
    _, null = _bernstein.affine_parametrisation(degree)
    z = np.asarray(z[: degree - 3])
    scale = problem["amax"]
    for c in (c_p, c_p + (null @ z)[None, :] * scale):
        err = reference.check_plans({k: np.array([problem[k]]) for k in FIELDS}, c)
        assert err["boundary_error"][0] <= 1e-9


@PROPERTY
@given(
    c=coefficients,
    duration=log_uniform(1e-2, 1e2),
    v0=st.floats(-100, 100),
    p0=st.floats(-100, 100),
    t=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5),
)
def test_closed_form_integrals_and_derivative_against_numpy_and_quadrature(
    x64, c, duration, v0, p0, t
):
    """Velocity and position of `evaluate` (Eq. 42-43) equal v0 + integral of a and p0 +
    integral of v by Gauss-Legendre quadrature of `evaluate`'s own a and v (exact for these
    degrees), and all four equal NumPy power-basis polynomials; jerk is da/dt. Relative error
    <= 1e-9 of each quantity's magnitude scale (float64)."""
    n = len(c) - 1
    prob = SegmentProblem(0.0, v0, 0.0, 0.0, 0.0, 0.0, duration, 1.0, 1.0, 1.0)
    prob = SegmentProblem(*(jnp.asarray(f, jnp.float64) for f in prob))
    prob = prob._replace(p0=jnp.asarray(p0, jnp.float64))
    times = np.asarray(t) * duration
    p, v, a, j = (np.asarray(x) for x in evaluate(prob, jnp.asarray(c, jnp.float64), times))
    acc = power_basis(c)  # a(tau)
    vel = v0 + duration * acc.integ()
    pos = p0 + duration * vel.integ()
    jerk = acc.deriv() / duration
    tau = np.asarray(t)
    amag = max(1.0, float(np.abs(c).max()))
    vmag = abs(v0) + duration * amag
    pmag = abs(p0) + duration * vmag
    np.testing.assert_allclose(a, acc(tau), rtol=0, atol=1e-9 * amag)
    np.testing.assert_allclose(v, vel(tau), rtol=0, atol=1e-9 * vmag)
    np.testing.assert_allclose(p, pos(tau), rtol=0, atol=1e-9 * pmag)
    np.testing.assert_allclose(j, jerk(tau), rtol=0, atol=1e-9 * amag * n**2 / duration)
    # Quadrature of the model's own acceleration and velocity on [0, t_i].
    nodes, weights = np.polynomial.legendre.leggauss(16)
    for ti, vi, pi in zip(times, v, p, strict=True):
        x = 0.5 * ti * (nodes + 1.0)
        _, vq, aq, _ = (np.asarray(y) for y in evaluate(prob, jnp.asarray(c), x))
        assert abs(v0 + 0.5 * ti * weights @ aq - vi) <= 1e-9 * vmag
        assert abs(p0 + 0.5 * ti * weights @ vq - pi) <= 1e-9 * pmag


@PROPERTY
@given(c=coefficients, pieces=st.integers(1, 8))
def test_subdivided_hull_bounds_dense_maximum_and_max_abs_is_exact(x64, c, pieces):
    """Convex hull (the certificate): the largest |coefficient| over `pieces` sub-intervals is
    >= max |a| on 4001 dense points, and refining to 2 x pieces never loosens it.
    `max_abs` is the continuous maximum: >= the dense maximum and within 1e-9 relative of the
    independent golden-section maximum of `reference.continuous_max_abs`."""
    n = len(c) - 1
    c = np.asarray(c)
    scale = max(float(np.abs(c).max()), 1e-300)
    # Dense values in Bernstein form (stable; the power-basis conversion loses ~1e-9 relative
    # for degree-12 coefficients of mixed sign, more than the 1e-12 tolerance here).
    dense = np.abs(_bernstein.basis_matrix(n, np.linspace(0.0, 1.0, 4001)) @ c).max()
    hull = np.abs(_bernstein.subdivision_matrix(n, pieces) @ c).max()
    finer = np.abs(_bernstein.subdivision_matrix(n, 2 * pieces) @ c).max()
    assert hull >= dense - 1e-12 * scale
    assert finer <= hull + 1e-12 * scale
    exact = float(_bernstein.max_abs(jnp.asarray(c[None, :], jnp.float64))[0])
    golden = float(reference.continuous_max_abs(c[None, :])[0])
    assert exact >= dense - 1e-12 * scale
    assert abs(exact - golden) <= 1e-9 * scale
    assert exact <= hull + 1e-12 * scale


# ---------------------------------------------------------------------------------------------
# Planned segments
# ---------------------------------------------------------------------------------------------


@settings(PROPERTY, max_examples=6)
@given(rows=st.lists(problems(), min_size=8, max_size=8))
def test_plans_meet_boundary_conditions_and_certified_limits(rows):
    """For 8 problems planned together (float32, default settings): boundary conditions within
    1e-5 of the scale; the certified peak_acceleration >= the measured max |a| (relative 1e-5); the
    reported max_violation bounds the measured violation; where feasible=True, the measured
    max |v|, |a|, |jerk| are within the limits (relative 1e-5, the float32 guarantee)."""
    plan = plan_segments(as_problem(rows, jnp.float32), key=jax.random.key(0))
    plan = jax.tree_util.tree_map(np.asarray, plan)
    seen = {k: np.asarray(np.asarray([r[k] for r in rows], np.float32), np.float64) for k in FIELDS}
    meas = reference.check_plans(seen, plan.coeffs)
    tol = reference.VIOLATION_TOL["float32"]
    assert np.all(np.isfinite(plan.coeffs)) and np.all(np.isfinite(plan.max_violation))
    assert np.all(meas["boundary_error"] <= reference.BOUNDARY_TOL["float32"])
    # + tiny: XLA:CPU flushes subnormal numbers to zero (a boundary acceleration of 1e-39).
    tiny = np.finfo(np.asarray(plan.peak_acceleration).dtype).tiny
    assert np.all(meas["peak_acceleration"] <= plan.peak_acceleration * (1 + tol) + tiny)
    assert np.all(1 + meas["violation"] <= (1 + plan.max_violation) * (1 + tol))
    assert np.all(meas["violation"][plan.feasible] <= tol)
