"""Tests of the C2 cubic spline used to estimate via velocities and accelerations."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import CubicSpline as ScipyCubicSpline

from jaxqpso._spline import cubic_spline, evaluate_spline

V_START, V_END = 0.7, -0.4


def scipy_bc(bc, num_joints):
    if bc == "clamped":
        return ((1, np.full(num_joints, V_START)), (1, np.full(num_joints, V_END)))
    return bc


def ours(times, values, bc):
    kw = {"end_velocities": (V_START, V_END)} if bc == "clamped" else {}
    return cubic_spline(times, values, bc=bc, **kw)


@pytest.mark.parametrize("bc", ["not-a-knot", "clamped", "natural"])
@pytest.mark.parametrize("num", [2, 3, 4, 7, 20])
def test_matches_scipy_float64(x64, bc, num):
    rng = np.random.default_rng(num)
    times = np.cumsum(rng.uniform(0.05, 2.0, num))
    values = rng.normal(size=(num, 3)) * 100
    spline = ours(jnp.asarray(times), jnp.asarray(values), bc)
    ref = ScipyCubicSpline(times, values, bc_type=scipy_bc(bc, 3))
    dense = np.linspace(times[0], times[-1], 301)
    for k, got in enumerate(evaluate_spline(spline, jnp.asarray(dense))):
        expected = ref(dense, k)
        np.testing.assert_allclose(
            got, expected, rtol=1e-10, atol=1e-9 * (1 + np.abs(expected).max())
        )
    np.testing.assert_allclose(spline.velocities, ref(times, 1), rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(spline.accelerations, ref(times, 2), rtol=1e-10, atol=1e-9)


def test_matches_scipy_float32():
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.5, 1.5, 12))
    values = rng.normal(size=(12, 4))
    spline = cubic_spline(jnp.asarray(times, jnp.float32), jnp.asarray(values, jnp.float32))
    assert spline.velocities.dtype == jnp.float32
    ref = ScipyCubicSpline(times, values, bc_type="not-a-knot")
    # float32 rounding (eps 1.2e-7) amplified by the solve and the 1/h factors.
    np.testing.assert_allclose(spline.velocities, ref(times, 1), atol=2e-5)
    np.testing.assert_allclose(spline.accelerations, ref(times, 2), atol=5e-5)


@pytest.mark.parametrize("bc", ["not-a-knot", "clamped"])
def test_reproduces_cubics(x64, bc):
    # Not-a-knot interpolates any cubic exactly; so does the clamped spline with the exact end
    # velocities. Non-uniform knots, two different cubics as two joints.
    times = jnp.asarray([0.0, 0.3, 1.1, 1.5, 2.6, 3.0, 4.2])

    def f(t):
        return jnp.stack([2 - t + 0.5 * t**2 - 0.3 * t**3, 4 * t**3 - t], axis=-1)

    def df(t):
        return jnp.stack([-1 + t - 0.9 * t**2, 12 * t**2 - 1], axis=-1)

    kw = {}
    if bc == "clamped":
        kw["end_velocities"] = (df(times[:1])[0], df(times[-1:])[0])
    spline = cubic_spline(times, f(times), bc=bc, **kw)
    dense = jnp.linspace(0.0, 4.2, 97)
    p, v, a, j = evaluate_spline(spline, dense)
    np.testing.assert_allclose(p, f(dense), atol=1e-12)
    np.testing.assert_allclose(v, df(dense), atol=1e-11)
    np.testing.assert_allclose(a, jnp.stack([1 - 1.8 * dense, 24 * dense], axis=-1), atol=1e-10)
    np.testing.assert_allclose(j, jnp.broadcast_to(jnp.asarray([-1.8, 24.0]), (97, 2)), atol=1e-9)
    np.testing.assert_allclose(spline.velocities, df(times), atol=1e-11)


def test_c2_continuity_at_knots(x64):
    rng = np.random.default_rng(1)
    times = jnp.asarray(np.cumsum(rng.uniform(0.2, 1.0, 9)))
    spline = cubic_spline(times, jnp.asarray(rng.normal(size=(9, 2))))
    eps = 1e-9
    left = evaluate_spline(spline, times[1:-1] - eps)
    right = evaluate_spline(spline, times[1:-1] + eps)
    # p, v, a are continuous: the jumps over 2e-9 s are of order 1e-9 times the next derivative.
    for k in range(3):
        np.testing.assert_allclose(left[k], right[k], atol=1e-6)
    # The jerk does jump (a C2, not C3, spline), except at the not-a-knot knots t_1 and t_{K-1}.
    jumps = np.abs(np.asarray(left[3] - right[3]))
    np.testing.assert_allclose(jumps[[0, -1]], 0.0, atol=1e-6)
    assert jumps[1:-1].max() > 1e-3
    # The knot states are the spline's own values there.
    at = evaluate_spline(spline, times)
    for k, field in enumerate(("positions", "velocities", "accelerations")):
        np.testing.assert_allclose(at[k], getattr(spline, field), atol=1e-9)


def test_observed_order_for_smooth_data(x64):
    # Not-a-knot on a uniform grid: the knot velocities converge at third order, the knot
    # accelerations at second order (observed over h = 1/4 .. 1/32 of a sine: about 3.3-3.5
    # and 2.3-2.5; the bounds leave room for the asymptotic rates 3 and 2 only).
    errors = []
    for num in (9, 17, 33, 65):
        times = jnp.linspace(0.0, 2.0, num)
        spline = cubic_spline(times, jnp.sin(3 * times)[:, None])
        errors.append(
            (
                float(jnp.max(jnp.abs(spline.velocities[:, 0] - 3 * jnp.cos(3 * times)))),
                float(jnp.max(jnp.abs(spline.accelerations[:, 0] + 9 * jnp.sin(3 * times)))),
            )
        )
    errors = np.asarray(errors)
    order = np.log2(errors[:-1] / errors[1:])
    assert order[:, 0].min() > 2.9, order
    assert order[:, 1].min() > 1.8, order


def test_shapes():
    times = jnp.linspace(0.0, 1.0, 5)
    spline = cubic_spline(times, times**2)
    assert spline.positions.shape == spline.accelerations.shape == (5, 1)
    outs = evaluate_spline(spline, jnp.zeros((2, 3)))
    assert all(o.shape == (2, 3, 1) for o in outs)
    spline = cubic_spline(times, jnp.zeros((5, 6)), bc="clamped", end_velocities=(0.0, jnp.ones(6)))
    assert spline.velocities.shape == (5, 6)
    np.testing.assert_allclose(spline.velocities[-1], 1.0)


def test_jit_vmap_no_retrace(x64):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def knot_states(times, values):
        spline = cubic_spline(times, values)
        return spline.velocities, evaluate_spline(spline, times[:-1] + 0.01)[2]

    rng = np.random.default_rng(2)
    times = jnp.asarray(np.cumsum(rng.uniform(0.2, 1.0, 8)))
    values = jnp.asarray(rng.normal(size=(8, 3)))
    v1, _ = knot_states(times, values)
    v2, _ = knot_states(times * 2, values + 1)  # new data, same shapes: no second trace
    # Scaling time by 2 halves the velocities; adding a constant changes nothing.
    np.testing.assert_allclose(v2, v1 / 2, atol=1e-12)
    # vmap over a batch of paths equals the one-by-one results.
    batch = jnp.stack([values, 2 * values, -values])
    vb = jax.vmap(lambda v: cubic_spline(times, v).velocities)(batch)
    np.testing.assert_allclose(vb, jnp.stack([v1, 2 * v1, -v1]), atol=1e-12)


def test_bad_input():
    times = jnp.asarray([0.0, 1.0, 1.0, 2.0])
    with pytest.raises(ValueError, match=r"times\[2\]"):
        cubic_spline(times, jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"values\[1\]"):
        cubic_spline(jnp.arange(4.0), jnp.asarray([[0.0], [jnp.nan], [0.0], [1.0]]))
    with pytest.raises(ValueError, match="values"):
        cubic_spline(jnp.arange(4.0), jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="bc"):
        cubic_spline(jnp.arange(4.0), jnp.zeros(4), bc="periodic")
    with pytest.raises(ValueError, match="end_velocities"):
        cubic_spline(jnp.arange(4.0), jnp.zeros(4), bc="clamped")
    with pytest.raises(ValueError, match=r"end_velocities\[1\]"):
        cubic_spline(
            jnp.arange(4.0), jnp.zeros((4, 2)), bc="clamped", end_velocities=(0, [1, 2, 3])
        )
    with pytest.raises(ValueError, match="at least 2"):
        cubic_spline(jnp.zeros(1), jnp.zeros(1))
