"""PSO (Eq. 7-9): the update against hand-computed numbers, the inertia schedule, convergence."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxqpso
from jaxqpso._pso import pso_update


def test_update_matches_hand_computation():
    # Particle 0: v = 0.5*[1,-1] + 2*[0.5,0.25]*([1,1]-[0,0]) + 2*[0.25,0.5]*([2,0]-[0,0])
    #             = [0.5,-0.5] + [1,0.5] + [1,0] = [2.5, 0];  x = [2.5, 0].
    # Particle 1 sits on its personal best: v = 0.5*[0,0] + 0 + 2*[1,0.5]*([2,0]-[1,2])
    #             = [2, -2];  x = [3, 0].
    x = jnp.array([[0.0, 0.0], [1.0, 2.0]])
    v = jnp.array([[1.0, -1.0], [0.0, 0.0]])
    p = jnp.array([[1.0, 1.0], [1.0, 2.0]])
    g = jnp.array([2.0, 0.0])
    r1 = jnp.array([[0.5, 0.25], [0.3, 0.7]])
    r2 = jnp.array([[0.25, 0.5], [1.0, 0.5]])
    new_x, new_v = pso_update(x, v, p, g, 0.5, 2.0, 2.0, r1, r2, jnp.array([10.0, 10.0]))
    np.testing.assert_allclose(new_v, [[2.5, 0.0], [2.0, -2.0]], rtol=1e-6)
    np.testing.assert_allclose(new_x, [[2.5, 0.0], [3.0, 0.0]], rtol=1e-6)
    # With the clamp vmax = [2, 1]: v0 = [2, 0], v1 = [2, -1].
    new_x, new_v = pso_update(x, v, p, g, 0.5, 2.0, 2.0, r1, r2, jnp.array([2.0, 1.0]))
    np.testing.assert_allclose(new_v, [[2.0, 0.0], [2.0, -1.0]], rtol=1e-6)
    np.testing.assert_allclose(new_x, [[2.0, 0.0], [3.0, 1.0]], rtol=1e-6)


def test_inertia_weight_follows_eq9():
    # With c1 = c2 = 0 the velocity update is V <- w(t) V, so one step from V = 1 reads w(t).
    # Eq. 9: w(t) = (0.9 - 0.4)(T - t)/T + 0.4 with T = 10: w(0) = 0.9, w(5) = 0.65, w(10) = 0.4.
    init, step = jaxqpso.pso(lambda x: jnp.sum(x**2), 4, 10, c1=0.0, c2=0.0, vmax_fraction=1.0)
    lo, hi = -10 * jnp.ones(2), 10 * jnp.ones(2)
    state = init(jax.random.key(0), lo, hi)
    state = state._replace(positions=jnp.zeros((4, 2)), velocities=jnp.ones((4, 2)))
    for t, w in [(0, 0.9), (5, 0.65), (10, 0.4)]:
        out = step(jax.random.key(1), state._replace(iteration=jnp.int32(t)), lo, hi)
        np.testing.assert_allclose(out.velocities, w * np.ones((4, 2)), rtol=1e-6)


def test_pso_converges_on_sphere():
    # Fixed keys; threshold: every one of 4 seeds gets the 5-D Sphere on [-5, 5]^5 below 1e-6
    # in 300 iterations of 32 particles (a loose bound: standard PSO usually gets far lower).
    def run(key):
        lo, hi = -5 * jnp.ones(5), 5 * jnp.ones(5)
        return jaxqpso.minimize(
            lambda x: jnp.sum(x**2), lo, hi, key=key, method="pso", num_iters=300
        ).fun

    out = jax.jit(jax.vmap(run))(jax.random.split(jax.random.key(3), 4))
    assert np.all(np.asarray(out) < 1e-6), out
