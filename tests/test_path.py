"""Tests of continuous-path planning (plan_path, sample_path) and the Stewart example's errors.

All swarm plans share one shape (K = 20 segments, J = 6 limbs) and one setting, so the segment
planner compiles once for the module; the plans use fixed keys.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso import SegmentProblem, evaluate, plan_segments
from jaxqpso._path import (
    PathError,
    certified_violation,
    plan_path,
    sample_path,
    tracking_fit,
    via_states,
)
from jaxqpso._spline import cubic_spline
from jaxqpso._stewart import (
    helix_limb_motion,
    helix_motion,
    helix_pose,
    pose_error,
    stewart_fk,
    stewart_platform,
)

K = 20
LIMITS = {"vmax": 150.0, "amax": 300.0, "jmax": 800.0}  # mm/s, mm/s^2, mm/s^3
SWARM = {}  # the planner's defaults


@pytest.fixture(scope="module")
def helix_case():
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        robot, motion = stewart_platform(), helix_motion()
        times = jnp.linspace(0.0, 10.0, K + 1)
        lengths, vel, acc, _ = helix_limb_motion(robot, motion, times)

        def target(t):
            return helix_limb_motion(robot, motion, t)[0]

        common = dict(velocities=vel, accelerations=acc, key=jax.random.key(0), **LIMITS)
        plans = {
            w: plan_path(times, lengths, target=target, tracking=w, **common, **SWARM)
            for w in (0.0, 0.5, 1.0)
        }
        dense = jnp.linspace(0.0, 10.0, 1201)
    finally:
        jax.config.update("jax_enable_x64", previous)
    return robot, motion, times, lengths, vel, acc, plans, dense


@pytest.fixture
def case(helix_case, x64):
    return helix_case


def test_shapes_and_via_states(case):
    _, _, times, lengths, vel, acc, plans, _ = case
    plan = plans[0.0]
    assert plan.coeffs.shape == (K, 6, 11)  # default degree 10
    assert plan.feasible.shape == plan.peak_acceleration.shape == (K, 6)
    assert plan.problems.duration.shape == (K, 6)
    # Consecutive segments share their via state.
    np.testing.assert_array_equal(plan.problems.p1[:-1], plan.problems.p0[1:])
    np.testing.assert_array_equal(plan.problems.v1[:-1], plan.problems.v0[1:])
    np.testing.assert_array_equal(plan.problems.a1[:-1], plan.problems.a0[1:])
    np.testing.assert_array_equal(plan.problems.p0, lengths[:-1])
    np.testing.assert_array_equal(plan.problems.v1, vel[1:])


@pytest.mark.parametrize("w", [0.0, 0.5, 1.0])
def test_continuity_at_via_points(case, w):
    _, _, times, lengths, vel, acc, plans, _ = case
    plan = plans[w]
    inner = times[1:-1]
    eps = 1e-7
    left = sample_path(plan, inner - eps)
    right = sample_path(plan, inner + eps)
    at = sample_path(plan, times)
    # p, v, a pass through the via states (to rounding) and are continuous: the jump over 2e-7 s
    # is at most 2e-7 times the next derivative (|v| < 100, |a| < 300, |jerk| <= 800).
    for k, (exact, bound) in enumerate(((lengths, 1e-9), (vel, 1e-8), (acc, 1e-7))):
        np.testing.assert_allclose(at[k], exact, atol=bound * 1e3)
        np.testing.assert_allclose(left[k], right[k], atol=[1e-4, 1e-4, 5e-4][k])


@pytest.mark.parametrize("w", [0.0, 0.5, 1.0])
def test_limits_hold_densely(case, w):
    *_, plans, dense = case
    plan = plans[w]
    assert bool(plan.feasible.all())
    np.testing.assert_array_equal(plan.max_violation, 0.0)
    _, v, a, j = sample_path(plan, dense)
    # feasible=True is certified for every t; the dense samples must agree (tiny rounding slack).
    assert float(jnp.max(jnp.abs(v))) <= LIMITS["vmax"] * (1 + 1e-9)
    assert float(jnp.max(jnp.abs(a))) <= LIMITS["amax"] * (1 + 1e-9)
    assert float(jnp.max(jnp.abs(j))) <= LIMITS["jmax"] * (1 + 1e-9)
    # The reported peaks bound the sampled |a| of each segment from above, tightly.
    np.testing.assert_array_less(
        float(jnp.max(jnp.abs(a))), float(plan.peak_acceleration.max()) * (1 + 1e-9)
    )


def test_sample_path_agrees_with_evaluate(case):
    *_, plans, _ = case
    plan = plans[0.0]
    rng = np.random.default_rng(0)
    t = jnp.asarray(np.sort(rng.uniform(0.0, 10.0, 50)))
    ours = sample_path(plan, t)
    seg = np.minimum((np.asarray(t) // 0.5).astype(int), K - 1)  # uniform 0.5 s segments
    for i in range(0, 50, 7):
        k = seg[i]
        prob = SegmentProblem(*(f[k] for f in plan.problems))
        ref = evaluate(prob, plan.coeffs[k], jnp.broadcast_to(t[i] - plan.times[k], (6, 1)))
        for o, r in zip(ours, ref, strict=True):
            np.testing.assert_allclose(o[i], r[:, 0], rtol=1e-12, atol=1e-9)


def test_stewart_error_figures(case):
    # Example 3, small float64 case (K = 20 samples of the 10 s helix). Errors against the exact
    # limb lengths of the target motion at dense times, and through FK against the exact pose.
    robot, motion, *_, plans, dense = case
    exact_lengths = helix_limb_motion(robot, motion, dense)[0]
    exact_pose = helix_pose(motion, dense)
    errors = {}
    for w, plan in plans.items():
        lengths = sample_path(plan, dense)[0]
        fk = stewart_fk(robot, lengths)
        assert bool(fk.converged.all())
        position, orientation = pose_error(fk.pose, exact_pose)
        limb = float(jnp.max(jnp.abs(lengths - exact_lengths)))
        errors[w] = (limb, float(position.max()), float(orientation.max()))
    # Measured: min-peak 6.9e-2 mm limb / 7.2e-2 mm position; tracking 2.8e-8 / 2.2e-8 mm.
    assert 1e-3 < errors[0.0][0] < 0.2 and errors[0.0][1] < 0.2
    assert errors[1.0][0] < 1e-6 and errors[1.0][1] < 1e-6 and errors[1.0][2] < 1e-8
    # Convexity of the blend: its deviation is at most the weighted sum of the ends'.
    assert errors[0.5][0] <= 0.5 * errors[0.0][0] + 0.5 * errors[1.0][0] + 1e-9
    peaks = {w: plans[w].peak_acceleration for w in plans}
    assert bool(jnp.all(peaks[0.5] <= 0.5 * peaks[0.0] + 0.5 * peaks[1.0] + 1e-9))
    # Minimum peak is what w = 0 buys: no segment's peak exceeds the tracking plan's by > 0.1 %.
    assert bool(jnp.all(peaks[0.0] <= peaks[1.0] * 1.001))


def test_positions_only_uses_the_spline(case):
    _, _, times, lengths, vel, *_ = case
    plan = plan_path(times, lengths, key=jax.random.key(1), **LIMITS, **SWARM)
    spline = cubic_spline(times, lengths)
    np.testing.assert_allclose(plan.problems.v0, spline.velocities[:-1], rtol=1e-14)
    np.testing.assert_allclose(plan.problems.a1, spline.accelerations[1:], rtol=1e-14)
    # At 20 samples the not-a-knot estimate is within about 2 % of the peak limb speed
    # (96 mm/s; measured 1.6 mm/s, mid-path where the motion is fastest). At the ends it misses
    # the rest state, which a spline clamped at v = 0 keeps exactly.
    assert float(jnp.max(jnp.abs(plan.problems.v0 - vel[:-1]))) < 2.0
    assert float(jnp.max(jnp.abs(plan.problems.v0[0]))) > 1e-6
    clamped = via_states(times, lengths, bc="clamped", end_velocities=(0.0, 0.0))[1]
    np.testing.assert_array_equal(clamped[jnp.asarray([0, -1])], 0.0)
    # Known velocities: accelerations from the not-a-knot spline through them.
    plan = plan_path(times, lengths, velocities=vel, key=jax.random.key(1), **LIMITS, **SWARM)
    np.testing.assert_allclose(
        plan.problems.a0, cubic_spline(times, vel).velocities[:-1], rtol=1e-14
    )
    assert bool(plan.feasible.all())


def test_tracking_fit_reproduces_polynomials(x64):
    # A degree-8 position polynomial is a degree-6 acceleration: inside the degree-8 model, so
    # the least-squares fit to its samples with its own boundary states is exact.
    p = np.polynomial.Polynomial([1.0, 2.0, 0.15, -0.4, 0.6, 0.05, -0.1, 0.02, 0.3])
    dp, ddp = p.deriv(1), p.deriv(2)
    duration = 0.8
    prob = SegmentProblem(
        p(0.0),
        dp(0.0),
        ddp(0.0),
        p(duration),
        dp(duration),
        ddp(duration),
        duration,
        10.0,
        10.0,
        10.0,
    )
    tau = np.linspace(0.05, 0.95, 10)
    fit = tracking_fit(prob, jnp.asarray(tau), jnp.asarray(p(tau * duration)), degree=8)
    dense = np.linspace(0.0, duration, 41)
    pos, _, acc, _ = evaluate(prob, fit, jnp.asarray(dense))
    np.testing.assert_allclose(pos, p(dense), atol=1e-12)
    np.testing.assert_allclose(acc, ddp(dense), atol=1e-9)


def test_certified_violation_bounds_dense_violation(x64):
    rng = np.random.default_rng(3)
    coeffs = jnp.asarray(rng.normal(size=(30, 8)) * rng.uniform(0.5, 8.0, size=(30, 1)))
    prob = SegmentProblem(
        0.0,
        jnp.asarray(rng.normal(size=30)),
        coeffs[:, 0],
        0.0,
        0.0,
        coeffs[:, -1],
        1.0,
        6.0,
        6.0,
        40.0,
    )
    viol, _ = certified_violation(prob, coeffs)
    _, v, a, j = evaluate(prob, coeffs, jnp.linspace(0.0, 1.0, 2001))
    dense = (
        jnp.maximum(
            jnp.maximum(jnp.max(jnp.abs(v), -1) / 6.0, jnp.max(jnp.abs(a), -1) / 6.0),
            jnp.max(jnp.abs(j), -1) / 40.0,
        )
        - 1
    )
    # An upper bound on the continuous violation, tight to 1e-2 on these random polynomials
    # (measured on 2,001 points), and zero only where the limits hold.
    assert bool(jnp.all(viol >= jnp.maximum(dense, 0.0) - 1e-12))
    assert bool(jnp.all(viol <= jnp.maximum(dense, 0.0) + 1e-2))
    assert bool(jnp.all((viol == 0) <= (dense <= 0)))
    assert 0 < int(jnp.sum(viol == 0)) < 30  # both cases occur in this seeded set


def test_sample_path_no_retrace_and_jit(case):
    *_, plans, dense = case

    @jax.jit
    @chex.assert_max_traces(n=1)
    def positions(plan, t):
        return sample_path(plan, t)[0]

    a = positions(plans[0.0], dense)
    b = positions(plans[1.0], dense)  # new data, same shapes
    np.testing.assert_allclose(a, sample_path(plans[0.0], dense)[0], rtol=1e-15)
    assert float(jnp.max(jnp.abs(a - b))) > 0


def test_float32_small_path():
    times = jnp.linspace(0.0, 2.0, 5)
    q = jnp.stack([jnp.sin(times), times**2], axis=1)
    # The defaults, as in plan_path's doctest: 8 segments plan in the default float32 tile
    # programme of tests/test_segment.py and the CLI tests.
    plan = plan_path(times, q, vmax=5.0, amax=5.0, jmax=20.0, key=jax.random.key(0))
    assert plan.coeffs.dtype == jnp.float32
    assert bool(plan.feasible.all())
    p, *_ = sample_path(plan, times)
    np.testing.assert_allclose(p, q, atol=1e-5)


def test_bad_input(case):
    _, _, times, lengths, vel, acc, plans, _ = case
    with pytest.raises(ValueError, match=r"times\[3\]"):
        plan_path(times.at[3].set(times[2]), lengths, key=jax.random.key(0), **LIMITS)
    with pytest.raises(ValueError, match="vmax"):
        plan_path(times, lengths, key=jax.random.key(0), vmax=jnp.ones(5), amax=1.0, jmax=1.0)
    with pytest.raises(ValueError, match="tracking"):
        plan_path(times, lengths, key=jax.random.key(0), tracking=1.5, **LIMITS)
    with pytest.raises(ValueError, match="target"):
        plan_path(times, lengths, key=jax.random.key(0), tracking=0.5, **LIMITS)
    with pytest.raises(ValueError, match="target"):
        plan_path(
            times,
            lengths,
            key=jax.random.key(0),
            tracking=1.0,
            target=lambda t: jnp.zeros((len(t), 2)),
            **LIMITS,
        )
    with pytest.raises(ValueError, match=r"t\[1\]"):
        sample_path(plans[0.0], jnp.asarray([1.0, 10.5]))


def test_spline_estimate_beyond_a_limit_is_reported_in_path_terms():
    """A via velocity the spline estimates beyond vmax is reported by joint, sample and time,
    says that the value is the spline's estimate, and what to do; not as a SegmentProblem
    field the user never wrote."""
    t = np.linspace(0.0, 1.0, 6)
    q = np.stack([t, np.sin(3 * t)], axis=1)
    with pytest.raises(PathError) as info:
        plan_path(t, q, vmax=[5.0, 1.5], amax=50.0, jmax=500.0, key=jax.random.key(0),
                  num_iters=3)
    err = info.value
    assert (err.joint, err.sample, err.time) == (1, 0, 0.0)
    assert err.source == "estimated by the cubic spline" and err.quantity == "velocity"
    assert float(err.value) > 1.5 and err.limit == "vmax"
    assert "SegmentProblem" not in str(err) and "slow the path near t = 0" in str(err)


def test_boundary_jerk_is_met_and_paths_can_be_c3(x64):
    """plan_segments(boundary_jerk=(j0, j1)) meets both end jerks to rounding and its plans are
    certified; plan_path(jerk_continuous=True) gives one jerk at every via from both sides
    (C3, 1e-9 of the peak jerk), where the default C2 path jumps there; both paths certified.
    A boundary jerk beyond jmax is refused by name and row."""
    t = np.linspace(0.0, 2.0, 7)
    q = np.stack([np.sin(2 * t), t**2 / 4], axis=1)
    kw = dict(vmax=3.0, amax=6.0, jmax=40.0, key=jax.random.key(0), solver="exact", tile=8)
    c2 = plan_path(t, q, **kw)
    c3 = plan_path(t, q, jerk_continuous=True, **kw)
    assert bool(jnp.all(c2.feasible)) and bool(jnp.all(c3.feasible))

    def end_jerks(plan):
        out = []
        for k in range(len(t) - 1):
            prob = jax.tree_util.tree_map(lambda x, k=k: x[k], plan.problems)
            ends = np.tile([[0.0, float(t[k + 1] - t[k])]], (2, 1))
            out.append(np.asarray(evaluate(prob, plan.coeffs[k], ends)[3]))
        return np.asarray(out)  # (K, J, 2): jerk at the start and the end of each segment

    j2, j3 = end_jerks(c2), end_jerks(c3)
    peak = np.abs(j3).max()
    assert np.abs(j3[1:, :, 0] - j3[:-1, :, 1]).max() <= 1e-9 * peak
    assert np.abs(j2[1:, :, 0] - j2[:-1, :, 1]).max() > 0.05 * np.abs(j2).max()
    # The same per segment: the requested end jerks, met exactly.
    probs = c3.problems
    j0 = 0.25 * probs.jmax
    seg = plan_segments(probs, key=jax.random.key(0), boundary_jerk=(j0, -j0), tile=8)
    got = end_jerks(c3._replace(coeffs=seg.coeffs))
    np.testing.assert_allclose(got[..., 0], np.asarray(j0), rtol=1e-9)
    np.testing.assert_allclose(got[..., 1], -np.asarray(j0), rtol=1e-9)
    assert bool(jnp.all(seg.feasible))
    too_big = (-j0).at[2, 1].set(2 * probs.jmax[2, 1])
    with pytest.raises(ValueError, match=r"boundary_jerk.j1\[2, 1\]: \|j1\| = 80 exceeds"):
        plan_segments(probs, key=jax.random.key(0), boundary_jerk=(j0, too_big), tile=8)


@pytest.mark.parametrize("jerk_ends", [False, True])
def test_second_grid_stage_keeps_the_free_coefficients(jerk_ends):
    """The finer grid of `ExchangeSettings.fine_grid` is laid out for the same degree and free
    coefficients as the first, with or without fixed end jerks (with them it was once built for
    two more coefficients, a shape error in the solve)."""
    from jaxqpso import _exchange as ex

    lay = ex.layout(8, 32, jerk_ends)
    fine = ex.fine_layout(lay, 64)
    want = ex.layout(8, 64, jerk_ends)
    assert (fine.d, fine.m) == (lay.d, lay.m) == (want.d, want.m)
    np.testing.assert_array_equal(fine.qc, want.qc)
    assert fine.tau.shape == (64,)
