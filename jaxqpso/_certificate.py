"""The continuous-time certificate: upper bounds on max |v|, |a| and |jerk| over the whole segment.

`feasible=True` is a promise to a robot controller, so it rests on a proof, never on samples.
For a polynomial q in Bernstein form on [0, 1] (every family is one: acceleration, its integral
the velocity, its derivative the jerk) the bound on max |q| is built as follows:

1. Split [0, 1] into `cells` equal cells and restrict q and q' to each (constant linear maps,
   de Casteljau). If the restricted q' has coefficients of one strict sign, q is monotone on
   the cell (the convex-hull property applied to q'), so max |q| over the cell is the larger
   of |q| at the cell's two ends: an exact value.
2. Otherwise the cell may hold an extremum. For the `refine` such cells with the largest
   bounds, the critical point u* of q inside the cell is located by a safeguarded Newton
   iteration on q' (started where q's control polygon turns), the cell is split there (de
   Casteljau), and each half is tested for monotonicity up to its coefficient at u*: a
   monotone half is bounded by its end value and q(u*), the extremum itself, up to |q'(u*)|
   times the half's width.
3. Any cell or half that is not proved monotone is bounded by the largest absolute Bernstein
   coefficient of q on it (convex hull): always valid, possibly loose.

The bound is the maximum over all cells. Every step is exact arithmetic on the coefficients
up to floating-point rounding, so the bound is rigorous up to rounding; where each extremum
has a cell of its own it equals the true maximum up to rounding, which is what makes the
certificate cost almost nothing in the peak (the planner's previous certificate, hulls on four
pieces, lost up to ~4 %). Measured on 1,000 optimal degree-10 plans against a 40,001-point
dense maximum (float64): velocity and acceleration bounds exceed it by <= 2e-9 at the 99th
percentile (largest 1.3e-4), jerk by 2.3e-5 (largest 3.3e-4); ~35 us per segment for the three
families on this 2-core CPU (32 cells, 8 refined), ~3 s to compile.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import _bernstein as bz
from jaxqpso import _kernels as kn
from jaxqpso._problem import SegmentProblem

CELLS = 32  # equal cells of step 1
REFINE = 8  # cells split at their critical point in step 2
NEWTON = 4  # safeguarded Newton steps that locate a critical point
ROUNDING_GAMMA = 2.0  # rounding allowance in units of eps times the coefficients' size (certify)


class Certificate(NamedTuple):
    """Certified maxima and relative limit violations of planned segments, each (*batch,).

    Attributes:
      peak_velocity, peak_acceleration, peak_jerk: upper bounds on max |v(t)|, |a(t)|,
        |jerk(t)| over [0, T] (physical units), equal to the true maxima up to rounding
        wherever each extremum is isolated in a cell (see the module docstring).
      velocity_violation, acceleration_violation, jerk_violation: relative excess of each
        bound over its limit, bound / limit - 1, clipped at 0.
      max_violation: the largest of the three.
      feasible: every limit holds for every t in [0, T] (max_violation == 0).
    """

    peak_velocity: jax.Array
    peak_acceleration: jax.Array
    peak_jerk: jax.Array
    velocity_violation: jax.Array
    acceleration_violation: jax.Array
    jerk_violation: jax.Array
    max_violation: jax.Array
    feasible: jax.Array


class _Maps(NamedTuple):
    r0: np.ndarray  # (cells * (m + 1), m + 1) restriction of q to the cells
    r1: np.ndarray  # (cells * m, m + 1) restriction of q' to the cells (up to a positive factor)
    ends: np.ndarray  # (cells + 1, m + 1) values at the cell boundaries


@functools.cache
def _maps(m: int, cells: int) -> _Maps:
    r0 = bz.subdivision_matrix(m, cells)
    r1 = bz.subdivision_matrix(m - 1, cells) @ bz.derivative_matrix(m)
    ends = bz.basis_matrix(m, np.linspace(0.0, 1.0, cells + 1))
    return _Maps(r0, r1, ends)


def _one_sign(c: jax.Array, positive: bool) -> jax.Array:
    """Whether Bernstein coefficients c (k, ...) are all >= 0 (or all <= 0) over axis 0."""
    return kn.lead_min(c) >= 0 if positive else kn.lead_max(c) <= 0


def _critical_point(d1: jax.Array, d2: jax.Array) -> jax.Array:
    """An approximate root in [0, 1] of q' (Bernstein coefficients d1 (k + 1, ...), d2 those
    of q''): Newton's method from where the control polygon of q' first changes sign, kept
    inside a bracket that halves whenever a step would leave it. Any u in [0, 1] keeps the
    bound valid; a good one makes it tight."""
    dtype = d1.dtype
    k = d1.shape[0] - 1
    shape = d1.shape[1:]
    # The first sign change of the control polygon, all edges at once (one array operation
    # per step, not one per edge: fewer kernels to compile).
    a, b = d1[:-1], d1[1:]
    cross = jnp.sign(a) != jnp.sign(b)
    frac = a / jnp.where(a == b, 1.0, a - b)
    edge = jnp.arange(k, dtype=dtype).reshape((k,) + (1,) * len(shape))
    first = cross & (jnp.cumsum(cross.astype(jnp.int32), axis=0) == 1)
    at = kn.lead_sum(jnp.where(first, (edge + jnp.clip(frac, 0.0, 1.0)) / k, 0.0))
    start = jnp.where(jnp.any(cross, axis=0), at, jnp.full(shape, 0.5, dtype))

    def newton(_, carry):
        u, best, best_f, lo, hi, f_lo = carry
        f = kn.dot(bz.basis_values(k, u), d1)
        fp = kn.dot(bz.basis_values(k - 1, u), d2)
        better = jnp.abs(f) < best_f
        best = jnp.where(better, u, best)
        best_f = jnp.where(better, jnp.abs(f), best_f)
        same = jnp.sign(f) == jnp.sign(f_lo)
        lo = jnp.where(same, u, lo)
        f_lo = jnp.where(same, f, f_lo)
        hi = jnp.where(same, hi, u)
        step = u - f / jnp.where(fp == 0, 1.0, fp)
        inside = (step >= lo) & (step <= hi) & (fp != 0)
        u = jnp.where(inside, step, 0.5 * (lo + hi))
        return u, best, best_f, lo, hi, f_lo

    carry = (start, start, jnp.full(shape, jnp.inf, dtype), jnp.zeros(shape, dtype),
             jnp.ones(shape, dtype), d1[0])  # fmt: skip
    u, best, best_f, *_ = jax.lax.fori_loop(0, NEWTON, newton, carry)
    f = kn.dot(bz.basis_values(k, u), d1)
    return jnp.where(jnp.abs(f) < best_f, u, best)


def _split(c: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
    """De Casteljau split of Bernstein coefficients c (m + 1, ...) at u (...): left, right."""
    level = c  # each level is one array op (not one per coefficient): fewer kernels to compile
    left, right = [level[0]], [level[-1]]
    while level.shape[0] > 1:
        level = (1.0 - u[None]) * level[:-1] + u[None] * level[1:]
        left.append(level[0])
        right.append(level[-1])
    return jnp.stack(left), jnp.stack(right[::-1])


def _half_bounds(c: jax.Array) -> jax.Array:
    """Bound on max |q| over a piece (coefficients c (m + 1, ...)) that may hold an extremum.

    The piece is split (de Casteljau) at the critical point u that `_critical_point` finds. On
    the left half, if the differences of q's coefficients have one sign except possibly the
    last (at u, where q' is zero up to the error of u), the coefficients are monotone up to
    the one before last, so the half's hull is spanned by b_0, b_{m-1} and b_m = q(u): the end
    value and the extremum, up to |q'(u)| times the half's width. The right half mirrors this.
    A half that fails the test keeps its hull.
    """
    m = c.shape[0] - 1
    d1 = m * (c[1:] - c[:-1])
    d2 = (m - 1) * (d1[1:] - d1[:-1])
    # The split point's derivative is the implicit one of q'(u) = 0, du = -dq'(u) / q''(u),
    # not that of the Newton iterations: differentiating those made jax.grad over 1,000 plans
    # cost 66x planning them on XLA:CPU (jaxlib 0.10, a bench run not kept; 1.51x now,
    # bench/results/core_speed.md). The value of u is unchanged.
    u0 = jax.lax.stop_gradient(_critical_point(d1, d2))
    f = kn.dot(jax.lax.stop_gradient(bz.basis_values(m - 1, u0)), d1)
    fp = kn.dot(jax.lax.stop_gradient(bz.basis_values(m - 2, u0)), d2)
    step = jnp.where(fp == 0, 0.0, -f / jnp.where(fp == 0, 1.0, fp))
    u = u0 + (step - jax.lax.stop_gradient(step))
    left, right = _split(c, u)
    dl, dr = left[1:] - left[:-1], right[1:] - right[:-1]
    l_mono = (kn.lead_min(dl[:-1]) >= 0) | (kn.lead_max(dl[:-1]) <= 0)
    r_mono = (kn.lead_min(dr[1:]) >= 0) | (kn.lead_max(dr[1:]) <= 0)
    l_abs = jnp.where(
        l_mono,
        kn.lead_max(jnp.abs(jnp.stack([left[0], left[-2], left[-1]]))),
        kn.lead_max(jnp.abs(left)),
    )
    r_abs = jnp.where(
        r_mono,
        kn.lead_max(jnp.abs(jnp.stack([right[0], right[1], right[-1]]))),
        kn.lead_max(jnp.abs(right)),
    )
    return jnp.maximum(l_abs, r_abs)


def _coefficient_major(rows: np.ndarray, cells: int) -> np.ndarray:
    """Rows (cells * k, m + 1) of a restriction map reordered to (k * cells, m + 1)."""
    k = rows.shape[0] // cells
    return rows.reshape(cells, k, -1).transpose(1, 0, 2).reshape(cells * k, -1)


def max_abs_bound(c: jax.Array, cells: int = CELLS, refine: int = REFINE) -> jax.Array:
    """Certified upper bound on max over [0, 1] of |q(tau)| = |sum_k c_k B_k(tau)|.

    Steps 1-3 of the module docstring: `cells` equal cells, exact end values on the cells
    where q' has one sign, `_half_bounds` on the `refine` other cells of largest hull bound,
    the hull on the rest.

    Args:
      c: (m + 1, ...) Bernstein coefficients, batch axes trailing.

    Returns:
      (...) the bound.
    """
    m = c.shape[0] - 1
    shape = c.shape[1:]
    if m < 2:  # a line: its maximum modulus is at an end
        return jnp.maximum(jnp.abs(c[0]), jnp.abs(c[-1]))
    maps = _maps(m, cells)
    ends = jnp.abs(kn.cmv(maps.ends, c))  # (cells + 1, ...)
    # Coefficients first (m + 1, cells, ...), straight from the restriction maps (rows ordered
    # coefficient-major): reductions over the coefficients are elementwise across the cells.
    r0 = kn.cmv(_coefficient_major(maps.r0, cells), c).reshape((m + 1, cells) + shape)
    r1 = kn.cmv(_coefficient_major(maps.r1, cells), c).reshape((m, cells) + shape)
    # One sign up to rounding (a derivative coefficient within 4 eps of zero, e.g. the slope of
    # a boundary state at its limit, counts as zero; the rounding allowance in `certify` covers
    # the rest).
    tol = 4 * float(jnp.finfo(c.dtype).eps) * kn.lead_max(jnp.abs(r1))
    monotone = (kn.lead_min(r1) >= -tol) | (kn.lead_max(r1) <= tol)  # (cells, ...)
    hull = kn.lead_max(jnp.abs(r0))
    bound = jnp.where(monotone, jnp.maximum(ends[:-1], ends[1:]), hull)  # (cells, ...)
    if refine <= 0:
        return kn.lead_max(bound)
    pending = jnp.where(monotone, -jnp.inf, bound)
    iota = jnp.arange(cells, dtype=jnp.int32).reshape((cells,) + (1,) * len(shape))
    count = min(refine, cells)

    def pick(j, carry):
        # The cell of largest pending bound (the first such), its coefficients and hull bound.
        pending, taken, chosen, chosen_hull = carry
        _, i = kn.lead_argmax(pending)
        hot = iota == i[None]
        pending = jnp.where(hot, -jnp.inf, pending)
        chosen = chosen.at[:, j].set(jnp.sum(jnp.where(hot[None], r0, 0.0), axis=1))
        chosen_hull = chosen_hull.at[j].set(kn.lead_max(jnp.where(hot, bound, -jnp.inf)))
        return pending, taken | hot, chosen, chosen_hull

    carry = (pending, jnp.zeros(bound.shape, bool), jnp.zeros((m + 1, count) + shape, c.dtype),
             jnp.zeros((count,) + shape, c.dtype))  # fmt: skip
    _, taken, chosen, chosen_hull = jax.lax.fori_loop(0, count, pick, carry)
    refined = _half_bounds(chosen)  # (refine, ...)
    rest = kn.lead_max(jnp.where(taken & ~monotone, -jnp.inf, bound))
    return jnp.maximum(rest, kn.lead_max(jnp.minimum(refined, chosen_hull)))


def family_coefficients(problems: SegmentProblem, coeffs: jax.Array):
    """Velocity, acceleration and jerk coefficients in normalised time, batch-minor.

    Args:
      problems: flat (B,) problems (p0, v0, duration used).
      coeffs: (B, n + 1) acceleration coefficients (physical units, public convention).

    Returns:
      (vel (n + 2, B), acc (n + 1, B), jerk (n, B)) in physical units of v, a and jerk.
    """
    n = coeffs.shape[-1] - 1
    c = coeffs.T
    t = problems.duration
    vel = problems.v0[None] + t[None] * kn.cmv(bz.integral_matrix(n), c)
    jerk = kn.cmv(bz.derivative_matrix(n), c) / t[None]
    return vel, c, jerk


@kn.batch_minor
def certify(problems: SegmentProblem, coeffs: jax.Array, cells: int = CELLS, refine: int = REFINE
) -> Certificate:
    """Certified maxima and limit violations of (B,) planned segments (module docstring).

    Args:
      problems: SegmentProblem of flat (B,) arrays.
      coeffs: (B, n + 1) acceleration coefficients.

    Returns:
      `Certificate` with (B,) fields.
    """
    vel, acc, jerk = family_coefficients(problems, coeffs)
    # The three families at one degree (elevation: the same polynomials, hulls no looser),
    # side by side on the batch axis, so one programme bounds all three.
    m = vel.shape[0] - 1
    acc = kn.cmv(bz.elevation_matrix(m - 1), acc)
    jerk = kn.cmv(bz.elevation_matrix(m - 1) @ bz.elevation_matrix(m - 2), jerk)
    batch = coeffs.shape[0]
    peaks = max_abs_bound(jnp.concatenate([vel, acc, jerk], axis=-1), cells, refine)
    peak_v, peak_a, peak_j = peaks[:batch], peaks[batch : 2 * batch], peaks[2 * batch :]
    # Rounding. Every map above (elevation, restriction, de Casteljau) forms convex
    # combinations of a family's coefficients, whose size is not the polynomial's values: where
    # they cancel (plans whose coefficients are hundreds of times their peak) rounding moves the
    # bound by a fraction of eps times that size. ROUNDING_GAMMA eps times each family's largest
    # coefficient is added (the largest error seen in 10^5 float32 plans was 0.02 eps of it),
    # ~1e-7 relative for well-scaled float32 plans.
    eps = float(jnp.finfo(coeffs.dtype).eps)
    n = coeffs.shape[-1] - 1
    gamma = ROUNDING_GAMMA * eps
    del n
    size = kn.lead_max(jnp.abs(jnp.concatenate([vel, acc, jerk], axis=-1)))  # (3B,)
    # Where the bound is the boundary value itself (a boundary state at its limit), the maximum
    # is that given value, known exactly: no allowance.
    at_v = peak_v <= jnp.maximum(jnp.abs(problems.v0), jnp.abs(problems.v1)) * (1 + 4 * eps)
    at_a = peak_a <= jnp.maximum(jnp.abs(problems.a0), jnp.abs(problems.a1)) * (1 + 4 * eps)
    peak_v = jnp.where(at_v, peak_v, peak_v + gamma * size[:batch])
    peak_a = jnp.where(at_a, peak_a, peak_a + gamma * size[batch : 2 * batch])
    peak_j = peak_j + gamma * size[2 * batch :]
    zero = jnp.zeros_like(peak_a)
    viol_v = jnp.maximum(peak_v / problems.vmax - 1.0, zero)
    viol_a = jnp.maximum(peak_a / problems.amax - 1.0, zero)
    viol_j = jnp.maximum(peak_j / problems.jmax - 1.0, zero)
    worst = jnp.maximum(jnp.maximum(viol_v, viol_a), viol_j)
    worst = jnp.where(jnp.isnan(worst), jnp.inf, worst)
    return Certificate(peak_v, peak_a, peak_j, viol_v, viol_a, viol_j, worst, worst <= 0)


@jax.jit
def certify_any(problems: SegmentProblem, coeffs: jax.Array) -> Certificate:
    """`certify` for any batch shape: problems broadcast to coeffs' (*batch,), fields (*batch,).

    Compiled (`jax.jit`, one programme per shape and dtype): called on concrete arrays, the
    certificate would otherwise run operation by operation, compiling each of its ~40
    operations for every new shape."""
    batch = coeffs.shape[:-1]
    flat = SegmentProblem(
        *(jnp.broadcast_to(jnp.asarray(f, coeffs.dtype), batch).reshape(-1) for f in problems)
    )
    cert = certify(flat, coeffs.reshape((-1, coeffs.shape[-1])))
    return Certificate(*(f.reshape(batch) for f in cert))
