"""QPSO (Eq. 10-31): the update against hand-computed numbers, schedules, convergence."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

import jaxqpso
from jaxqpso._qpso import qpso_update


def test_update_matches_hand_computation():
    # C = mean(P) = [2]; ln(1/u) = [1, 2]; signs +1 (draw < 1/2) and -1.
    # Particle 0: p = 0.5*1 + 0.5*1 = 1;    x = 1 + 0.5*|2 - 0|*1 = 2.
    # Particle 1: p = 0.25*3 + 0.75*1 = 1.5; x = 1.5 - 0.5*|2 - 4|*2 = -0.5.
    x = jnp.array([[0.0], [4.0]])
    p = jnp.array([[1.0], [3.0]])
    g = jnp.array([1.0])
    phi = jnp.array([[0.5], [0.25]])
    u = jnp.exp(-jnp.array([[1.0], [2.0]]))
    s = jnp.array([[0.1], [0.9]])
    out = qpso_update(x, p, g, jnp.float32(0.5), phi, u, s)
    np.testing.assert_allclose(out, [[2.0], [-0.5]], rtol=1e-6)


def test_alpha_zero_moves_each_particle_onto_its_attractor():
    # alpha = 0 leaves X' = p = phi P_i + (1 - phi) G: between P_i and G in every coordinate.
    init, step = jaxqpso.qpso(lambda x: jnp.sum(x**2), 8, 10, alpha=0.0)
    lo, hi = -jnp.ones(3), jnp.ones(3)
    state = init(jax.random.key(0), lo, hi)
    state = state._replace(positions=state.positions + 0.5)  # away from the attractors
    out = step(jax.random.key(1), state, lo, hi)
    a = np.minimum(state.pbest_positions, state.gbest_position)
    b = np.maximum(state.pbest_positions, state.gbest_position)
    assert np.all((out.positions >= a) & (out.positions <= b))
    assert not np.allclose(out.positions, state.pbest_positions)


def test_alpha_accepts_optax_schedules_and_default_is_linear():
    # An explicit optax.linear_schedule(1.0, 0.5, T) must give the same run as the default.
    fun = lambda x: jnp.sum((x - 0.2) ** 2)  # noqa: E731
    lo, hi = -jnp.ones(2), jnp.ones(2)
    key = jax.random.key(4)
    a = jaxqpso.minimize(fun, lo, hi, key=key, method="qpso", num_iters=30)
    b = jaxqpso.minimize(
        fun, lo, hi, key=key, method="qpso", num_iters=30,
        alpha=optax.linear_schedule(1.0, 0.5, 30),
    )
    c = jaxqpso.minimize(
        fun, lo, hi, key=key, method="qpso", num_iters=30, alpha=optax.constant_schedule(1.0)
    )
    np.testing.assert_array_equal(a.history, b.history)
    assert not np.array_equal(a.history, c.history)


def test_qpso_converges_on_shifted_sphere(x64):
    # Fixed keys; threshold: 4 of 4 seeds below 1e-10 on the 10-D Sphere shifted by o in the
    # box [-100, 100]^10, 40 particles, 1000 iterations (QPSO is translation invariant).
    o = jax.random.uniform(jax.random.key(7), (4, 10), jnp.float64, -80.0, 80.0)

    def run(key, o):
        lo, hi = -100 * jnp.ones(10), 100 * jnp.ones(10)
        return jaxqpso.minimize(
            lambda x, o: jnp.sum((x - o) ** 2), lo, hi, key=key, method="qpso",
            num_particles=40, num_iters=1000, args=o,
        ).fun

    out = jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(8), 4), o)
    assert np.all(np.asarray(out) < 1e-10), out
