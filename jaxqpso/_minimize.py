"""`minimize`: a whole swarm run in one `jax.lax.scan`, jit- and vmap-friendly."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxqpso._iqpso import iqpso
from jaxqpso._pso import pso
from jaxqpso._qpso import qpso
from jaxqpso._swarm_common import check_bounds

METHODS: dict[str, Callable] = {"pso": pso, "qpso": qpso, "iqpso": iqpso}


class OptimizeResult(NamedTuple):
    """Result of `minimize`; floats in the dtype of the bounds.

    Attributes:
      x: best position found (global best under Deb's rules), shape (num_dims,).
      fun: objective at x, shape ().
      violation: constraint violation at x (0 = feasible), shape ().
      feasible: whether violation <= 0, bool, shape ().
      history: best-so-far objective after each iteration, shape (num_iters,).
      history_violation: its violation after each iteration, shape (num_iters,).
      num_evaluations: calls of `fun`, num_particles * (num_iters + 1), int32, shape ().
    """

    x: jax.Array
    fun: jax.Array
    violation: jax.Array
    feasible: jax.Array
    history: jax.Array
    history_violation: jax.Array
    num_evaluations: jax.Array


def minimize(
    fun: Callable,
    lower: Any,
    upper: Any,
    *,
    key: jax.Array,
    method: str = "iqpso",
    num_particles: int = 32,
    num_iters: int = 200,
    args: Any = None,
    x0: Any = None,
    **options: Any,
) -> OptimizeResult:
    """Minimise `fun` over the box [lower, upper] with PSO, QPSO or IQPSO.

    The run is one `jax.lax.scan` of the method's `step`, so `minimize` works inside `jax.jit`
    (with `fun`, `method`, `num_particles`, `num_iters` and the options static) and under
    `jax.vmap` over `key`, `lower`, `upper`, `args` and `x0`. The same key gives the same
    result bit for bit. A batched run equals the per-problem runs bit for bit where XLA emits
    the same arithmetic for both: the swarm avoids batch-dependent reductions, but on CPUs
    with FMA, XLA fuses a*b+c in vectorised loop bodies and not in their remainders, so the
    last bits (and, after many iterations, the path of a chaotic swarm) can differ unless
    FMA is off (`XLA_FLAGS=--xla_cpu_max_isa=AVX`) and `fun` writes short sums as explicit
    adds rather than `jnp.sum` (whose order XLA picks per shape).

    Args:
      fun: `fun(x, args)` (or `fun(x)` when `args` is None), x of shape (num_dims,), returning
        a scalar objective or a tuple `(objective, violation)` with violation >= 0.
      lower, upper: box bounds, shape (num_dims,); their dtype is the dtype of the run.
      key: a `jax.random.key`.
      method: "iqpso" (default), "qpso" or "pso".
      num_particles: swarm size.
      num_iters: number of iterations after the initial evaluation.
      args: problem data passed to `fun`, any pytree of arrays.
      x0: optional start point, shape (num_dims,), given to particle 0 (warm start).
      **options: keyword options of `jaxqpso.iqpso`, `jaxqpso.qpso` or `jaxqpso.pso`.

    Returns:
      An `OptimizeResult`.

    >>> import jax, jax.numpy as jnp
    >>> res = minimize(lambda x: jnp.sum((x - 0.5) ** 2), -jnp.ones(3), jnp.ones(3),
    ...                key=jax.random.key(0), num_iters=100)
    >>> bool(res.fun < 1e-8), res.history.shape, int(res.num_evaluations)
    (True, (100,), 3232)
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {tuple(METHODS)}; got {method!r}")
    lower, upper = check_bounds(lower, upper)
    init, step = METHODS[method](fun, num_particles, num_iters, **options)
    init_key, run_key = jax.random.split(key)
    state = init(init_key, lower, upper, args, x0)

    def body(state, step_key):
        state = step(step_key, state, lower, upper, args)
        return state, (state.gbest_fitness, state.gbest_violation)

    state, (history, history_violation) = jax.lax.scan(
        body, state, jax.random.split(run_key, num_iters)
    )
    return OptimizeResult(
        x=state.gbest_position,
        fun=state.gbest_fitness,
        violation=state.gbest_violation,
        feasible=state.gbest_violation <= 0,
        history=history,
        history_violation=history_violation,
        num_evaluations=jnp.asarray(num_particles * (num_iters + 1), jnp.int32),
    )
