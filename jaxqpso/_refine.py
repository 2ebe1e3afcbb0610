"""Local refinement of a swarm's best segment: a small barrier (interior-point) solve in JAX.

With the peak objectives the segment model is a linear programme in (z, s) (the `_segment`
module docstring): minimise s subject to |h_i(z)| <= s on the rows of the minimised quantity and
|h_r(z)| / limit_r <= 1 on all rows, with h = h0 + M z. A swarm gets near its optimum quickly but
closes the last percent of the gap slowly, because optima of linear programmes sit on vertices of
thin feasible regions. This refinement takes the swarm's result and finishes the job with damped
Newton steps on the logarithmic barrier (Boyd & Vandenberghe, Convex Optimization, Sec. 11.3),
in two phases:

1. phase I: minimise sigma subject to |h_r| / limit_r <= 1 + sigma, started from the swarm's best
   (sigma > max violation is always strictly feasible). It ends at the least-violating point;
   sigma < 0 certifies a strictly feasible one.
2. phase II: from there, minimise s (+ the tie-break) subject to the limits.

Damped Newton steps y <- y + dy / (1 + lambda) (lambda the Newton decrement) keep every iterate
strictly inside the barrier's domain without a line search, as the barrier is self-concordant,
so the refined point is feasible whenever phase I found a strictly feasible point. The caller
accepts the refined point only where Deb's rules say it is better than the swarm's.

Everything is fixed-size (fixed numbers of stages and Newton steps), pure and vmappable.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Refinement(NamedTuple):
    """Static settings of the barrier refinement (hashable).

    Attributes:
      stages: barrier parameter stages of phase II (t grows geometrically to its final value).
      newton_steps: damped Newton steps per stage.
      phase1_stages: stages of phase I.
      gap: target duality gap of phase II relative to the objective scale 1 (normalised units);
        None picks 1e-7 in float64 and 1e-5 in float32.
    """

    stages: int = 10
    newton_steps: int = 6
    phase1_stages: int = 8
    gap: float | None = None


_BIG = 1e6  # slack of inactive rows (normalised units): its barrier term is constant to 1e-12


def _newton_stage(y, t, rows, alpha, g, cost, quad, lin, steps):
    """`steps` damped Newton steps on t (c.y + y'Qy/2 + lin.y) - sum log(g - rows.z + alpha s)."""
    d1 = y.shape[-1]
    a = jnp.concatenate([rows, -alpha[:, None]], axis=-1)  # (m, d + 1), constraint a.y <= g

    def step(y, _):
        slack = g - a @ y
        slack = jnp.maximum(slack, jnp.finfo(y.dtype).tiny)
        inv = 1.0 / slack
        grad = t * (cost + quad @ y + lin) + a.T @ inv
        hess = t * quad + (a * (inv * inv)[:, None]).T @ a
        hess = hess + jnp.eye(d1, dtype=y.dtype) * (jnp.finfo(y.dtype).eps * jnp.trace(hess))
        dy = -jnp.linalg.solve(hess, grad)
        lam = jnp.sqrt(jnp.maximum(-grad @ dy, 0.0))
        y_new = y + dy / (1.0 + lam)
        ok = jnp.all(jnp.isfinite(y_new)) & jnp.all(g - a @ y_new > 0)
        return jnp.where(ok, y_new, y), None

    y, _ = jax.lax.scan(step, y, None, length=steps)
    return y


def refine_peak(
    z0: jax.Array,
    h0: jax.Array,
    hull: np.ndarray,
    inv_limit: jax.Array,
    objective_rows: np.ndarray,
    tie_quad: jax.Array,
    tie_lin: jax.Array,
    settings: Refinement,
) -> jax.Array:
    """Refine one segment's point z for the peak objective (module docstring).

    Args:
      z0: (d,) the swarm's best point.
      h0: (R,) hull rows at z = 0 (normalised units).
      hull: (R, d) constant map z -> hull rows.
      inv_limit: (R,) 1 / limit of each row.
      objective_rows: (R,) bool constant, the rows whose peak is minimised.
      tie_quad, tie_lin: (d, d) and (d,): the tie-break term z'Qz/2 + lin.z added to the
        objective in phase II (zero to disable).
      settings: `Refinement`.

    Returns:
      (d,) the refined point (strictly feasible when one was found; else the least violating).
    """
    dtype = z0.dtype
    d = z0.shape[0]
    m = jnp.asarray(hull, dtype)
    obj = jnp.asarray(objective_rows)
    scaled = m * inv_limit[:, None]
    h_scaled = h0 * inv_limit
    # Rows: epigraph (+, -) on the objective rows, then limits (+, -) on all rows.
    rows = jnp.concatenate([m, -m, scaled, -scaled], axis=0)
    g_epi = jnp.concatenate([jnp.where(obj, -h0, _BIG), jnp.where(obj, h0, _BIG)])
    g_lim = jnp.concatenate([1.0 - h_scaled, 1.0 + h_scaled])
    g = jnp.concatenate([g_epi, g_lim])
    num_rows = rows.shape[0]
    ones_epi = jnp.concatenate([obj, obj]).astype(dtype)
    zeros_lim = jnp.zeros(2 * h0.shape[0], dtype)
    ones_lim = jnp.ones(2 * h0.shape[0], dtype)
    cost = jnp.zeros(d + 1, dtype).at[d].set(1.0)
    zero_quad = jnp.zeros((d + 1, d + 1), dtype)
    zero_lin = jnp.zeros(d + 1, dtype)
    gap = settings.gap
    if gap is None:
        gap = 1e-7 if dtype == jnp.float64 else 1e-5
    t_final = num_rows / gap

    # Phase I: sigma relaxes the limits; the epigraph rows are switched off.
    g1 = jnp.concatenate([jnp.full(g_epi.shape, _BIG, dtype), g_lim])
    alpha1 = jnp.concatenate([jnp.zeros_like(ones_epi), ones_lim])
    viol = jnp.max(jnp.abs(h_scaled + scaled @ z0)) - 1.0
    y = jnp.concatenate([z0, (viol + 1.0)[None]])  # sigma = max|h|/limit: slack >= 1 on every row
    for t in np.geomspace(1.0, t_final, settings.phase1_stages):
        y = _newton_stage(
            y,
            jnp.asarray(t, dtype),
            rows,
            alpha1,
            g1,
            cost,
            zero_quad,
            zero_lin,
            settings.newton_steps,
        )
    z1, sigma = y[:d], y[d]

    # Phase II from the phase-I point, when it is strictly feasible.
    peak = jnp.max(jnp.where(obj, jnp.abs(h0 + m @ z1), 0.0))
    y = jnp.concatenate([z1, (peak + 1.0)[None]])
    alpha2 = jnp.concatenate([ones_epi, zeros_lim])
    quad = zero_quad.at[:d, :d].set(tie_quad)
    lin = zero_lin.at[:d].set(tie_lin)
    for t in np.geomspace(1.0, t_final, settings.stages):
        y = _newton_stage(
            y, jnp.asarray(t, dtype), rows, alpha2, g, cost, quad, lin, settings.newton_steps
        )
    return jnp.where(sigma < 0, y[:d], z1)
