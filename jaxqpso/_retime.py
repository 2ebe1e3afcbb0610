"""Retimed CP paths: via times that make a sampled path as fast as the limits allow.

Given only the via positions of a path (K + 1 samples of J joints) and its boundary states,
`retime_path` chooses the via times t_0 < ... < t_K. All joints pass each via together; the via
velocities and accelerations are those of the clamped cubic spline through the positions at the
chosen times (`jaxqpso.cubic_spline`, the boundary velocities as its end conditions, the
boundary accelerations set at the ends), so they stay consistent with the times.

The times are a fixed point. Each segment's duration T_k must be the common shortest duration
(`minimum_duration(..., axis=joints)`) of its joints given the via states, and those states
depend on all durations. Starting from a per-segment estimate, every iteration

1. computes the via states at the current times; a via whose spline velocity or acceleration is
   beyond a limit lengthens its two segments by the excess and the iteration ends there;
2. plans every segment at its current duration (the exact solver) and keeps the times as a
   candidate where every segment is certified;
3. moves each duration to the synchronised shortest duration under the current via states
   (optionally damped), where that is finite, else lengthens it by half.

The shortest candidate is returned with its plan; if no iteration gave one, the last times are
stretched until every segment is certified. This is a local search: the result is a certified
path no slower than the best uniform time scaling of the initial estimate in the tests, not a
proven time optimum (a speed profile optimiser such as TOPP-RA solves the path-parameter
problem exactly, without a jerk limit and at grid points only; `bench/retime.py`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso._duration import minimum_duration
from jaxqpso._path import PathPlan, plan_path
from jaxqpso._segment import DEFAULT_DEGREE, default_tile
from jaxqpso._spline import cubic_spline


class RetimedPath(NamedTuple):
    """A retimed path.

    Attributes:
      times: (K + 1,) the chosen via times (from `t0`).
      plan: `PathPlan` of the path at those times (via states consistent with them).
      iterations: iterations run.
      candidates: number of iterations whose times were certified on every segment.
    """

    times: np.ndarray
    plan: PathPlan
    iterations: int
    candidates: int


def _states(times, positions, start, end):
    """Via velocities and accelerations at `times` (clamped spline, boundary states set)."""
    spline = cubic_spline(
        jnp.asarray(times), jnp.asarray(positions), bc="clamped", end_velocities=(start[0], end[0])
    )
    vel = np.array(spline.velocities, np.float64)
    acc = np.array(spline.accelerations, np.float64)
    vel[0], vel[-1] = start[0], end[0]
    acc[0], acc[-1] = start[1], end[1]
    return vel, acc


def _plan(times, positions, vel, acc, limits, key, dtype, **kw) -> PathPlan:
    def f(x):
        return jnp.asarray(x, dtype)

    return plan_path(
        f(times), f(positions), velocities=f(vel), accelerations=f(acc), vmax=limits[0],
        amax=limits[1], jmax=limits[2], key=key, solver="exact", **kw,
    )  # fmt: skip


def retime_path(
    positions,
    *,
    vmax,
    amax,
    jmax,
    key: jax.Array,
    start_state=None,
    end_state=None,
    t0: float = 0.0,
    iterations: int = 8,
    damping: float = 0.0,
    degree: int = DEFAULT_DEGREE,
    tile: int | None = None,
) -> RetimedPath:
    """Via times for a sampled path that make it as fast as the limits allow (module docstring).

    Args:
      positions: (K + 1, J) via positions, K >= 1.
      vmax, amax, jmax: limits, scalars or (J,).
      key: PRNG key (passed to the planner; the exact solver uses no randomness).
      start_state, end_state: (velocities, accelerations) at the ends, each scalar or (J,);
        default at rest (zeros).
      t0: the first via time.
      iterations: fixed-point iterations (each one `plan_segments` and one
        `minimum_duration` call on the K x J segments).
      damping: weight of the current duration in each update (0: move to the shortest
        duration under the current via states).
      degree: Bernstein degree of the segments.
      tile: segments per compiled tile (`plan_segments`); None: `default_tile(K * J)`.

    Returns:
      `RetimedPath(times, plan, iterations, candidates)`; every segment of `plan` is
      certified unless no stretching up to 2^10 times the estimate made it so (then
      `plan.feasible` says where).

    >>> import jax, numpy as np
    >>> q = np.stack([np.sin(np.linspace(0, 2, 6)), np.linspace(0, 1, 6) ** 2], axis=1)
    >>> path = retime_path(q, vmax=1.0, amax=2.0, jmax=10.0, key=jax.random.key(0))
    >>> bool(np.all(np.diff(path.times) > 0)), bool(np.all(path.plan.feasible))
    (True, True)
    """
    pos = np.asarray(positions, np.float64)
    if pos.ndim != 2 or pos.shape[0] < 2:
        raise ValueError(f"positions must have shape (K + 1, J) with K >= 1, got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        i, j = (int(x) for x in np.argwhere(~np.isfinite(pos))[0])
        raise ValueError(f"positions[{i}, {j}] is not finite: {pos[i, j]}")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    k, j = pos.shape[0] - 1, pos.shape[1]
    limits = []
    for name, x in (("vmax", vmax), ("amax", amax), ("jmax", jmax)):
        x = np.broadcast_to(np.asarray(x, np.float64), (j,))
        if not np.all(x > 0) or not np.all(np.isfinite(x)):
            bad = int(np.argwhere(~(x > 0) | ~np.isfinite(x))[0, 0])
            raise ValueError(f"{name}[{bad}] must be finite and > 0, got {x[bad]}")
        limits.append(x)
    vlim, alim, jlim = limits

    def state(s, name):
        if s is None:
            return np.zeros(j), np.zeros(j)
        v, a = (np.broadcast_to(np.asarray(x, np.float64), (j,)) for x in s)
        for label, x, lim in (("velocity", v, vlim), ("acceleration", a, alim)):
            if np.any(np.abs(x) > lim):
                bad = int(np.argmax(np.abs(x) > lim))
                raise ValueError(f"{name} {label}[{bad}] = {x[bad]} exceeds its limit {lim[bad]}")
        return v, a

    start, end = state(start_state, "start_state"), state(end_state, "end_state")
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping must lie in [0, 1), got {damping}")
    kw = dict(degree=degree, tile=default_tile(k * j) if tile is None else tile)
    dtype = jnp.result_type(float)
    dp = np.abs(np.diff(pos, axis=0))
    # Rest-to-rest time-optimal-like estimate per joint (velocity, acceleration, jerk bound).
    est = np.maximum.reduce([dp / vlim, 2 * np.sqrt(dp / alim), np.cbrt(32 * dp / jlim)]).max(1)
    est = np.maximum(est, 1e-3 * max(est.max(), 1e-12))
    durations = est.copy()
    best, best_plan, candidates = None, None, 0
    for _ in range(iterations):
        times = t0 + np.concatenate([[0.0], np.cumsum(durations)])
        vel, acc = _states(times, pos, start, end)
        excess = np.maximum(np.abs(vel) / vlim, np.sqrt(np.abs(acc) / alim)).max(axis=1)
        if np.any(excess > 1.0):
            grow = np.maximum(excess[:-1], excess[1:])
            durations = np.where(grow > 1.0, durations * grow * 1.05, durations)
            continue
        # Planned as the returned path will be (plan_path), so that a candidate is certified
        # exactly as returned.
        plan = _plan(times, pos, vel, acc, limits, key, dtype, **kw)
        if bool(np.all(plan.feasible)):
            candidates += 1
            if best is None or times[-1] < best[-1]:
                best, best_plan = times, plan
        short = minimum_duration(plan.problems, key=key, axis=1, **kw)
        target = np.asarray(short.duration[:, 0], np.float64)
        durations = np.where(
            np.isfinite(target), damping * durations + (1 - damping) * target, durations * 1.5
        )
    if best is None:
        times = t0 + np.concatenate([[0.0], np.cumsum(durations)])
        for _ in range(40):
            vel, acc = _states(times, pos, start, end)
            ok = np.all(np.abs(vel) <= vlim) and np.all(np.abs(acc) <= alim)
            if ok:
                best_plan = _plan(times, pos, vel, acc, limits, key, dtype, **kw)
                if bool(np.all(best_plan.feasible)):
                    break
            times = t0 + (times - t0) * 1.2
        if best_plan is None or not np.array_equal(np.asarray(best_plan.times), times):
            vel, acc = _states(times, pos, start, end)
            best_plan = _plan(times, pos, vel, acc, limits, key, dtype, **kw)
    # The shortest candidate's plan is the one returned: it is not planned again.
    return RetimedPath(np.asarray(best_plan.times), best_plan, iterations, candidates)
