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
reductions M' r and M' diag(D) M, never the (4R, d + 1) constraint matrix; the Hessian's
d (d + 1) / 2 distinct entries are one weighted sum over rows each. The batch is the minor
(vector) axis of every array, and the (d + 1)-square Newton system is solved by an unrolled
Cholesky factorisation written in elementwise operations, so the whole batch runs in wide vector
instructions instead of one tiny LAPACK call per segment. (XLA's reductions choose their
vectorisation from the shapes, so the planner runs this on fixed-size tiles of segments, which
keeps a segment's bits independent of the batch it is planned in; see `_segment`.)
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


def _cols(m: np.ndarray, dtype) -> list[jax.Array]:
    """Columns of a constant (R, k) matrix as (R, 1) arrays, to broadcast over a minor batch."""
    return [jnp.asarray(m[:, j : j + 1], dtype) for j in range(m.shape[1])]


def _apply(cols: list[jax.Array], z: list[jax.Array]) -> jax.Array:
    """(R, B) = M z for z given as k arrays (B,): a fixed-order sum of k scaled columns."""
    out = cols[0] * z[0][None, :]
    for c, x in zip(cols[1:], z[1:], strict=True):
        out = out + c * x[None, :]
    return out


def _reduce(cols: list[jax.Array], r: jax.Array) -> list[jax.Array]:
    """M' r for r (R, B): k arrays (B,), each a sum over rows."""
    return [jnp.sum(c * r, axis=0) for c in cols]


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
    """Per-segment row data, rows leading and the batch minor: (R, B) each."""

    h0: jax.Array  # hull rows at z = 0
    c: jax.Array  # 1 / limit
    hs: jax.Array  # h0 / limit


def _slacks(u, s, rows: _Rows, lo: int, hi: int, phase: int):
    """Slacks of the constraint rows at (u = M z, s): a tuple of (R_k, B) arrays (positive inside).

    phase 1: the limit rows relaxed by sigma = s. phase 2: the epigraph rows |h| <= s on the
    objective rows lo:hi, and the limit rows.
    """
    cu = rows.c * u
    lim_p = 1.0 - rows.hs - cu
    lim_m = 1.0 + rows.hs + cu
    if phase == 1:
        return lim_p + s[None, :], lim_m + s[None, :]
    hu = rows.h0[lo:hi] + u[lo:hi]
    return lim_p, lim_m, s[None, :] - hu, s[None, :] + hu


def _add_block(x: jax.Array, y: jax.Array, lo: int, hi: int) -> jax.Array:
    """x with y added to its rows lo:hi (static), without a scatter."""
    return jnp.concatenate([x[:lo], x[lo:hi] + y, x[hi:]], axis=0)


def _all_positive(slacks) -> jax.Array:
    ok = None
    for sl in slacks:
        okk = jnp.all(sl > 0, axis=0)
        ok = okk if ok is None else ok & okk
    return ok


def _newton_direction(z, s, slacks, t, rows: _Rows, mcols, qcols, lo, hi, phase, quad, lin):
    """Damped Newton step of t (s + z'Qz/2 + lin.z) + barrier at the current point: (dz, ds)."""
    dtype = s.dtype
    d = len(z)
    tiny = jnp.finfo(dtype).tiny
    inv = [1.0 / jnp.maximum(sl, tiny) for sl in slacks]
    ip, im = inv[0], inv[1]
    c = rows.c
    # Limit rows a = [+-c M_r, -alpha]: gradient c (ip - im), Hessian weights c^2 (ip^2 + im^2).
    r = c * (ip - im)
    dd = c * c * (ip * ip + im * im)
    if phase == 1:  # alpha = 1 on the limit rows
        e = c * (ip * ip - im * im)
        grad_s = t - jnp.sum(ip + im, axis=0)
        h_ss = jnp.sum(ip * ip + im * im, axis=0)
        h_zs = [-x for x in _reduce(mcols, e)]
    else:  # epigraph rows a = [+-M_r, -1] on rows lo:hi; the limit rows have alpha = 0
        ep, em = inv[2], inv[3]
        # Slack s - h is the "+" row (h <= s), slack s + h the "-" row.
        r = _add_block(r, ep - em, lo, hi)
        dd = _add_block(dd, ep * ep + em * em, lo, hi)
        grad_s = t - jnp.sum(ep + em, axis=0)
        h_ss = jnp.sum(ep * ep + em * em, axis=0)
        h_zs = [-x for x in _reduce([m[lo:hi] for m in mcols], ep * ep - em * em)]
    grad_z = _reduce(mcols, r)
    hq = _reduce(qcols, dd)  # the distinct entries of M' diag(dd) M, (j, k) with j <= k
    h = [[None] * (d + 1) for _ in range(d + 1)]
    idx = 0
    for j in range(d):
        for k in range(j, d):
            h[j][k] = h[k][j] = hq[idx]
            idx += 1
    if phase == 2 and quad is not None:
        for j in range(d):
            gj = lin[j]
            for k in range(d):
                gj = gj + quad[j][k] * z[k]
                h[j][k] = h[j][k] + t * quad[j][k]
            grad_z[j] = grad_z[j] + t * gj
    for j in range(d):
        h[j][d] = h[d][j] = h_zs[j]
    h[d][d] = h_ss
    # Tikhonov floor relative to the trace keeps the factorisation defined in every case.
    trace = h[0][0]
    for j in range(1, d + 1):
        trace = trace + h[j][j]
    floor = jnp.finfo(dtype).eps * trace
    for j in range(d + 1):
        h[j][j] = h[j][j] + floor
    grad = grad_z + [grad_s]
    step = [-x for x in _cholesky_solve(h, grad)]
    dec = -grad[0] * step[0]
    for j in range(1, d + 1):
        dec = dec - grad[j] * step[j]
    lam = jnp.sqrt(jnp.maximum(dec, 0.0))
    damp = 1.0 / (1.0 + lam)
    return [x * damp for x in step]


def _barrier(z, s, ts, rows, mcols, qcols, lo, hi, phase, quad, lin, steps):
    """Damped Newton steps at the barrier weights `ts` (one per step), from (z, s) strictly inside.

    A step is kept only if it stays strictly inside and finite (rounding can defeat the damped
    step's guarantee); the check of each candidate shares its products with the next step.
    """

    def point(z, s):
        u = _apply(mcols, z)
        return _slacks(u, s, rows, lo, hi, phase)

    def accept(z, s, sl, zc, sc):
        slc = point(zc, sc)
        ok = _all_positive(slc)
        for x in zc + [sc]:
            ok = ok & jnp.isfinite(x)
        z = [jnp.where(ok, a, b) for a, b in zip(zc, z, strict=True)]
        s = jnp.where(ok, sc, s)
        sl = tuple(jnp.where(ok[None, :], a, b) for a, b in zip(slc, sl, strict=True))
        return z, s, sl

    def body(carry, t):
        z, s, sl, zc, sc = carry
        z, s, sl = accept(z, s, sl, zc, sc)
        step = _newton_direction(z, s, sl, t, rows, mcols, qcols, lo, hi, phase, quad, lin)
        zc = [a + b for a, b in zip(z, step[:-1], strict=True)]
        return (z, s, sl, zc, s + step[-1]), None

    sl = point(z, s)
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
    rows = _Rows(h0.T, inv_limit.T, (h0 * inv_limit).T)
    mcols = _cols(hull, dtype)
    pairs = [(j, k) for j in range(d) for k in range(j, d)]
    qcols = _cols(np.stack([hull[:, j] * hull[:, k] for j, k in pairs], axis=1), dtype)
    zs = [z0[:, j] for j in range(d)]
    quad = lin = None
    if tie_quad is not None:
        quad = [[jnp.asarray(tie_quad[j, k], dtype) for k in range(d)] for j in range(d)]
        lin = [tie_lin[:, j] for j in range(d)]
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
    u0 = _apply(mcols, zs)
    sigma0 = jnp.max(jnp.abs(rows.hs + rows.c * u0), axis=0)
    z1, sigma = _barrier(
        zs,
        sigma0,
        schedule(settings.phase1_stages),
        rows,
        mcols,
        qcols,
        lo,
        hi,
        1,
        None,
        None,
        settings.newton_steps,
    )
    # Phase II from the phase-I point, when it is strictly feasible.
    u1 = _apply(mcols, z1)
    peak = jnp.max(jnp.abs(rows.h0[lo:hi] + u1[lo:hi]), axis=0)
    z2, _ = _barrier(
        z1,
        peak + 1.0,
        schedule(settings.stages),
        rows,
        mcols,
        qcols,
        lo,
        hi,
        2,
        quad,
        lin,
        settings.newton_steps,
    )
    out = [jnp.where(sigma < 0, a, b) for a, b in zip(z2, z1, strict=True)]
    return jnp.stack(out, axis=-1)


def refine_peak(
    z0: jax.Array,
    h0: jax.Array,
    hull: np.ndarray,
    inv_limit: jax.Array,
    objective_rows: np.ndarray,
    tie_quad: np.ndarray | None,
    tie_lin: jax.Array | None,
    settings: Refinement,
) -> jax.Array:
    """Refine one segment's point z: `refine_peak_batch` for a batch of one.

    Args:
      z0: (d,) the swarm's best point. h0, inv_limit: (R,). tie_lin: (d,). Others as in
        `refine_peak_batch`.

    Returns:
      (d,) the refined point.
    """
    lin = None if tie_lin is None else tie_lin[None]
    out = refine_peak_batch(
        z0[None], h0[None], hull, inv_limit[None], objective_rows, tie_quad, lin, settings
    )
    return out[0]
