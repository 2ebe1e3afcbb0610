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

Everything is fixed-size (fixed numbers of stages and Newton steps), pure and batched.

How it is computed (this is the planner's hot loop). M is one constant matrix per degree, and
every constraint row is +-c_r M_r (c_r = 1 on the epigraph rows, 1 / limit_r on the limit rows).
So the barrier's gradient and Hessian need only the R products u = M z, per-row weights and the
reductions M' r and M' diag(D) M, never the (4R, d + 1) constraint matrix. Arrays are laid out
(batch, rows), and every reduction over the rows is a matrix product with a constant matrix: the
gradient is r M, the Hessian's d (d + 1) / 2 distinct entries are D Q with Q_r,(j,k) = M_rj M_rk,
and the row sums are products with a vector of ones. XLA:CPU runs such products as dense
matrix multiplications, where a reduction over ~100 rows would be emitted as a scalar loop, and
a few large operations per Newton step keep the per-operation overhead small. The products run at
`Precision.HIGHEST`, so a GPU does not round them to TF32. The (d + 1)-square Newton system is
solved by an unrolled Cholesky factorisation written in elementwise operations over the batch.
(XLA's products and reductions choose their blocking from the shapes, so the planner runs this
on fixed-size tiles of segments, which keeps a segment's bits independent of the batch it is
planned in; see `_segment`.)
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


def _dot(x: jax.Array, m: jax.Array) -> jax.Array:
    """x @ m at full precision (no TF32 or bfloat16 passes on accelerators)."""
    return jnp.dot(x, m, precision=jax.lax.Precision.HIGHEST)


def _cholesky_solve(h: list[list[jax.Array]], g: list[jax.Array]) -> list[jax.Array]:
    """Solve H x = g for a batch of small SPD systems given entrywise (lists of (B,) arrays).

    Unrolled Cholesky H = L L' and two triangular solves; a non-positive pivot gives NaN, which
    the caller's finiteness check rejects.
    """
    k = len(g)
    low = [[None] * k for _ in range(k)]
    for j in range(k):
        acc = h[j][j]
        for p in range(j):
            acc = acc - low[j][p] * low[j][p]
        low[j][j] = jnp.sqrt(acc)
        inv = 1.0 / low[j][j]
        for i in range(j + 1, k):
            acc = h[i][j]
            for p in range(j):
                acc = acc - low[i][p] * low[j][p]
            low[i][j] = acc * inv
    w = [None] * k
    for i in range(k):
        acc = g[i]
        for p in range(i):
            acc = acc - low[i][p] * w[p]
        w[i] = acc / low[i][i]
    x = [None] * k
    for i in reversed(range(k)):
        acc = w[i]
        for p in range(i + 1, k):
            acc = acc - low[p][i] * x[p]
        x[i] = acc / low[i][i]
    return x


class _Rows(NamedTuple):
    """Per-segment row data, (B, R) each."""

    h0: jax.Array  # hull rows at z = 0
    c: jax.Array  # 1 / limit
    hs: jax.Array  # h0 / limit


class _Consts(NamedTuple):
    """Constant matrices of the layout, in the working dtype."""

    mt: jax.Array  # (d, R) = M', for u = z M'
    m: jax.Array  # (R, d)
    m_obj: jax.Array  # (R_obj, d), the objective rows of M
    q: jax.Array  # (R, d (d + 1) / 2), columns M_j * M_k for j <= k
    ones: jax.Array  # (R,)
    ones_obj: jax.Array  # (R_obj,)


def _slacks(z, s, rows: _Rows, k: _Consts, lo: int, hi: int, phase: int):
    """Slacks of the constraint rows at (z, s): a tuple of (B, R_k) arrays (positive inside).

    phase 1: the limit rows relaxed by sigma = s. phase 2: the limit rows, and the epigraph rows
    |h| <= s on the objective rows lo:hi.
    """
    u = _dot(z, k.mt)
    cu = rows.c * u
    lim_p = 1.0 - rows.hs - cu
    lim_m = 1.0 + rows.hs + cu
    if phase == 1:
        return lim_p + s[:, None], lim_m + s[:, None]
    hu = rows.h0[:, lo:hi] + u[:, lo:hi]
    return lim_p, lim_m, s[:, None] - hu, s[:, None] + hu


def _all_positive(slacks, k: _Consts) -> jax.Array:
    """(B,) whether every slack is > 0 (a NaN slack counts as not positive)."""
    bad = None
    for sl in slacks:
        ones = k.ones if sl.shape[-1] == k.ones.shape[0] else k.ones_obj
        count = _dot((~(sl > 0)).astype(sl.dtype), ones)
        bad = count if bad is None else bad + count
    return bad == 0


def _newton_direction(z, s, slacks, t, rows: _Rows, k: _Consts, lo, hi, phase, quad, lin):
    """Damped Newton step of t (s + z'Qz/2 + lin.z) + barrier at the current point: (dz, ds)."""
    dtype = s.dtype
    d = z.shape[-1]
    tiny = jnp.finfo(dtype).tiny
    inv = [1.0 / jnp.maximum(sl, tiny) for sl in slacks]
    ip, im = inv[0], inv[1]
    c = rows.c
    # Limit rows a = [+-c M_r, -alpha]: gradient c (ip - im), Hessian weights c^2 (ip^2 + im^2).
    r = c * (ip - im)
    dd = c * c * (ip * ip + im * im)
    if phase == 1:  # alpha = 1 on the limit rows
        grad_s = t - _dot(ip + im, k.ones)
        h_ss = _dot(ip * ip + im * im, k.ones)
        h_zs = -_dot(c * (ip * ip - im * im), k.m)
    else:  # epigraph rows a = [+-M_r, -1] on rows lo:hi; the limit rows have alpha = 0
        ep, em = inv[2], inv[3]
        # Slack s - h is the "+" row (h <= s), slack s + h the "-" row.
        pad = [(0, 0), (lo, r.shape[-1] - hi)]
        r = r + jnp.pad(ep - em, pad)
        dd = dd + jnp.pad(ep * ep + em * em, pad)
        grad_s = t - _dot(ep + em, k.ones_obj)
        h_ss = _dot(ep * ep + em * em, k.ones_obj)
        h_zs = -_dot(ep * ep - em * em, k.m_obj)
    grad_z = _dot(r, k.m)  # (B, d)
    hq = _dot(dd, k.q)  # the distinct entries of M' diag(dd) M, (j, k) with j <= k
    h = [[None] * (d + 1) for _ in range(d + 1)]
    idx = 0
    for j in range(d):
        for kk in range(j, d):
            h[j][kk] = h[kk][j] = hq[:, idx]
            idx += 1
    g = [grad_z[:, j] for j in range(d)]
    if phase == 2 and quad is not None:
        for j in range(d):
            gj = lin[:, j]
            for kk in range(d):
                gj = gj + quad[j][kk] * z[:, kk]
                h[j][kk] = h[j][kk] + t * quad[j][kk]
            g[j] = g[j] + t * gj
    for j in range(d):
        h[j][d] = h[d][j] = h_zs[:, j]
    h[d][d] = h_ss
    # Tikhonov floor relative to the trace keeps the factorisation defined in every case.
    trace = h[0][0]
    for j in range(1, d + 1):
        trace = trace + h[j][j]
    floor = jnp.finfo(dtype).eps * trace
    for j in range(d + 1):
        h[j][j] = h[j][j] + floor
    grad = g + [grad_s]
    step = [-x for x in _cholesky_solve(h, grad)]
    dec = -grad[0] * step[0]
    for j in range(1, d + 1):
        dec = dec - grad[j] * step[j]
    lam = jnp.sqrt(jnp.maximum(dec, 0.0))
    damp = 1.0 / (1.0 + lam)
    return jnp.stack(step[:-1], axis=-1) * damp[:, None], step[-1] * damp


def _barrier(z, s, ts, rows, k, lo, hi, phase, quad, lin):
    """Damped Newton steps at the barrier weights `ts` (one per step), from (z, s) strictly inside.

    A step is kept only if it stays strictly inside and finite (rounding can defeat the damped
    step's guarantee); the check of each candidate shares its products with the next step.
    """

    def accept(z, s, sl, zc, sc):
        slc = _slacks(zc, sc, rows, k, lo, hi, phase)
        ok = _all_positive(slc, k) & jnp.all(jnp.isfinite(zc), axis=-1) & jnp.isfinite(sc)
        z = jnp.where(ok[:, None], zc, z)
        s = jnp.where(ok, sc, s)
        sl = tuple(jnp.where(ok[:, None], a, b) for a, b in zip(slc, sl, strict=True))
        return z, s, sl

    def body(carry, t):
        z, s, sl, zc, sc = carry
        z, s, sl = accept(z, s, sl, zc, sc)
        dz, ds = _newton_direction(z, s, sl, t, rows, k, lo, hi, phase, quad, lin)
        return (z, s, sl, z + dz, s + ds), None

    sl = _slacks(z, s, rows, k, lo, hi, phase)
    carry = (z, s, sl, z, s)
    carry, _ = jax.lax.scan(body, carry, ts)
    z, s, _ = accept(*carry)
    return z, s


def refine_peak_batch(
    z0: jax.Array,
    h0: jax.Array,
    hull: np.ndarray,
    inv_limit: jax.Array,
    objective_rows: np.ndarray,
    tie_quad: np.ndarray | None,
    tie_lin: jax.Array | None,
    settings: Refinement,
) -> jax.Array:
    """Refine a batch of points z for the peak objective (module docstring).

    Args:
      z0: (B, d) the swarm's best points.
      h0: (B, R) hull rows at z = 0 (normalised units).
      hull: (R, d) constant NumPy map z -> hull rows.
      inv_limit: (B, R) 1 / limit of each row.
      objective_rows: (R,) bool NumPy constant, the rows whose peak is minimised (one contiguous
        block).
      tie_quad, tie_lin: (d, d) NumPy constant and (B, d): the tie-break term z'Qz/2 + lin.z
        added to the objective in phase II (None to disable).
      settings: `Refinement`.

    Returns:
      (B, d) refined points (strictly feasible where one was found; else the least violating).
    """
    dtype = z0.dtype
    d = z0.shape[-1]
    hull = np.asarray(hull, np.float64)
    where = np.flatnonzero(np.asarray(objective_rows))
    lo, hi = int(where[0]), int(where[-1]) + 1
    if hi - lo != where.size:
        raise ValueError("objective_rows must be one contiguous block of rows")
    rows = _Rows(h0, inv_limit, h0 * inv_limit)
    pairs = [(j, kk) for j in range(d) for kk in range(j, d)]
    consts = _Consts(
        mt=jnp.asarray(hull.T, dtype),
        m=jnp.asarray(hull, dtype),
        m_obj=jnp.asarray(hull[lo:hi], dtype),
        q=jnp.asarray(np.stack([hull[:, j] * hull[:, kk] for j, kk in pairs], axis=1), dtype),
        ones=jnp.ones((hull.shape[0],), dtype),
        ones_obj=jnp.ones((hi - lo,), dtype),
    )
    quad = None
    if tie_quad is not None:
        quad = [[jnp.asarray(tie_quad[j, kk], dtype) for kk in range(d)] for j in range(d)]
    gap = settings.gap
    if gap is None:
        gap = 1e-7 if dtype == jnp.float64 else 1e-5
    # The barrier's duality gap is (number of rows) / t; its final t meets `gap`.
    num_rows = 2 * (hi - lo) + 2 * hull.shape[0]
    t_final = num_rows / gap

    def schedule(stages):
        ts = np.repeat(np.geomspace(1.0, t_final, stages), settings.newton_steps)
        return jnp.asarray(ts, dtype)

    # Phase I: sigma = max |h| / limit (the violation + 1) gives slack >= 1 on every row.
    sigma0 = jnp.max(jnp.abs(rows.hs + rows.c * _dot(z0, consts.mt)), axis=-1)
    phase1 = schedule(settings.phase1_stages)
    z1, sigma = _barrier(z0, sigma0, phase1, rows, consts, lo, hi, 1, None, None)
    # Phase II from the phase-I point, when it is strictly feasible.
    peak = jnp.max(jnp.abs(rows.h0[:, lo:hi] + _dot(z1, consts.mt)[:, lo:hi]), axis=-1)
    phase2 = schedule(settings.stages)
    z2, _ = _barrier(z1, peak + 1.0, phase2, rows, consts, lo, hi, 2, quad, tie_lin)
    return jnp.where((sigma < 0)[:, None], z2, z1)
