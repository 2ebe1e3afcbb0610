"""A straightforward NumPy IQPSO of the planner's swarm, one segment at a time (benchmark peer).

Same algorithm and budget as `jaxqpso.plan_segments(..., solver="swarm")` at its defaults: the
normalised Bernstein model (h = h0 + M z), the peak objective with the RMS tie-break, Deb's rules,
IQPSO's rank-form evolution speed (Eq. 32), group dispersion (Eq. 34), attractor and step
(Eq. 33, 35, "invariant" centre), re-draw of out-of-box coordinates and natural selection. It uses
NumPy's own random numbers, so its runs are statistically, not bitwise, the same as the JAX ones.
Vectorised over the particles of one swarm, as a NumPy user would write it; the Python loop runs
over iterations and segments.
"""

from __future__ import annotations

import numpy as np


def _deb_key(f, v):
    """Sort key under Deb's rules: feasible first by objective, then infeasible by violation."""
    feasible = v <= 0
    return np.lexsort((np.where(feasible, f, v), ~feasible))


def _fitness(z, seg, lay):
    """Objective and violation of particles z (P, d) for one segment's model data."""
    h = seg["h0"] + z @ lay["hull"].T
    b = seg["bp"] + z @ lay["null"].T
    peak = np.max(np.abs(h[:, lay["acc"]]), axis=1)
    rms = np.sqrt(np.einsum("pi,ij,pj->p", b, lay["gram"], b))
    f = peak + lay["tie_break"] * rms
    violation = np.max(np.maximum(np.abs(h) * seg["inv_limit"] - 1.0, 0.0), axis=1)
    return f, violation


def iqpso_segment(seg, lay, rng, num_particles=16, num_iters=50, strength=0.25, fraction=0.1):
    """Run IQPSO on one segment; returns (z, objective, violation) of the global best."""
    radius = lay["radius"]
    lo, hi = -radius, radius
    d = radius.shape[0]
    num_replaced = int(round(fraction * num_particles))
    x = lo + rng.random((num_particles, d)) * (hi - lo)
    x[0] = 0.0  # the planner's warm start at the minimum-norm trajectory
    f, v = _fitness(x, seg, lay)
    pbest, pf, pv = x.copy(), f.copy(), v.copy()
    for it in range(num_iters):
        order = _deb_key(pf, pv)
        g = pbest[order[0]]
        rank = np.empty(num_particles)
        rank[order] = np.arange(num_particles)
        ip = 1.0 / (1.0 + strength * rank / (num_particles - 1))  # Eq. 32 (rank form)
        spread = np.mean(np.abs(x - x.mean(axis=0)), axis=0)
        gs = np.clip(1.0 - 16.0 * spread / (hi - lo), 0.0, 1.0)  # Eq. 34 (our reading)
        alpha = 1.0 - 0.5 * it / num_iters
        phi, u, s, r = rng.random((4, num_particles, d))
        attractor = g + phi * ip[:, None] * (pbest - g)  # Eq. 33
        centre = g + (pbest.mean(axis=0) - g) * (1.0 - gs)
        sign = np.where(s < 0.5, 1.0, -1.0)
        x = attractor + sign * alpha * np.abs(centre - x) * np.log(1.0 / u)  # Eq. 35
        out = (x < lo) | (x > hi)
        x = np.where(out, lo + r * (hi - lo), x)
        f, v = _fitness(x, seg, lay)
        better = np.where(
            (v <= 0) & (pv <= 0), f < pf, np.where((v <= 0) != (pv <= 0), v <= 0, v < pv)
        )
        pbest[better], pf[better], pv[better] = x[better], f[better], v[better]
        if num_replaced:
            cur = _deb_key(f, v)
            x[cur[::-1][:num_replaced]] = x[cur[:num_replaced]]
    best = _deb_key(pf, pv)[0]
    return pbest[best], pf[best], pv[best]
