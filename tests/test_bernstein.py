"""The closed-form Bernstein model against numerical integration, differences and dense grids."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from jaxqpso import SegmentProblem, evaluate
from jaxqpso import _bernstein as bz


def _random_problem(rng, size):
    return SegmentProblem(
        p0=rng.normal(0, 5, size),
        v0=rng.normal(0, 2, size),
        a0=rng.normal(0, 3, size),
        p1=rng.normal(0, 5, size),
        v1=rng.normal(0, 2, size),
        a1=rng.normal(0, 3, size),
        duration=rng.uniform(0.5, 4.0, size),
        vmax=np.full(size, 1e3),
        amax=np.full(size, 1e3),
        jmax=np.full(size, 1e3),
    )


@pytest.mark.parametrize("degree", [3, 5, 8])
def test_closed_forms_match_integration_and_differentiation(x64, degree):
    rng = np.random.default_rng(degree)
    prob = _random_problem(rng, 4)
    coeffs = jnp.asarray(rng.normal(0, 3, (4, degree + 1)))
    t = np.linspace(0.0, 1.0, 4001)[None, :] * prob.duration[:, None]
    p, v, a, j = (np.asarray(x) for x in evaluate(prob, coeffs, jnp.asarray(t)))
    # v = v0 + int a, p = p0 + int v (Eq. 42-43), by Simpson's rule on a fine grid.
    v_num = prob.v0[:, None] + cumulative_simpson(a, x=t, axis=-1, initial=0.0)
    p_num = prob.p0[:, None] + cumulative_simpson(v, x=t, axis=-1, initial=0.0)
    np.testing.assert_allclose(v, v_num, rtol=0, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(p, p_num, rtol=0, atol=1e-9 * np.abs(v).max() * 4)
    # jerk = da/dt by central differences at interior points.
    h = 1e-5
    tm = jnp.asarray(t[:, 1:-1])
    _, _, a_plus, _ = evaluate(prob, coeffs, tm + h)
    _, _, a_minus, _ = evaluate(prob, coeffs, tm - h)
    j_num = (np.asarray(a_plus) - np.asarray(a_minus)) / (2 * h)
    np.testing.assert_allclose(j[:, 1:-1], j_num, rtol=1e-6, atol=1e-6 * np.abs(j).max())


@pytest.mark.parametrize("degree", [3, 4, 7, 10])
def test_particular_solution_meets_boundary_conditions_float64(x64, degree):
    rng = np.random.default_rng(10 + degree)
    prob = _random_problem(rng, 50)
    coeffs = bz.particular_coeffs(prob, degree)
    _, null = bz.affine_parametrisation(degree)
    # Any point of the affine set must meet them too.
    coeffs = coeffs + jnp.asarray(rng.normal(0, 3, (50, degree - 3))) @ jnp.asarray(null).T
    end = jnp.stack([jnp.zeros(50), jnp.asarray(prob.duration)], axis=-1)
    p, v, a, _ = (np.asarray(x) for x in evaluate(prob, coeffs, end))
    scale = 1 + np.abs(np.stack([prob.p0, prob.p1, prob.v0, prob.v1, prob.a0, prob.a1])).max(0)
    for got, want in [
        (p[:, 0], prob.p0),
        (p[:, 1], prob.p1),
        (v[:, 0], prob.v0),
        (v[:, 1], prob.v1),
        (a[:, 0], prob.a0),
        (a[:, 1], prob.a1),
    ]:
        assert np.all(np.abs(got - want) <= 1e-9 * scale)


def test_particular_solution_meets_boundary_conditions_float32():
    rng = np.random.default_rng(3)
    prob = SegmentProblem(*(np.asarray(f, np.float32) for f in _random_problem(rng, 50)))
    coeffs = bz.particular_coeffs(prob, 7)
    assert coeffs.dtype == jnp.float32
    end = jnp.stack([jnp.zeros(50), jnp.asarray(prob.duration)], axis=-1)
    p, v, a, _ = (np.asarray(x, np.float64) for x in evaluate(prob, coeffs, end))
    scale = 1 + np.abs(np.stack([prob.p0, prob.p1, prob.v0, prob.v1, prob.a0, prob.a1])).max(0)
    assert np.all(np.abs(p[:, 1] - prob.p1) <= 1e-4 * scale)
    assert np.all(np.abs(v[:, 1] - prob.v1) <= 1e-4 * scale)
    assert np.all(np.abs(a[:, 1] - prob.a1) <= 1e-4 * scale)


def test_quintic_is_the_classic_polynomial(x64):
    # Rest-to-rest quintic: p = p0 + D (10 s^3 - 15 s^4 + 6 s^5),
    # a = D / T^2 (60 s - 180 s^2 + 120 s^3).
    prob = SegmentProblem(1.0, 0.0, 0.0, 3.0, 0.0, 0.0, 2.0, 10.0, 10.0, 10.0)
    s = np.linspace(0, 1, 11)
    p, _, a, _ = evaluate(prob, bz.quintic_coeffs(prob), jnp.asarray(2.0 * s))
    np.testing.assert_allclose(p, 1 + 2 * (10 * s**3 - 15 * s**4 + 6 * s**5), atol=1e-12)
    np.testing.assert_allclose(a, 2 / 4 * (60 * s - 180 * s**2 + 120 * s**3), atol=1e-12)


@pytest.mark.parametrize("degree,pieces", [(5, 1), (7, 4), (9, 8)])
def test_subdivided_hull_contains_the_polynomial(x64, degree, pieces):
    rng = np.random.default_rng(degree * pieces)
    c = rng.normal(size=(200, degree + 1))
    hull = c @ bz.subdivision_matrix(degree, pieces).T
    tau = np.linspace(0, 1, 2001)
    values = np.asarray(
        bz.bernstein_eval(jnp.asarray(c), jnp.asarray(np.broadcast_to(tau, (200, 2001))))
    )
    for i in range(pieces):
        block = hull[:, i * (degree + 1) : (i + 1) * (degree + 1)]
        inside = (tau >= i / pieces) & (tau <= (i + 1) / pieces)
        assert np.all(values[:, inside].max(-1) <= block.max(-1) + 1e-12)
        assert np.all(values[:, inside].min(-1) >= block.min(-1) - 1e-12)
        # The end coefficients of each piece are the polynomial's values there (interpolation).
        np.testing.assert_allclose(block[:, 0], values[:, inside][:, 0], atol=1e-12)


def test_gram_matrix_integrates_products(x64):
    n = 6
    tau = np.linspace(0, 1, 20001)
    basis = np.asarray(bz.bernstein_basis(n, jnp.asarray(tau)))
    numeric = np.trapezoid(basis[:, :, None] * basis[:, None, :], tau, axis=0)
    np.testing.assert_allclose(bz.gram_matrix(n), numeric, atol=1e-8)


def test_max_abs_is_the_continuous_maximum(x64):
    rng = np.random.default_rng(7)
    c = jnp.asarray(rng.normal(size=(300, 8)))
    tau = np.linspace(0, 1, 100001)
    dense = np.abs(np.asarray(c) @ np.asarray(bz.bernstein_basis(7, jnp.asarray(tau))).T).max(-1)
    got = np.asarray(bz.max_abs(c))
    # Never below a dense sample, and no more than rounding above the dense maximum.
    assert np.all(got >= dense - 1e-12)
    assert np.all(got - dense <= 1e-8 * dense)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_chained_powers_trace_the_same_bits(x64, dtype):
    """Inside `_kernels.cpu_forms` (programmes traced for the CPU: every stage of a tile programme)
    basis_values builds its powers as chains of products, not as the masked product reduction:
    the same values and derivatives bit for bit, compiled with every set of CPU options the
    tile programmes use, and no product reduction left in the traced programme."""
    from jaxqpso import _kernels as kn
    from jaxqpso._segment import _cpu_options

    rng = np.random.default_rng(5)
    tau = jnp.asarray(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 126)]), dtype)
    c = jnp.asarray(rng.normal(size=12), dtype)

    def value(t):
        return jnp.sum(bz.basis_values(11, t) * c[:, None], axis=0)

    def run(t):
        return bz.basis_values(11, t), jax.grad(lambda t: value(t).sum())(t)

    def traced():
        return str(jax.make_jaxpr(lambda t: bz.basis_values(11, t))(tau))

    plain = jax.jit(lambda t: run(t))(tau)
    assert "reduce_prod" in traced()
    for options in (None, _cpu_options("exact", 512), _cpu_options("exact", 8)):
        with kn.cpu_forms():
            assert "reduce_prod" not in traced()
            chained = jax.jit(lambda t: run(t), compiler_options=options)(tau)
        for a, b in zip(plain, chained, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert "reduce_prod" in traced()  # the context is left


def test_evaluate_is_jittable_and_broadcasts_times():
    prob = SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, jnp.array([1.0, 2.0]), 10.0, 10.0, 100.0)
    coeffs = bz.quintic_coeffs(prob.broadcast())
    out = jax.jit(evaluate)(prob, coeffs, jnp.linspace(0, 1, 5))
    assert all(x.shape == (2, 5) for x in out)
    assert out[0].dtype == jnp.float32


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_basis_values_are_the_chained_products_and_differentiate(x64, dtype):
    """basis_values (the exchange's and the certificate's evaluation at moving points): the
    values are those of the chain C(n, k) * (t * t * ...) * ((1 - t) * (1 - t) * ...) in
    NumPy, traced or at known points (up to subnormals, which XLA:CPU flushes to zero), exact
    at 0 and 1; d/dt of sum_k c_k B_k(t) equals the derivative's Bernstein form
    n sum_k (c_(k+1) - c_k) B_(k, n-1)(t) (1e-12 of its largest coefficient in float64, 1e-5
    in float32), and the second derivative likewise."""
    rng = np.random.default_rng(3)
    tau = np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 254)]).astype(dtype)
    tiny = np.finfo(dtype).tiny

    def flush(x):  # XLA:CPU flushes subnormal results to zero, NumPy keeps them
        x = np.asarray(x)
        return np.where(np.abs(x) < tiny, 0.0, x).astype(dtype)
    for n in (1, 7, 10, 12):
        one = np.ones_like(tau)
        up, down = [one], [one]
        for _ in range(n):
            up.append(up[-1] * tau)
            down.append(down[-1] * (one - tau))
        binom = bz._binomials(n).astype(dtype)
        chain = np.stack([binom[k] * up[k] * down[n - k] for k in range(n + 1)])
        traced = jax.jit(bz.basis_values, static_argnums=0)(n, jnp.asarray(tau))
        known = bz.basis_values(n, np.asarray(tau))
        np.testing.assert_array_equal(flush(traced), flush(chain))
        np.testing.assert_array_equal(flush(known), flush(chain))
        assert np.asarray(traced)[:, 0].tolist() == [1.0] + [0.0] * n
        assert np.asarray(traced)[:, 1].tolist() == [0.0] * n + [1.0]

    n = 10
    c = jnp.asarray(rng.normal(size=n + 1), dtype)
    d1 = n * (c[1:] - c[:-1])
    d2 = (n - 1) * (d1[1:] - d1[:-1])
    t = jnp.asarray(rng.uniform(0.05, 0.95, 64), dtype)

    def value(t):
        return jnp.sum(bz.basis_values(n, t) * c, axis=0)

    grad = jax.jit(jax.vmap(jax.grad(value)))(t)
    hess = jax.jit(jax.vmap(jax.jacfwd(jax.grad(value))))(t)
    tol = 1e-12 if dtype == "float64" else 1e-5
    want1 = jnp.sum(bz.basis_values(n - 1, t) * d1[:, None], axis=0)
    want2 = jnp.sum(bz.basis_values(n - 2, t) * d2[:, None], axis=0)
    scale1, scale2 = float(jnp.max(jnp.abs(d1))), float(jnp.max(jnp.abs(d2)))
    np.testing.assert_allclose(np.asarray(grad), np.asarray(want1), rtol=0, atol=tol * scale1)
    np.testing.assert_allclose(np.asarray(hess), np.asarray(want2), rtol=0, atol=tol * scale2)
