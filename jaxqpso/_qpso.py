"""Quantum-behaved PSO in the mean-best form (Eq. 10-31)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from jaxqpso import _swarm_common as common
from jaxqpso._swarm_common import SwarmState


def qpso_update(
    positions: jax.Array,
    pbest_positions: jax.Array,
    gbest_position: jax.Array,
    alpha: jax.Array,
    phi: jax.Array,
    u: jax.Array,
    sign_draw: jax.Array,
) -> jax.Array:
    """The QPSO position update with given random numbers (Eq. 10, 11, 28, 30, 31).

    C = mean_i P_i; p = phi P_i + (1 - phi) G; X' = p + s alpha |C - X| ln(1/u), where
    s = +1 if sign_draw < 1/2 else -1 (the "plus or minus" of Eq. 28).

    Args:
      positions, pbest_positions: X and P, shape (P, D).
      gbest_position: G, shape (D,).
      alpha: contraction-expansion coefficient, shape ().
      phi, u, sign_draw: uniforms in (0, 1), shape (P, D).

    Returns:
      The new positions, shape (P, D), not yet limited to the box.
    """
    mean_best = common.particle_mean(pbest_positions)  # Eq. 31
    attractor = phi * pbest_positions + (1 - phi) * gbest_position[None, :]  # Eq. 10-11
    sign = jnp.where(sign_draw < 0.5, jnp.ones_like(u), -jnp.ones_like(u))
    # Eq. 28 with L = 2 alpha |C - X| (Eq. 30).
    return attractor + sign * alpha * jnp.abs(mean_best[None, :] - positions) * jnp.log(1 / u)


def qpso(
    fun: Callable,
    num_particles: int,
    num_iters: int,
    *,
    alpha: Any = None,
) -> tuple[Callable, Callable]:
    """Mean-best QPSO (Section 2.2) as a pure `(init, step)` pair.

    Positions that leave the box are clipped to it (the re-draw of Section 2.3 is part of
    IQPSO only, so that QPSO stays the paper's baseline).

    Args:
      fun: `fun(x, args)` or `fun(x)`; x of shape (num_dims,) to a scalar objective or a tuple
        `(objective, violation)` with violation >= 0. Minimised under Deb's rules.
      num_particles: swarm size P (static).
      num_iters: run length, used by the default schedule (static).
      alpha: contraction-expansion coefficient: a float or an optax schedule of the iteration;
        None means `optax.linear_schedule(1.0, 0.5, num_iters)`.

    Returns:
      `init(key, lower, upper, args=None, x0=None) -> SwarmState` and
      `step(key, state, lower, upper, args=None) -> SwarmState`.

    >>> import jax, jax.numpy as jnp
    >>> init, step = qpso(lambda x: jnp.sum(x**2), 16, 50)
    >>> lo, hi = -jnp.ones(3), jnp.ones(3)
    >>> state = init(jax.random.key(0), lo, hi)
    >>> state = step(jax.random.key(1), state, lo, hi)
    >>> state.gbest_position.shape, state.gbest_fitness.dtype
    ((3,), dtype('float32'))
    """
    common.check_config(num_particles, num_iters)
    schedule = optax.linear_schedule(1.0, 0.5, num_iters) if alpha is None else alpha

    def init(key, lower, upper, args=None, x0=None) -> SwarmState:
        return SwarmState(**common.init_fields(key, fun, num_particles, lower, upper, args, x0))

    def step(key, state: SwarmState, lower, upper, args: Any = None) -> SwarmState:
        dtype = state.positions.dtype
        lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
        phi, u, s = common.uniforms(key, 3, state.positions.shape, dtype)
        a = common.schedule_value(schedule, state.iteration, dtype)
        x = qpso_update(state.positions, state.pbest_positions, state.gbest_position, a, phi, u, s)
        x = jnp.clip(x, lower[None, :], upper[None, :])
        fitness, violation = common.evaluate(fun, x, args)
        return SwarmState(**common.update_bests(state, x, fitness, violation))

    return init, step
