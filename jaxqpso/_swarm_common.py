"""Pieces shared by the PSO, QPSO and IQPSO updates: Deb's rules, evaluation, random numbers.

Everything here is a pure function of arrays; the three algorithm modules (`_pso.py`,
`_qpso.py`, `_iqpso.py`) combine them with their own position update.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class SwarmState(NamedTuple):
    """State of a quantum-behaved swarm (QPSO and IQPSO), all floats in the dtype of the bounds.

    Attributes:
      positions: current positions X, shape (num_particles, num_dims).
      pbest_positions: personal best positions P_i, shape (num_particles, num_dims).
      pbest_fitness: objective at P_i, shape (num_particles,).
      pbest_violation: constraint violation at P_i (0 = feasible), shape (num_particles,).
      gbest_position: global best position G, shape (num_dims,).
      gbest_fitness: objective at G, shape ().
      gbest_violation: constraint violation at G, shape ().
      iteration: number of completed steps t, int32, shape ().
    """

    positions: jax.Array
    pbest_positions: jax.Array
    pbest_fitness: jax.Array
    pbest_violation: jax.Array
    gbest_position: jax.Array
    gbest_fitness: jax.Array
    gbest_violation: jax.Array
    iteration: jax.Array


# --------------------------------------------------------------------------- Deb's rules


def _sanitize(fitness: jax.Array, violation: jax.Array) -> tuple[jax.Array, jax.Array]:
    """NaN in either value makes a point the worst: objective and violation become +inf."""
    bad = jnp.isnan(fitness) | jnp.isnan(violation)
    inf = jnp.asarray(jnp.inf, fitness.dtype)
    return jnp.where(bad, inf, fitness), jnp.where(bad, jnp.asarray(jnp.inf, violation.dtype),
                                                   jnp.maximum(violation, 0))


def deb_better(f_a: jax.Array, v_a: jax.Array, f_b: jax.Array, v_b: jax.Array) -> jax.Array:
    """Whether point a is strictly better than point b under Deb's feasibility rules.

    Feasible (violation <= 0) beats infeasible; among infeasible points the lower violation
    wins; among feasible points the lower objective wins. A NaN objective or violation counts
    as the worst possible point. Ties are not "better". All arguments broadcast together.

    Args:
      f_a, v_a: objective and violation of a, any shape.
      f_b, v_b: objective and violation of b, broadcastable to a's shape.

    Returns:
      Boolean array of the broadcast shape.

    >>> import jax.numpy as jnp
    >>> deb_better(jnp.array([5.0, 1.0, 1.0]), jnp.array([0.0, 0.5, 0.0]),
    ...            jnp.array([1.0, 9.0, jnp.nan]), jnp.array([0.1, 0.2, 0.0])).tolist()
    [True, False, True]
    """
    f_a, v_a = _sanitize(f_a, v_a)
    f_b, v_b = _sanitize(f_b, v_b)
    feas_a, feas_b = v_a <= 0, v_b <= 0
    return jnp.where(feas_a & feas_b, f_a < f_b, jnp.where(feas_a != feas_b, feas_a, v_a < v_b))


def deb_argbest(fitness: jax.Array, violation: jax.Array) -> jax.Array:
    """Index of the best point of a 1-D set under Deb's rules (first index on ties), int32 ()."""
    f, v = _sanitize(fitness, violation)
    feasible = v <= 0
    best_feasible = jnp.argmin(jnp.where(feasible, f, jnp.inf))
    return jnp.where(jnp.any(feasible), best_feasible, jnp.argmin(v)).astype(jnp.int32)


def deb_order(fitness: jax.Array, violation: jax.Array) -> jax.Array:
    """Indices that sort a 1-D set from best to worst under Deb's rules (stable), int32 (n,)."""
    f, v = _sanitize(fitness, violation)
    feasible = v <= 0
    primary = jnp.where(feasible, jnp.zeros_like(v), jnp.ones_like(v))
    secondary = jnp.where(feasible, f, v)
    return jnp.lexsort((secondary, primary)).astype(jnp.int32)


def deb_rank(fitness: jax.Array, violation: jax.Array) -> jax.Array:
    """Rank of each point of a 1-D set under Deb's rules, 0 = best, ties by index, int32 (n,).

    The inverse permutation of `deb_order`, computed without a sort: rank_i counts the points
    strictly better than i plus the tied points before it, from one (n, n) table of pairwise
    comparisons. A swarm is small (n is the number of particles), and under `jax.vmap` over
    many swarms this is one fused comparison and a sum, where a batched sort is a slow library
    call.
    """
    f, v = _sanitize(fitness, violation)
    num = f.shape[0]
    feasible = v <= 0
    key = jnp.where(feasible, f, v)
    index = jnp.arange(num)
    # Row j, column i: does point j come before point i?
    fj, fi = feasible[:, None], feasible[None, :]
    kj, ki = key[:, None], key[None, :]
    same = fj == fi
    better = jnp.where(same, kj < ki, fj)
    tied = same & (kj == ki)
    before = better | (tied & (index[None, :] > index[:, None]))
    return jnp.sum(before.astype(jnp.int32), axis=0)


def rows_of_rank(x: jax.Array, rank: jax.Array, which: int) -> jax.Array:
    """The row of x (n, ...) whose rank is `which` (static), as a masked select, no gather."""
    hit = (rank == which).reshape(rank.shape + (1,) * (x.ndim - 1))
    return jnp.max(jnp.where(hit, x, -jnp.inf), axis=0)


# --------------------------------------------------------------------------- evaluation


def float_dtype(lower: Any, upper: Any) -> jnp.dtype:
    """The floating dtype of the swarm: that of the bounds, float32 for integer bounds."""
    dtype = jnp.result_type(jnp.asarray(lower), jnp.asarray(upper))
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.dtype(jnp.float32)


def evaluate(
    fun: Callable, positions: jax.Array, args: Any
) -> tuple[jax.Array, jax.Array]:
    """Objective and violation of every particle, shapes (num_particles,), dtype of positions.

    `fun(x, args)` (or `fun(x)` when `args` is None) returns a scalar objective or a tuple
    `(objective, violation)`; a plain objective means violation 0.
    """
    dtype = positions.dtype

    def one(x):
        out = fun(x) if args is None else fun(x, args)
        if isinstance(out, tuple | list):
            if len(out) != 2:
                raise ValueError("fun must return an objective or a tuple (objective, violation)")
            f, v = out
        else:
            f, v = out, jnp.zeros((), dtype)
        f, v = jnp.asarray(f), jnp.asarray(v)
        if f.shape != () or v.shape != ():
            raise ValueError(
                f"fun must return scalars; got objective shape {f.shape}, violation {v.shape}"
            )
        return f.astype(dtype), v.astype(dtype)

    # The swarm is evaluated as two halves in a two-trip loop rather than one vmap. XLA:CPU
    # fuses a cheap elementwise objective into every consumer of its result (Deb's
    # comparisons, the personal-best selects, the ranks) and so recomputes it several times a
    # step; a loop boundary makes it computed once. A one-trip loop would be simplified away.
    num = positions.shape[0]
    half = -(-num // 2)
    padded = positions
    if 2 * half > num:  # odd swarm: evaluate the last particle twice, drop the copy
        padded = jnp.concatenate([positions, positions[-1:]], axis=0)
    f, v = jax.lax.map(jax.vmap(one), padded.reshape((2, half) + positions.shape[1:]))
    return f.reshape(-1)[:num], v.reshape(-1)[:num]


# --------------------------------------------------------------------------- random numbers


def _mix32(x: jax.Array) -> jax.Array:
    # A 32-bit integer finaliser with full avalanche (the "lowbias32" constants).
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def uniforms(key: jax.Array, num: int, shape: tuple[int, ...], dtype) -> jax.Array:
    """`num` arrays of i.i.d. uniforms in (0, 1) with 16-bit resolution, shape (num, *shape).

    The key is consumed by one small `jax.random.bits` call for a 64-bit seed; the bulk comes
    from a keyed integer hash of a counter, which is several times cheaper on CPU than drawing
    every word with threefry and gives identical numbers whether or not the caller vmaps.
    Each 32-bit word gives two 16-bit uniforms (k + 0.5) / 2**16: enough for the swarm's
    random coefficients (the positions keep the full precision of `dtype`), and never 0 or 1,
    so ln(1/u) stays finite.
    """
    count = num * int(np.prod(shape, dtype=np.int64))
    num_words = (count + 1) // 2
    seed = jax.random.bits(key, (2,), jnp.uint32)
    counter = jnp.arange(num_words, dtype=jnp.uint32)
    words = _mix32(_mix32(counter ^ seed[0]) + seed[1])
    halves = jnp.concatenate([words >> 16, words & jnp.uint32(0xFFFF)])[:count]
    u = (halves.astype(dtype) + jnp.asarray(0.5, dtype)) * jnp.asarray(2.0**-16, dtype)
    return u.reshape((num, *shape))


# --------------------------------------------------------------------------- shared steps


def particle_mean(x: jax.Array) -> jax.Array:
    """Mean over the particle axis (axis 0) by a fixed pairwise tree of elementwise adds.

    XLA on CPU emits `jnp.mean` / `jnp.sum` reductions with a summation order (and FMA
    contraction) that depends on the shape of the whole batch, so a vmapped run would differ
    from the per-problem runs in the last bits. Elementwise adds in a fixed tree give the same
    bits for any batch size. Shape (P, ...) -> (...).
    """
    num = x.shape[0]
    width = 1 << max(num - 1, 0).bit_length()
    if width > num:  # pad to a power of two with exact zeros
        x = jnp.concatenate([x, jnp.zeros((width - num, *x.shape[1:]), x.dtype)])
    while x.shape[0] > 1:
        half = x.shape[0] // 2
        x = x[:half] + x[half:]
    return x[0] / jnp.asarray(num, x.dtype)




def redraw_out_of_bounds(
    positions: jax.Array, lower: jax.Array, upper: jax.Array, r: jax.Array
) -> jax.Array:
    """Coordinates outside [lower, upper] (or NaN) are replaced by lower + r (upper - lower).

    Section 2.3: "the value beyond the parameter range is set randomly within the limit".

    Args:
      positions: (num_particles, num_dims). lower, upper: (num_dims,).
      r: uniforms in (0, 1), shape (num_particles, num_dims).
    """
    lower, upper = lower[None, :], upper[None, :]
    outside = ~((positions >= lower) & (positions <= upper))
    return jnp.where(outside, lower + r * (upper - lower), positions)


def update_bests(
    state: Any, positions: jax.Array, fitness: jax.Array, violation: jax.Array
) -> dict[str, jax.Array]:
    """Personal bests (a new point replaces P_i only if strictly better) and the global best."""
    better = deb_better(fitness, violation, state.pbest_fitness, state.pbest_violation)
    pbest_positions = jnp.where(better[:, None], positions, state.pbest_positions)
    pbest_fitness = jnp.where(better, fitness, state.pbest_fitness)
    pbest_violation = jnp.where(better, violation, state.pbest_violation)
    return _state_fields(
        positions, pbest_positions, pbest_fitness, pbest_violation, state.iteration + jnp.int32(1)
    )


def _state_fields(positions, pbest_positions, pbest_fitness, pbest_violation, iteration):
    """The state fields, with the global best taken from the personal bests (Deb's rules)."""
    g = deb_argbest(pbest_fitness, pbest_violation)
    return dict(
        positions=positions,
        pbest_positions=pbest_positions,
        pbest_fitness=pbest_fitness,
        pbest_violation=pbest_violation,
        gbest_position=pbest_positions[g],
        gbest_fitness=pbest_fitness[g],
        gbest_violation=pbest_violation[g],
        iteration=iteration,
    )


def init_fields(
    key: jax.Array,
    fun: Callable,
    num_particles: int,
    lower: jax.Array,
    upper: jax.Array,
    args: Any,
    x0: Any,
) -> dict[str, jax.Array]:
    """Uniform positions in the box (particle 0 at `x0` if given), evaluated, as state fields."""
    lower, upper = check_bounds(lower, upper)
    dtype = lower.dtype
    r = uniforms(key, 1, (num_particles, lower.shape[0]), dtype)[0]
    positions = lower[None, :] + r * (upper - lower)[None, :]
    if x0 is not None:
        x0 = jnp.asarray(x0, dtype)
        if x0.shape != lower.shape:
            raise ValueError(f"x0 must have shape {lower.shape} like lower; got {x0.shape}")
        positions = positions.at[0].set(jnp.clip(x0, lower, upper))
    fitness, violation = evaluate(fun, positions, args)
    return _state_fields(positions, positions, fitness, violation, jnp.zeros((), jnp.int32))


def check_bounds(lower: Any, upper: Any) -> tuple[jax.Array, jax.Array]:
    """Bounds as arrays of one floating dtype, shape (num_dims,); ValueError on bad input.

    Values are checked (finite, lower < upper) when they are concrete, i.e. outside jit.
    """
    dtype = float_dtype(lower, upper)
    lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    if lower.ndim != 1 or lower.shape != upper.shape or lower.shape[0] < 1:
        raise ValueError(
            f"lower and upper must both have shape (num_dims,); got {lower.shape}, {upper.shape}"
        )
    if not isinstance(lower, jax.core.Tracer) and not isinstance(upper, jax.core.Tracer):
        lo, hi = np.asarray(lower), np.asarray(upper)
        for j in range(lo.shape[0]):
            if not (np.isfinite(lo[j]) and np.isfinite(hi[j]) and lo[j] < hi[j]):
                raise ValueError(
                    f"bounds row {j}: need finite lower[{j}] < upper[{j}]; got {lo[j]}, {hi[j]}"
                )
    return lower, upper


def check_config(num_particles: Any, num_iters: Any) -> None:
    """ValueError unless num_particles >= 2 and num_iters >= 1 are Python integers."""
    if not isinstance(num_particles, int | np.integer) or num_particles < 2:
        raise ValueError(f"num_particles must be an integer >= 2; got {num_particles!r}")
    if not isinstance(num_iters, int | np.integer) or num_iters < 1:
        raise ValueError(f"num_iters must be an integer >= 1; got {num_iters!r}")


def schedule_value(schedule: Any, iteration: jax.Array, dtype) -> jax.Array:
    """A float or an optax schedule (a callable of the step count) at `iteration`, in dtype."""
    value = schedule(iteration) if callable(schedule) else schedule
    return jnp.asarray(value).astype(dtype)
