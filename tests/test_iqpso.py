"""IQPSO (Eq. 32-35): each piece against hand-computed numbers, invariance, statistics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxqpso
from jaxqpso._iqpso import evolution_speed, group_dispersion, iqpso_update, natural_selection
from jaxqpso._swarm_common import redraw_out_of_bounds


def test_evolution_speed_hand_case_and_invariance():
    # Ranks of [3, 1, 2, NaN] are [2, 0, 1, 3] (NaN is worst); ip = 1 / (1 + s * rank / 3).
    f = jnp.array([3.0, 1.0, 2.0, jnp.nan])
    v = jnp.zeros(4)
    np.testing.assert_allclose(evolution_speed(f, v, 1.0), [0.6, 1.0, 0.75, 0.5], rtol=1e-6)
    np.testing.assert_allclose(
        evolution_speed(f, v, 0.25), [6 / 7, 1.0, 12 / 13, 0.8], rtol=1e-6
    )
    # Invariant to shifts and positive scalings of the objective, also to negative values.
    np.testing.assert_array_equal(evolution_speed(5 * f - 100, v), evolution_speed(f, v))
    # Infeasible points rank after feasible ones, by violation.
    ip = evolution_speed(jnp.array([0.0, 9.0, -5.0]), jnp.array([0.5, 0.0, 1.0]), 1.0)
    np.testing.assert_allclose(ip, [1 / 1.5, 1.0, 0.5], rtol=1e-6)


def test_group_dispersion_hand_case_and_translation():
    # X = 0, 2, 4, 6: mean 3, mean |X - 3| = 2; box width 64: gs = 1 - 16 * 2 / 64 = 0.5.
    # Second coordinate: all at one point, gs = 1.
    x = jnp.array([[0.0, 1.0], [2.0, 1.0], [4.0, 1.0], [6.0, 1.0]])
    lo, hi = jnp.array([0.0, 0.0]), jnp.array([64.0, 1.0])
    np.testing.assert_allclose(group_dispersion(x, lo, hi), [0.5, 1.0], rtol=1e-6)
    np.testing.assert_allclose(group_dispersion(x + 100, lo + 100, hi + 100), [0.5, 1.0])
    # A swarm spread over the whole box has gs = 0.
    wide = jnp.array([[0.0], [64.0]])
    np.testing.assert_allclose(group_dispersion(wide, lo[:1], hi[:1]), [0.0])


# X = [0, 4], P = [1, 3], G = 1, C = 2, ip = [1, 0.5], gs = 0.5, phi = 0.5, ln(1/u) = 1,
# signs +1, -1, alpha = 1.
# Attractors (Eq. 33): 1 + 0.5*1*(1-1) = 1 and 1 + 0.5*0.5*(3-1) = 1.5.
# invariant centre G + (C-G)(1-gs) = 1.5: x0 = 1 + |1.5-0| = 2.5, x1 = 1.5 - |1.5-4| = -1.0
# literal centre C(1-gs) = 1.0:         x0 = 1 + |1.0-0| = 2.0, x1 = 1.5 - |1.0-4| = -1.5
CASE = dict(
    positions=jnp.array([[0.0], [4.0]]),
    pbest_positions=jnp.array([[1.0], [3.0]]),
    gbest_position=jnp.array([1.0]),
    alpha=jnp.float32(1.0),
    ip=jnp.array([1.0, 0.5]),
    gs=jnp.array([0.5]),
    phi=jnp.array([[0.5], [0.5]]),
    u=jnp.exp(-jnp.ones((2, 1))),
    sign_draw=jnp.array([[0.2], [0.7]]),
)


@pytest.mark.parametrize("dispersion, expected", [("invariant", [2.5, -1.0]),
                                                  ("literal", [2.0, -1.5])])
def test_update_matches_hand_computation(dispersion, expected):
    out = iqpso_update(**CASE, dispersion=dispersion)
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-6)


def test_invariant_update_commutes_with_translation_and_literal_does_not():
    shift = 10.0
    moved = dict(CASE, positions=CASE["positions"] + shift,
                 pbest_positions=CASE["pbest_positions"] + shift,
                 gbest_position=CASE["gbest_position"] + shift)
    np.testing.assert_allclose(
        iqpso_update(**moved), iqpso_update(**CASE) + shift, rtol=1e-6
    )
    lit = iqpso_update(**moved, dispersion="literal") - shift
    assert not np.allclose(lit, iqpso_update(**CASE, dispersion="literal"))


def test_redraw_out_of_bounds_hand_case():
    x = jnp.array([[-1.0, 0.5], [2.0, jnp.nan], [1.0, 4.0]])
    r = jnp.array([[0.25, 0.9], [0.5, 0.5], [0.1, 0.1]])
    out = redraw_out_of_bounds(x, jnp.array([0.0, 0.0]), jnp.array([1.0, 4.0]), r)
    # -1 < 0 -> 0 + 0.25*1; 2 > 1 -> 0.5; NaN -> 0 + 0.5*4; the bounds themselves stay.
    np.testing.assert_allclose(out, [[0.25, 0.5], [0.5, 2.0], [1.0, 4.0]])


def test_natural_selection_hand_cases():
    x = jnp.array([[0.0], [1.0], [2.0], [3.0]])
    f = jnp.array([5.0, 1.0, 3.0, 0.0])  # best to worst: 3, 1, 2, 0
    v = jnp.zeros(4)
    np.testing.assert_array_equal(natural_selection(x, f, v, 0), x)
    np.testing.assert_array_equal(natural_selection(x, f, v, 1)[:, 0], [3.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(natural_selection(x, f, v, 2)[:, 0], [3.0, 1.0, 1.0, 3.0])
    # Under Deb's rules: feasible 0 and 2 first, then violation 0.5 (1), then 2 (3).
    v = jnp.array([0.0, 0.5, 0.0, 2.0])
    out = natural_selection(x, jnp.ones(4), v, 1)
    np.testing.assert_array_equal(out[:, 0], [0.0, 1.0, 2.0, 0.0])


def test_selection_fraction_zero_and_options_validated():
    with pytest.raises(ValueError, match="selection_fraction"):
        jaxqpso.iqpso(lambda x: x[0], 8, 10, selection_fraction=0.7)
    with pytest.raises(ValueError, match="dispersion"):
        jaxqpso.iqpso(lambda x: x[0], 8, 10, dispersion="origin")
    with pytest.raises(ValueError, match="ip_strength"):
        jaxqpso.iqpso(lambda x: x[0], 8, 10, ip_strength=-1.0)


def test_step_keeps_particles_in_the_box_and_bests_monotone():
    fun = lambda x: jnp.sum((x - 0.9) ** 2)  # noqa: E731, optimum near the upper bound
    init, step = jaxqpso.iqpso(fun, 16, 50, alpha=1.7)
    lo, hi = -jnp.ones(3), jnp.ones(3)
    state = init(jax.random.key(0), lo, hi)
    step = jax.jit(step)
    for k in jax.random.split(jax.random.key(1), 20):
        new = step(k, state, lo, hi)
        assert np.all((new.positions >= lo[None, :]) & (new.positions <= hi[None, :]))
        assert np.all(new.pbest_fitness <= state.pbest_fitness)
        state = new


def _sphere(x, o):
    return jnp.sum((x - o) ** 2)


def _rastrigin(x, o):
    z = x - o
    return 10.0 * z.shape[0] + jnp.sum(z**2 - 10.0 * jnp.cos(2 * jnp.pi * z))


def _final_errors(fun, num_dims, box, method, num_iters, num_seeds, seed=0, **options):
    """Final best objective (= error, optimum 0) of seeded runs, unshifted and shifted.

    One compiled call runs `num_seeds` problems without shift and the same seeds with a shift
    o ~ U(-0.8 box, 0.8 box)^D; returns two float64 numpy arrays of shape (num_seeds,).
    """
    lo, hi = -box * jnp.ones(num_dims), box * jnp.ones(num_dims)
    keys = jax.random.split(jax.random.key(seed), num_seeds)
    o = jax.random.uniform(jax.random.key(seed + 1), (num_seeds, num_dims), jnp.float64,
                           -0.8 * box, 0.8 * box)

    def run(key, o):
        return jaxqpso.minimize(fun, lo, hi, key=key, method=method, num_particles=40,
                                num_iters=num_iters, args=o, **options).fun

    out = jax.jit(jax.vmap(run))(jnp.concatenate([keys, keys]),
                                 jnp.concatenate([jnp.zeros_like(o), o]))
    out = np.asarray(out)
    return out[:num_seeds], out[num_seeds:]


@pytest.mark.parametrize("num_dims, num_iters", [(10, 500), (30, 1000)])
def test_iqpso_solves_sphere_and_shifted_sphere(x64, num_dims, num_iters):
    # Threshold: every one of 5 seeds below 1e-12 (float64, box [-100, 100]^D, shift o uniform
    # in [-80, 80]^D, 40 particles).
    plain, shifted = _final_errors(_sphere, num_dims, 100.0, "iqpso", num_iters, 5)
    assert np.all(plain < 1e-12), plain
    assert np.all(shifted < 1e-12), shifted


def test_iqpso_no_worse_than_qpso_on_shifted_rastrigin30(x64):
    # Same budget (40 particles, 400 iterations), 12 seeds, shifted 30-D Rastrigin on
    # [-5.12, 5.12]^30: median final error of default IQPSO <= that of QPSO.
    iq = _final_errors(_rastrigin, 30, 5.12, "iqpso", 400, 12)[1]
    qp = _final_errors(_rastrigin, 30, 5.12, "qpso", 400, 12)[1]
    assert np.median(iq) <= np.median(qp), (np.median(iq), np.median(qp))


def test_default_iqpso_has_no_origin_bias_and_literal_has(x64):
    # 10-D Sphere on [-100, 100]^10 after 120 iterations (errors well above round-off),
    # 8 seeds. Default: median error shifted / unshifted within a factor 10 either way.
    # Literal reading: shifted at least 1e6 times worse than unshifted (origin-seeking).
    plain, shift = map(np.median, _final_errors(_sphere, 10, 100.0, "iqpso", 120, 8))
    assert 0.1 < shift / plain < 10.0, (plain, shift)
    lit_plain, lit_shift = map(
        np.median, _final_errors(_sphere, 10, 100.0, "iqpso", 120, 8, dispersion="literal"))
    assert lit_shift > 1e6 * lit_plain, (lit_plain, lit_shift)
