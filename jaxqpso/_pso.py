"""Standard particle swarm optimisation with a linearly decreasing inertia weight (Eq. 7-9)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from jaxqpso import _swarm_common as common


class PSOState(NamedTuple):
    """PSO state: the swarm fields of `SwarmState` plus the velocities V, shape (P, D)."""

    positions: jax.Array
    velocities: jax.Array
    pbest_positions: jax.Array
    pbest_fitness: jax.Array
    pbest_violation: jax.Array
    gbest_position: jax.Array
    gbest_fitness: jax.Array
    gbest_violation: jax.Array
    iteration: jax.Array


def pso_update(
    positions: jax.Array,
    velocities: jax.Array,
    pbest_positions: jax.Array,
    gbest_position: jax.Array,
    w: jax.Array,
    c1: float,
    c2: float,
    r1: jax.Array,
    r2: jax.Array,
    vmax: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """One velocity and position update with given random numbers (Eq. 7-8).

    V <- w V + c1 r1 (P_i - X) + c2 r2 (G - X), clipped to [-vmax, vmax]; X <- X + V.

    Args:
      positions, velocities, pbest_positions, r1, r2: shape (P, D).
      gbest_position, vmax: shape (D,). w: inertia weight, shape ().

    Returns:
      New positions and velocities, shape (P, D) each (positions not yet clipped to the box).
    """
    velocities = (
        w * velocities
        + c1 * r1 * (pbest_positions - positions)
        + c2 * r2 * (gbest_position[None, :] - positions)
    )  # Eq. 8
    velocities = jnp.clip(velocities, -vmax[None, :], vmax[None, :])
    return positions + velocities, velocities  # Eq. 7


def pso(
    fun: Callable,
    num_particles: int,
    num_iters: int,
    *,
    w_init: float = 0.9,
    w_end: float = 0.4,
    c1: float = 2.0,
    c2: float = 2.0,
    vmax_fraction: float = 0.2,
) -> tuple[Callable, Callable]:
    """Standard PSO (Section 2.1) as a pure `(init, step)` pair.

    The inertia weight follows Eq. 9, w(t) = (w_init - w_end)(t_max - t)/t_max + w_end, taken
    from `optax.linear_schedule`. Velocities are clamped to `vmax_fraction * (upper - lower)`
    per coordinate (the paper does not say; without a clamp, c1 = c2 = 2 lets the swarm
    explode early in the run) and positions are clipped to the box, with the velocity of a
    clipped coordinate set to zero.

    Args:
      fun: `fun(x, args)` or `fun(x)`; x of shape (num_dims,) to a scalar objective or a tuple
        `(objective, violation)` with violation >= 0. Minimised under Deb's rules.
      num_particles: swarm size P (static).
      num_iters: t_max of Eq. 9 (static).
      w_init, w_end: inertia weight at t = 0 and t = t_max.
      c1, c2: acceleration constants of Eq. 8.
      vmax_fraction: velocity clamp as a fraction of the box width.

    Returns:
      `init(key, lower, upper, args=None, x0=None) -> PSOState` and
      `step(key, state, lower, upper, args=None) -> PSOState`.

    >>> import jax, jax.numpy as jnp
    >>> init, step = pso(lambda x: jnp.sum(x**2), 16, 50)
    >>> lo, hi = -jnp.ones(3), jnp.ones(3)
    >>> state = init(jax.random.key(0), lo, hi)
    >>> state = step(jax.random.key(1), state, lo, hi)
    >>> state.positions.shape, int(state.iteration)
    ((16, 3), 1)
    """
    common.check_config(num_particles, num_iters)
    inertia = optax.linear_schedule(w_init, w_end, num_iters)  # Eq. 9

    def init(key, lower, upper, args=None, x0=None) -> PSOState:
        fields = common.init_fields(key, fun, num_particles, lower, upper, args, x0)
        return PSOState(velocities=jnp.zeros_like(fields["positions"]), **fields)

    def step(key, state: PSOState, lower, upper, args: Any = None) -> PSOState:
        dtype = state.positions.dtype
        lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
        r = common.uniforms(key, 2, state.positions.shape, dtype)
        w = common.schedule_value(inertia, state.iteration, dtype)
        vmax = jnp.asarray(vmax_fraction, dtype) * (upper - lower)
        x, v = pso_update(
            state.positions, state.velocities, state.pbest_positions, state.gbest_position,
            w, c1, c2, r[0], r[1], vmax,
        )
        clipped = jnp.clip(x, lower[None, :], upper[None, :])
        v = jnp.where(clipped == x, v, jnp.zeros_like(v))
        fitness, violation = common.evaluate(fun, clipped, args)
        return PSOState(velocities=v, **common.update_bests(state, clipped, fitness, violation))

    return init, step
