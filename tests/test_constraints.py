"""Deb's feasibility rules, NaN handling and constrained minimisation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxqpso
from jaxqpso._swarm_common import deb_argbest, deb_order, deb_rank

NAN = float("nan")


@pytest.mark.parametrize(
    "a, b, a_better",
    [
        ((1.0, 0.0), (2.0, 0.0), True),    # both feasible: lower objective
        ((2.0, 0.0), (1.0, 0.0), False),
        ((1.0, 0.0), (1.0, 0.0), False),   # a tie is not better
        ((9.0, 0.0), (-9.0, 0.1), True),   # feasible beats infeasible
        ((-9.0, 0.1), (9.0, 0.0), False),
        ((5.0, 0.2), (-5.0, 0.3), True),   # both infeasible: lower violation
        ((-5.0, 0.3), (5.0, 0.2), False),
        ((1.0, 0.0), (NAN, 0.0), True),    # NaN objective is worst
        ((NAN, 0.0), (1.0, 5.0), False),
        ((1.0, 9.0), (0.0, NAN), True),    # NaN violation is worst
        ((NAN, 0.0), (NAN, 0.0), False),
    ],
)
def test_deb_better_table(a, b, a_better):
    assert bool(jaxqpso.deb_better(*map(jnp.float32, a), *map(jnp.float32, b))) is a_better


def test_deb_argbest_and_order():
    f = jnp.array([3.0, NAN, -1.0, 0.5, 2.0])
    v = jnp.array([0.0, 0.0, 0.2, 0.0, 0.1])
    assert int(deb_argbest(f, v)) == 3
    np.testing.assert_array_equal(deb_order(f, v), [3, 0, 4, 2, 1])
    # No feasible point: least violation wins.
    assert int(deb_argbest(f, jnp.array([0.5, 0.05, 0.2, 0.3, 0.1]))) == 4


def test_deb_rank_is_the_inverse_of_the_stable_order():
    # The sort-free rank against the lexsort order, on sets with ties, NaN, inf and no
    # feasible point; values drawn from a few levels so that ties are common.
    np.testing.assert_array_equal(
        deb_rank(jnp.array([3.0, NAN, -1.0, 0.5, 2.0]), jnp.array([0.0, 0.0, 0.2, 0.0, 0.1])),
        [1, 4, 3, 0, 2],
    )
    rng = np.random.default_rng(0)
    levels = np.array([-1.0, 0.0, 0.5, 2.0, np.inf, NAN])
    for _ in range(50):
        f = jnp.asarray(rng.choice(levels, 16), jnp.float32)
        v = jnp.asarray(rng.choice(np.array([0.0, 0.0, 0.1, 0.3, NAN]), 16), jnp.float32)
        order = np.asarray(deb_order(f, v))
        rank = np.asarray(deb_rank(f, v))
        np.testing.assert_array_equal(rank[order], np.arange(16))


def test_constrained_minimum_on_the_disc():
    # min x0 + x1 s.t. x0^2 + x1^2 <= 1: optimum -sqrt(2) at (-1, -1)/sqrt(2).
    # Threshold: feasible and within 1e-3 of -sqrt(2) for each of 4 seeds (float32).
    def fun(x):
        return x[0] + x[1], jnp.maximum(jnp.sum(x**2) - 1.0, 0.0)

    def run(key):
        return jaxqpso.minimize(fun, -2 * jnp.ones(2), 2 * jnp.ones(2), key=key, num_iters=200)

    res = jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(0), 4))
    assert np.all(res.feasible)
    np.testing.assert_allclose(res.fun, -np.sqrt(2.0), atol=1e-3)


def test_nan_region_is_avoided():
    # NaN objective for x0 > 0; the best finite value is at x = (0, 0.5) on the boundary.
    def fun(x):
        return jnp.where(x[0] > 0, jnp.nan, (x[0] - 1.0) ** 2 + (x[1] - 0.5) ** 2)

    res = jaxqpso.minimize(fun, -jnp.ones(2), jnp.ones(2), key=jax.random.key(1), num_iters=150)
    assert np.isfinite(res.fun) and res.x[0] <= 0
    np.testing.assert_allclose(res.fun, 1.0, atol=1e-3)


def test_history_violation_reaches_feasibility_from_an_infeasible_start():
    # Feasible set |x - 0.7| <= 0.01 per coordinate is a tiny part of the box; the swarm
    # usually starts with no feasible particle and must get there by lowering the violation.
    def fun(x):
        return jnp.sum(x), jnp.sum(jnp.maximum(jnp.abs(x - 0.7) - 0.01, 0.0))

    res = jaxqpso.minimize(fun, -jnp.ones(3), jnp.ones(3), key=jax.random.key(2), num_iters=150)
    hv = np.asarray(res.history_violation)
    assert hv[0] > 0 and bool(res.feasible)
    assert np.all(np.diff(hv) <= 0)
    np.testing.assert_allclose(res.fun, 3 * 0.69, atol=1e-3)
