"""Improved QPSO (Section 2.3, Eq. 32-35): adaptive attractor, dispersion, re-draw, selection."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from jaxqpso import _swarm_common as common
from jaxqpso._swarm_common import SwarmState

DISPERSIONS = ("invariant", "literal")


def evolution_speed(
    pbest_fitness: jax.Array, pbest_violation: jax.Array, strength: float = 0.25
) -> jax.Array:
    """Evolution speed ip_i of Eq. 32 in a shift- and scale-invariant form, shape (P,).

    ip_i = F(G) / F(P_i) as in Eq. 32, but with the surrogate fitness
    F(P_i) = 1 + strength * rank_i / (P - 1), where rank_i = 0 for the best personal best and
    P - 1 for the worst under Deb's rules (ties broken by particle index). So
    ip_i = 1 / (1 + strength * rank_i / (P - 1)), in [1 / (1 + strength), 1].

    The paper's Fitness(G) / Fitness(P_i) needs a positive fitness: it is undefined at 0,
    changes sign for negative values and changes when a constant is added. The surrogate keeps
    what the ratio means (1 for the best particle, smaller the worse P_i is) and is unchanged
    by any increasing transformation of the objective; it also orders infeasible points by
    violation. strength = 0 gives QPSO's attractor. The default 0.25 (ip in [0.8, 1]) is mild
    on purpose: in our runs (bench/example1.py) a stronger pull to G, e.g. strength 1, made
    shifted 30-D Rastrigin worse than plain QPSO.
    """
    num = pbest_fitness.shape[0]
    dtype = pbest_fitness.dtype
    rank = common.deb_rank(pbest_fitness, pbest_violation)
    surrogate = 1 + jnp.asarray(strength, dtype) * rank.astype(dtype) / (num - 1)
    return (1 / surrogate).astype(dtype)


def group_dispersion(positions: jax.Array, lower: jax.Array, upper: jax.Array) -> jax.Array:
    """Group dispersion gs_j of Eq. 34 in our reading, shape (D,), in [0, 1].

    gs_j = clip(1 - 16 mean_i |X_ij - Xbar_j| / (upper_j - lower_j), 0, 1). A swarm spread
    uniformly over the box has mean absolute deviation (upper - lower) / 4, so gs is 0 (plain
    QPSO) until the swarm has contracted to about a quarter of the box width, and then rises
    to 1 as it contracts further, as the text says of gs. Eq. 34 itself is unreadable in our
    copy; this uses its symbols X_ij and Xbar_j, is invariant to translations and to scalings
    of the box, and gives one value per coordinate shared by all particles. The gain 16
    (rather than 4, where gs > 0 from the start) keeps the early search as wide as QPSO's.
    """
    centre = common.particle_mean(positions)[None, :]
    spread = common.particle_mean(jnp.abs(positions - centre))
    return jnp.clip(1 - 16 * spread / (upper - lower), 0, 1)


def iqpso_update(
    positions: jax.Array,
    pbest_positions: jax.Array,
    gbest_position: jax.Array,
    alpha: jax.Array,
    ip: jax.Array,
    gs: jax.Array,
    phi: jax.Array,
    u: jax.Array,
    sign_draw: jax.Array,
    dispersion: str = "invariant",
) -> jax.Array:
    """The IQPSO position update with given random numbers (Eq. 33 and 35).

    Attractor (Eq. 33): p_ij = G_j + phi_ij ip_i (P_ij - G_j).
    Step (Eq. 35): X'_ij = p_ij + s alpha |c_ij - X_ij| ln(1/u_ij), s = +1 if sign_draw < 1/2
    else -1, with the centre c
      - "literal":   c_ij = C_j (1 - gs_j), the paper's form. As gs -> 1 it becomes 0, so the
        step tends to alpha |X_ij| ln(1/u): its length is the distance from the origin, which
        shrinks only if the optimum is at the origin.
      - "invariant": c_ij = G_j + (C_j - G_j)(1 - gs_j), the same contraction of C by the
        factor (1 - gs), but towards the global best G instead of towards the origin. It moves
        from the mean best C (plain QPSO, gs = 0) to G (gs = 1), and every term is a difference
        of positions, so the step does not depend on where the origin is.

    Args:
      positions, pbest_positions: X and P, shape (P, D). gbest_position: G, shape (D,).
      alpha: shape (). ip: evolution speed, shape (P,). gs: group dispersion, shape (D,).
      phi, u, sign_draw: uniforms in (0, 1), shape (P, D).
      dispersion: "invariant" or "literal".

    Returns:
      The new positions, shape (P, D), not yet limited to the box.
    """
    mean_best = common.particle_mean(pbest_positions)  # Eq. 31
    g = gbest_position[None, :]
    attractor = g + phi * ip[:, None] * (pbest_positions - g)  # Eq. 33
    if dispersion == "literal":
        centre = (mean_best * (1 - gs))[None, :]  # Eq. 35 as printed
    elif dispersion == "invariant":
        # Eq. 35 with the contraction of C taken towards G: translation invariant.
        centre = (gbest_position + (mean_best - gbest_position) * (1 - gs))[None, :]
    else:
        raise ValueError(f"dispersion must be one of {DISPERSIONS}; got {dispersion!r}")
    sign = jnp.where(sign_draw < 0.5, jnp.ones_like(u), -jnp.ones_like(u))
    return attractor + sign * alpha * jnp.abs(centre - positions) * jnp.log(1 / u)  # Eq. 35


def natural_selection(
    positions: jax.Array, fitness: jax.Array, violation: jax.Array, num_replaced: int
) -> jax.Array:
    """Replace the `num_replaced` worst positions by copies of the best ones (Section 2.3).

    Under Deb's rules on the current positions, the k-th worst particle moves to the position
    of the k-th best, k = 1 .. num_replaced. Personal bests are kept, so each replaced particle
    keeps its own memory and the mean best C keeps its spread.

    Args:
      positions: (P, D). fitness, violation: of those positions, (P,).
      num_replaced: static count, 0 <= num_replaced <= P // 2.
    """
    if num_replaced == 0:
        return positions
    rank = common.deb_rank(fitness, violation)
    num = positions.shape[0]
    out = positions
    for k in range(num_replaced):
        best = common.rows_of_rank(positions, rank, k)
        out = jnp.where((rank == num - 1 - k)[:, None], best[None, :], out)
    return out


def iqpso(
    fun: Callable,
    num_particles: int,
    num_iters: int,
    *,
    alpha: Any = None,
    dispersion: str = "invariant",
    selection_fraction: float = 0.1,
    ip_strength: float = 0.25,
) -> tuple[Callable, Callable]:
    """Improved QPSO (Section 2.3) as a pure `(init, step)` pair.

    Each step: the evolution speed ip (rank form of Eq. 32, see `evolution_speed`) and the
    group dispersion gs (Eq. 34, see `group_dispersion`) give the attractor of Eq. 33 and the
    step of Eq. 35 (see `iqpso_update` for the "invariant" and "literal" centres);
    coordinates that leave the box are re-drawn uniformly inside it; the swarm is evaluated,
    personal and global bests follow Deb's rules, and then the worst
    `round(selection_fraction * num_particles)` particles move onto copies of the best.

    Args:
      fun: `fun(x, args)` or `fun(x)`; x of shape (num_dims,) to a scalar objective or a tuple
        `(objective, violation)` with violation >= 0. Minimised under Deb's rules.
      num_particles: swarm size P (static).
      num_iters: run length, used by the default schedule (static).
      alpha: a float or an optax schedule of the iteration; None means
        `optax.linear_schedule(1.0, 0.5, num_iters)`.
      dispersion: "invariant" (default, translation invariant) or "literal" (Eq. 35 as printed,
        biased towards the origin).
      selection_fraction: fraction of the swarm replaced each step, in [0, 0.5]; default 0.1.
      ip_strength: strength of the adaptive attractor, >= 0 (see `evolution_speed`).

    Returns:
      `init(key, lower, upper, args=None, x0=None) -> SwarmState` and
      `step(key, state, lower, upper, args=None) -> SwarmState`.

    >>> import jax, jax.numpy as jnp
    >>> init, step = iqpso(lambda x: jnp.sum((x - 0.3) ** 2), 16, 100)
    >>> lo, hi = -jnp.ones(2), jnp.ones(2)
    >>> state = init(jax.random.key(0), lo, hi)
    >>> state, _ = jax.lax.scan(lambda s, k: (step(k, s, lo, hi), None), state,
    ...                         jax.random.split(jax.random.key(1), 100))
    >>> bool(state.gbest_fitness < 1e-8)
    True
    """
    common.check_config(num_particles, num_iters)
    if dispersion not in DISPERSIONS:
        raise ValueError(f"dispersion must be one of {DISPERSIONS}; got {dispersion!r}")
    if not 0 <= selection_fraction <= 0.5:
        raise ValueError(f"selection_fraction must lie in [0, 0.5]; got {selection_fraction!r}")
    if not ip_strength >= 0:
        raise ValueError(f"ip_strength must be >= 0; got {ip_strength!r}")
    num_replaced = int(round(selection_fraction * num_particles))
    schedule = optax.linear_schedule(1.0, 0.5, num_iters) if alpha is None else alpha

    def init(key, lower, upper, args=None, x0=None) -> SwarmState:
        return SwarmState(**common.init_fields(key, fun, num_particles, lower, upper, args, x0))

    def step(key, state: SwarmState, lower, upper, args: Any = None) -> SwarmState:
        dtype = state.positions.dtype
        lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
        phi, u, s, r = common.uniforms(key, 4, state.positions.shape, dtype)
        a = common.schedule_value(schedule, state.iteration, dtype)
        ip = evolution_speed(state.pbest_fitness, state.pbest_violation, ip_strength)  # Eq. 32
        gs = group_dispersion(state.positions, lower, upper)  # Eq. 34
        x = iqpso_update(
            state.positions, state.pbest_positions, state.gbest_position, a, ip, gs, phi, u, s,
            dispersion,
        )
        x = common.redraw_out_of_bounds(x, lower, upper, r)
        fitness, violation = common.evaluate(fun, x, args)
        fields = common.update_bests(state, x, fitness, violation)
        fields["positions"] = natural_selection(x, fitness, violation, num_replaced)
        return SwarmState(**fields)

    return init, step
