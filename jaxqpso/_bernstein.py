"""The Bernstein segment model in closed form (paper, Section 3, Eq. 36-44).

Why one long file: the whole model algebra (closed forms, extrema, parametrisations) shares
the convention below; split, each part would restate it.

Convention (public and fixed): in normalised time tau = t / T, the acceleration is

    a(t) = sum_k coeffs[k] * C(n, k) * (1 - tau)**(n - k) * tau**k,      k = 0..n      (Eq. 44)

Velocity and position are its integrals (Eq. 42-43) and jerk its derivative; all three are
Bernstein polynomials again, with coefficients in closed form:

    velocity (degree n + 1):  V_0 = v0,  V_k = v0 + T / (n + 1) * sum_{j<k} coeffs[j]
    position (degree n + 2):  P_0 = p0,  P_k = p0 + T / (n + 2) * sum_{j<k} V_j
    jerk     (degree n - 1):  J_k = n / T * (coeffs[k + 1] - coeffs[k])

The four boundary conditions a(0) = a0, a(T) = a1, v(T) = v1 and p(T) = p1 (Eq. 37-39; the start
values v(0) = v0 and p(0) = p0 hold by construction) are linear in the coefficients:

    coeffs[0] = a0,   coeffs[n] = a1,
    sum_k coeffs[k] = (n + 1) (v1 - v0) / T,
    sum_k (n + 1 - k) coeffs[k] = (n + 1) (n + 2) (p1 - p0 - v0 T) / T**2.

Everything in this module that depends only on the degree (and the number of subdivisions) is a
constant NumPy matrix built once at trace time; everything that depends on the problem is a JAX
array argument.
"""

from __future__ import annotations

import functools
from math import comb

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import _kernels as kn
from jaxqpso._problem import SegmentProblem, float_dtype

# ---------------------------------------------------------------------------------------------
# Constant matrices (NumPy, float64, cached per degree)
# ---------------------------------------------------------------------------------------------


@functools.cache
def integral_matrix(n: int) -> np.ndarray:
    """(n + 2, n + 1) map from degree-n coefficients to the degree-(n+1) antiderivative's.

    The antiderivative that is 0 at tau = 0 of sum_k c_k b_k^n has coefficients
    sum_{j<k} c_j / (n + 1), k = 0..n+1 (Eq. 42-43 in Bernstein form).
    """
    return np.tril(np.ones((n + 2, n + 1)), -1) / (n + 1)


@functools.cache
def derivative_matrix(n: int) -> np.ndarray:
    """(n, n + 1) map from degree-n coefficients to those of the derivative (degree n - 1)."""
    d = np.zeros((n, n + 1))
    idx = np.arange(n)
    d[idx, idx] = -n
    d[idx, idx + 1] = n
    return d


@functools.cache
def boundary_matrix(n: int, jerk_ends: bool = False) -> np.ndarray:
    """(4, n + 1) rows of the boundary conditions on a(0), a(T), v(T) and p(T).

    With `jerk_ends`, two more rows (6, n + 1) fix the coefficients b_1 and b_(n-1), which with
    b_0 and b_n set the boundary jerks: jerk(0) = n (b_1 - b_0) / T and
    jerk(T) = n (b_n - b_(n-1)) / T.
    """
    k = np.arange(n + 1)
    rows = np.zeros((6 if jerk_ends else 4, n + 1))
    rows[0, 0] = 1.0
    rows[1, n] = 1.0
    rows[2] = 1.0
    rows[3] = n + 1 - k
    if jerk_ends:
        rows[4, 1] = 1.0
        rows[5, n - 1] = 1.0
    return rows


@functools.cache
def affine_parametrisation(n: int, jerk_ends: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-norm particular-solution map and orthonormal null-space basis of the boundary rows.

    Returns:
      pinv: (n + 1, 4) so that coeffs_p = pinv @ rhs meets the boundary conditions with minimum
        norm.
      null: (n + 1, n - 3) orthonormal basis of the coefficients that leave all four boundary
        values unchanged. Every trajectory meeting the boundary conditions is
        coeffs_p + null @ z, so a search over z meets them by construction.
    """
    if n < 3:
        raise ValueError(f"degree must be >= 3 (four boundary conditions), got {n}")
    if jerk_ends and n < 6:
        raise ValueError(f"degree must be >= 6 with boundary jerks (six conditions), got {n}")
    a = boundary_matrix(n, jerk_ends)
    _, s, vt = np.linalg.svd(a)
    null = vt[a.shape[0] :].T.copy()
    pinv = np.linalg.pinv(a)
    return pinv, null


@functools.cache
def subdivision_matrix(n: int, pieces: int) -> np.ndarray:
    """(pieces * (n + 1), n + 1) Bernstein coefficients on `pieces` equal sub-intervals.

    Row block i holds the coefficients of the same polynomial restricted to
    [i / pieces, (i + 1) / pieces] and re-parametrised to [0, 1] (de Casteljau subdivision via
    the blossom). By the convex-hull property the polynomial lies between the smallest and the
    largest coefficient of each block, so limits imposed on these rows hold in continuous time;
    the bound tightens as O(1 / pieces**2).
    """
    eye = np.eye(n + 1)
    blocks = []
    for i in range(pieces):
        lo, hi = i / pieces, (i + 1) / pieces
        block = np.empty((n + 1, n + 1))
        for k in range(n + 1):
            # Blossom b(lo, ..., lo, hi, ..., hi) with k arguments equal to hi.
            c = eye
            for u in (lo,) * (n - k) + (hi,) * k:
                c = (1.0 - u) * c[:-1] + u * c[1:]
            block[k] = c[0]
        blocks.append(block)
    return np.concatenate(blocks, axis=0)


@functools.cache
def gram_matrix(n: int) -> np.ndarray:
    """(n + 1, n + 1) integrals over [0, 1] of products of degree-n Bernstein basis polynomials."""
    k = np.arange(n + 1)
    num = np.array([[comb(n, i) * comb(n, j) for j in k] for i in k], dtype=float)
    den = np.array([[comb(2 * n, i + j) for j in k] for i in k], dtype=float)
    return num / den / (2 * n + 1)


@functools.cache
def elevation_matrix(n: int) -> np.ndarray:
    """(n + 2, n + 1) degree elevation: the same polynomial's coefficients in degree n + 1."""
    e = np.zeros((n + 2, n + 1))
    for i in range(n + 2):
        if i > 0:
            e[i, i - 1] = i / (n + 1)
        if i < n + 1:
            e[i, i] = 1.0 - i / (n + 1)
    return e


@functools.cache
def family_maps(n: int) -> np.ndarray:
    """(3, n + 2, n + 1) acceleration coefficients -> acceleration, velocity, jerk, in degree n + 1.

    In normalised time the velocity's coefficients are `integral_matrix(n) @ coeffs` (plus the
    start velocity in every coefficient) and the jerk's `derivative_matrix(n) @ coeffs`; all
    three are elevated to the common degree n + 1, so that one basis serves every family.
    """
    acc = elevation_matrix(n)
    vel = integral_matrix(n)
    jerk = elevation_matrix(n) @ elevation_matrix(n - 1) @ derivative_matrix(n)
    return np.stack([acc, vel, jerk])


@functools.cache
def derivative_power(n: int, order: int) -> np.ndarray:
    """(n + 1 - order, n + 1) map from degree-n coefficients to those of the order-th derivative."""
    out = np.eye(n + 1)
    for o in range(order):
        out = derivative_matrix(n - o) @ out
    return out


def basis_matrix(n: int, tau: np.ndarray) -> np.ndarray:
    """(len(tau), n + 1) degree-n Bernstein basis at the points tau, in float64 NumPy."""
    tau = np.asarray(tau, np.float64)[:, None]
    k = np.arange(n + 1)
    return _binomials(n) * tau**k * (1.0 - tau) ** (n - k)


def basis_values(n: int, tau: jax.Array) -> jax.Array:
    """Degree-n Bernstein basis at tau as a leading axis: (n + 1, *tau.shape).

    Powers are built by repeated multiplication (no `pow`), which is exact at 0 and 1 and
    cheap on every backend.
    """
    if not isinstance(tau, jax.core.Tracer):
        # Known points (a grid): the same products in NumPy, so XLA does not fold them.
        x = np.asarray(tau)
        one = np.ones_like(x)
        up, down = [one], [one]
        for _ in range(n):
            up.append(up[-1] * x)
            down.append(down[-1] * (one - x))
        binom = _binomials(n).astype(x.dtype)
        return jnp.asarray(np.stack([binom[k] * up[k] * down[n - k] for k in range(n + 1)]))
    binom = jnp.asarray(_binomials(n), tau.dtype).reshape((n + 1,) + (1,) * tau.ndim)
    # (n + 1, 2, ...): both in one kernel
    both = _powers(n, jnp.stack([tau, 1.0 - tau]), kn.cpu_forms_active())
    return binom * both[:, 0] * both[::-1, 1]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 2))
def _powers(n: int, x: jax.Array, chain: bool) -> jax.Array:
    """(n + 1, *x.shape) powers x**0 .. x**n: power k is the product over j < n of x where
    j < k and 1 elsewhere, one masked product reduction for all of them.

    Multiplying by 1 is exact, so each power has the bits of the Python chain x * x * ...
    (tests/test_bernstein.py), traced as n chained multiplications; here all powers are one
    reduction over the masked factors. A product window (`lax.reduce_window`) computes the
    same products in one kernel too, but XLA:CPU runs it as scalar loops: the exact solver,
    which evaluates bases in every polish step, ran ~1.5x slower with it (float32, 4,096
    segments, 2-core CPU, check runs).

    With `chain` (inside `_kernels.cpu_forms`: programmes traced for the CPU) the powers
    are that chain of products, the XLA:CPU form: the legacy emitters run the masked reduction
    slowly at a few segments (19 candidates of 8 segments, degree 11, 40 trips of a loop, a
    check run: 376 against 210 us with the chain), and with YNNPACK's fusions off
    (`_segment._cpu_options`) the fusion emitters ran the exact solver 13 % faster with the
    chain (4,096 segments, float32, interleaved calls of the two programmes in one process:
    9,838 against 8,668 segments/s, a check run)."""
    if chain:
        powers = [jnp.ones_like(x), x]
        for _ in range(2, n + 1):
            powers.append(powers[-1] * x)
        return jnp.stack(powers[: n + 1])
    lift = (1,) * x.ndim
    below = (np.arange(n)[None, :] < np.arange(n + 1)[:, None]).reshape((n + 1, n) + lift)
    return jnp.prod(jnp.where(below, x[None, None], jnp.ones((), x.dtype)), axis=1)


@_powers.defjvp
def _powers_jvp(n, chain, primals, tangents):
    """d(x**k) = k x**(k - 1) dx: the power rule, where the general derivative of `jnp.prod`
    would trace cumulative products of the masked factors into every gradient programme."""
    (x,), (dx,) = primals, tangents
    p = _powers(n, x, chain)
    k = jnp.arange(n + 1, dtype=x.dtype).reshape((n + 1,) + (1,) * x.ndim)
    below = jnp.concatenate([jnp.zeros((1,) + x.shape, x.dtype), p[:-1]])
    return p, k * below * dx[None]


@functools.cache
def _binomials(n: int) -> np.ndarray:
    return np.array([comb(n, k) for k in range(n + 1)], dtype=float)


@functools.cache
def _grid_basis(n: int, num: int) -> np.ndarray:
    """(num, n + 1) degree-n Bernstein basis on a uniform grid of [0, 1], in float64."""
    tau = np.linspace(0.0, 1.0, num)[:, None]
    k = np.arange(n + 1)
    return _binomials(n) * tau**k * (1.0 - tau) ** (n - k)


# ---------------------------------------------------------------------------------------------
# Coefficients of velocity, position and jerk (JAX)
# ---------------------------------------------------------------------------------------------


def _const(m: np.ndarray, dtype) -> jax.Array:
    return jnp.asarray(m, dtype=dtype)


def _matvec(m: np.ndarray, x: jax.Array) -> jax.Array:
    """Apply a constant matrix to the last axis of x, written as a broadcast product and sum.

    The explicit reduction keeps the arithmetic (and so the bits) independent of the batch size,
    which a batched dot product does not promise.
    """
    # Also: XLA:CPU (jaxlib 0.10) miscompiles a broadcast-multiply-sum whose result feeds a max
    # reduction at some batch sizes (255..300 rows seen), so the sum is unrolled into adds.
    m = _const(m, x.dtype)
    lift = (1,) * (x.ndim - 1)
    if m.shape[1] == 0:
        return jnp.zeros(x.shape[:-1] + m.shape[:1], x.dtype)
    out = m[:, 0].reshape(lift + m.shape[:1]) * x[..., 0:1]
    for k in range(1, m.shape[1]):
        out = out + m[:, k].reshape(lift + m.shape[:1]) * x[..., k : k + 1]
    return out


def quadratic_form(g: np.ndarray, b: jax.Array) -> jax.Array:
    """b' g b over the last axis, for a constant symmetric (k, k) matrix g: b . (g b), with
    g b a sum over columns (`_matvec`) and the dot an explicit sum of products."""
    gb = _matvec(g, b)
    out = b[..., 0] * gb[..., 0]
    for k in range(1, b.shape[-1]):
        out = out + b[..., k] * gb[..., k]
    return out


def velocity_coeffs(problems: SegmentProblem, coeffs: jax.Array) -> jax.Array:
    """Velocity Bernstein coefficients (degree n + 1), Eq. 42.

    Args:
      problems: SegmentProblem with batch shape (*batch,) (only v0 and duration are used).
      coeffs: (*batch, n + 1) acceleration coefficients.

    Returns:
      (*batch, n + 2) coefficients of v(t) in tau = t / T.
    """
    n = coeffs.shape[-1] - 1
    t = jnp.asarray(problems.duration, coeffs.dtype)[..., None]
    v0 = jnp.asarray(problems.v0, coeffs.dtype)[..., None]
    return v0 + t * _matvec(integral_matrix(n), coeffs)


def position_coeffs(problems: SegmentProblem, coeffs: jax.Array) -> jax.Array:
    """Position Bernstein coefficients (degree n + 2), Eq. 43.

    Args:
      problems: SegmentProblem with batch shape (*batch,).
      coeffs: (*batch, n + 1) acceleration coefficients.

    Returns:
      (*batch, n + 3) coefficients of p(t) in tau = t / T.
    """
    n = coeffs.shape[-1] - 1
    t = jnp.asarray(problems.duration, coeffs.dtype)[..., None]
    p0 = jnp.asarray(problems.p0, coeffs.dtype)[..., None]
    return p0 + t * _matvec(integral_matrix(n + 1), velocity_coeffs(problems, coeffs))


def jerk_coeffs(problems: SegmentProblem, coeffs: jax.Array) -> jax.Array:
    """Jerk Bernstein coefficients (degree n - 1): the derivative of Eq. 44 divided by T.

    Args:
      problems: SegmentProblem with batch shape (*batch,).
      coeffs: (*batch, n + 1) acceleration coefficients.

    Returns:
      (*batch, n) coefficients of jerk(t) in tau = t / T.
    """
    n = coeffs.shape[-1] - 1
    t = jnp.asarray(problems.duration, coeffs.dtype)[..., None]
    return _matvec(derivative_matrix(n), coeffs) / t


def bernstein_basis(n: int, tau: jax.Array) -> jax.Array:
    """Degree-n Bernstein basis at tau: (*tau.shape, n + 1)."""
    lift = (1,) * tau.ndim + (n + 1,)
    k = np.arange(n + 1).reshape(lift)
    tau = tau[..., None]
    return _const(_binomials(n).reshape(lift), tau.dtype) * tau**k * (1 - tau) ** (n - k)


def bernstein_eval(c: jax.Array, tau: jax.Array) -> jax.Array:
    """Evaluate Bernstein polynomials with coefficients c (*batch, m + 1) at tau (*batch, num)."""
    basis = bernstein_basis(c.shape[-1] - 1, tau)
    # Unrolled over k for the same reason as `_matvec`.
    out = basis[..., 0] * c[..., 0:1]
    for k in range(1, c.shape[-1]):
        out = out + basis[..., k] * c[..., k : k + 1]
    return out


@jax.jit
def evaluate(problems: SegmentProblem, coeffs: jax.Array, t: jax.Array):
    """Position, velocity, acceleration and jerk of planned segments at times t (Eq. 42-44).

    Compiled (`jax.jit`): one programme per shape and dtype, not one per operation.

    Args:
      problems: SegmentProblem with batch shape (*batch,).
      coeffs: (*batch, n + 1) acceleration coefficients in the public convention.
      t: times in seconds from each segment's start, (*batch, num_times) or (num_times,)
        (broadcast against the batch). Meant for 0 <= t <= duration; outside, the polynomials
        are extrapolated.

    Returns:
      (position, velocity, acceleration, jerk), each (*batch, num_times).

    >>> import jax.numpy as jnp
    >>> from jaxqpso import SegmentProblem
    >>> prob = SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 10.0, 10.0, 100.0)
    >>> p, v, a, j = evaluate(prob, quintic_coeffs(prob), jnp.array([0.0, 0.5, 1.0]))
    >>> [round(float(x), 6) for x in p]
    [0.0, 0.5, 1.0]
    """
    coeffs = jnp.asarray(coeffs)
    dtype = coeffs.dtype
    batch = coeffs.shape[:-1]
    t = jnp.asarray(t, dtype)
    t = jnp.broadcast_to(t, batch + t.shape[-1:])
    duration = jnp.broadcast_to(jnp.asarray(problems.duration, dtype), batch)
    tau = t / duration[..., None]
    problems = SegmentProblem(*(jnp.broadcast_to(jnp.asarray(f, dtype), batch) for f in problems))
    return (
        bernstein_eval(position_coeffs(problems, coeffs), tau),
        bernstein_eval(velocity_coeffs(problems, coeffs), tau),
        bernstein_eval(coeffs, tau),
        bernstein_eval(jerk_coeffs(problems, coeffs), tau),
    )


def boundary_rhs(problems: SegmentProblem, n: int, dtype) -> jax.Array:
    """(*batch, 4) right-hand sides of the boundary conditions (module docstring)."""
    f = [jnp.asarray(x, dtype) for x in problems]
    p0, v0, a0, p1, v1, a1, t = f[:7]
    return jnp.stack(
        [
            a0,
            a1,
            (n + 1) * (v1 - v0) / t,
            (n + 1) * (n + 2) * (p1 - p0 - v0 * t) / t**2,
        ],
        axis=-1,
    )


def particular_coeffs(problems: SegmentProblem, degree: int, dtype=None) -> jax.Array:
    """The minimum-norm coefficients that meet the four boundary conditions: (*batch, n + 1).

    For degree 3 the solution is unique: the classic quintic position polynomial.
    """
    if dtype is None:
        dtype = float_dtype(problems)
    pinv, _ = affine_parametrisation(degree)
    return _matvec(pinv, boundary_rhs(problems, degree, dtype))


def quintic_coeffs(problems: SegmentProblem, dtype=None) -> jax.Array:
    """Degree-3 acceleration (quintic position), the unique polynomial meeting the boundary states.

    Args:
      problems: SegmentProblem with batch shape (*batch,).

    Returns:
      (*batch, 4) acceleration coefficients.
    """
    return particular_coeffs(problems, 3, dtype)


@functools.partial(jax.jit, static_argnames=("num_grid", "newton_steps", "candidates"))
def max_abs(
    c: jax.Array, num_grid: int = 129, newton_steps: int = 4, candidates: int = 3
) -> jax.Array:
    """Continuous-time max over tau in [0, 1] of |sum_k c_k b_k^m(tau)|: (*batch,).

    Compiled (`jax.jit`, the counts static): one programme per shape, not one per operation.

    A uniform grid of `num_grid` points brackets the extrema; the `candidates` largest local
    maxima of |values| on the grid are each located to rounding error by Newton's method on the
    derivative, kept inside their bracketing grid cells, and the largest result is returned.
    Polishing several candidates matters when two peaks are nearly equal: the grid can rank them
    the wrong way round. The endpoints are grid points, so extrema at the boundary are exact.
    """
    m = c.shape[-1] - 1
    dtype = c.dtype
    grid = jnp.linspace(0.0, 1.0, num_grid, dtype=dtype)
    values = jnp.abs(_matvec(_grid_basis(m, num_grid), c))
    best = jnp.max(values, axis=-1)
    if m < 2:
        return best
    pad = jnp.full(values.shape[:-1] + (1,), -jnp.inf, dtype)
    padded = jnp.concatenate([pad, values, pad], axis=-1)
    local = (values >= padded[..., :-2]) & (values >= padded[..., 2:])
    _, idx = jax.lax.top_k(jnp.where(local, values, -jnp.inf), min(candidates, num_grid))
    h = 1.0 / (num_grid - 1)
    tau0 = jnp.take(grid, idx)  # (*batch, candidates)
    lo = jnp.maximum(tau0 - h, 0.0)
    hi = jnp.minimum(tau0 + h, 1.0)
    d1 = _matvec(derivative_matrix(m), c)
    d2 = _matvec(derivative_matrix(m - 1), d1)

    def newton(tau, _):
        g = bernstein_eval(d1, tau)
        gg = bernstein_eval(d2, tau)
        safe = jnp.where(gg == 0, jnp.ones_like(gg), gg)
        step = jnp.where(gg == 0, jnp.zeros_like(g), g / safe)
        return jnp.clip(tau - step, lo, hi), None

    tau, _ = jax.lax.scan(newton, tau0, None, length=newton_steps)
    polished = jnp.max(jnp.abs(bernstein_eval(c, tau)), axis=-1)
    return jnp.maximum(best, polished)
