"""Small batched kernels over a leading axis, for arrays laid out batch-minor (..., B).

The exact solver (`_exchange`) and the certificate work on many small vectors and matrices per
segment, stored with the segment axis last so that every elementwise operation vectorises
across segments. What remains are reductions over a short leading axis (a sum over ~10
coefficients, the argmin over ~100 candidate rows) and products of per-segment matrices; this
module names them once.

Every kernel is plain `jnp` (`jnp.sum`, `jnp.argmin`, `jnp.dot`). Programmes traced for
the CPU backend (the planner's tiles, `_segment._plan_tile` under `backend_forms`, whether in
its own tile programmes or in a caller's `jax.jit`) trace two kernels in other forms
(`cpu_forms`), each beside its plain twin, which other backends' programmes trace;
tests/test_bernstein.py and tests/test_core.py check that the twins agree bit for bit:

* `lead_argmin` (and `lead_argmax`) as two plain reductions, the minimum and then the first
  index that attains it, where XLA:CPU (jaxlib 0.10) runs `jnp.argmin`'s variadic reduction of
  (value, index) pairs as a scalar loop: 10 against 2.0 us for 32 rows of 64 segments, 111
  against 20 us for 98 rows of 512 (check runs, float32, 200 trips of a loop, a cheap
  producer fused in). In the exact solver's profile (`jax.profiler`, 4,096 segments) those
  reductions took about a quarter of the kernel time;
* `_bernstein.basis_values`' powers as chains of products (`_bernstein._powers`).

The per-segment products of a matrix and a vector (`mv`, `mtv`) are an elementwise product and
a sum over the short axis on every backend. As `jnp.einsum` with the segment axes last they
were dot_generals with minor batch dimensions, which XLA:CPU runs as transposes and a batched
product of tiny matrices: about 4 us against 0.5 us for 10 x 10 matrices of 64 segments
(float32, 200 trips of a loop), and the dot_generals and their transposes led the grid
stage's profile (`jax.profiler`, a tile of 512; check runs, README). With these products and
the stacked constant products (`cmv_many`, `cmv_each`) the exact mode planned 1.21x as many
segments/s as with the earlier forms, the default pipeline 1.19x, the plans the same bits
(`python bench/products_ab.py`, and bench/bitwise.py against the trees before).

An earlier version traced CPU forms of the sums too (pairwise trees of slices, products
unrolled over their inner dimension); with XLA:CPU's fusion emitters the plain sums compile
faster and run the exact tile faster (one profiling run, 512 segments, float32, 2-core CPU:
125 ms against 168 ms, compile 7.3 s against 10.8 s), so those were removed.
"""

from __future__ import annotations

import contextlib
import contextvars

import jax
import jax.numpy as jnp
import numpy as np

# Whether kernels trace their XLA:CPU forms (`cpu_forms`), read at trace time.
_CPU_FORMS = contextvars.ContextVar("jaxqpso_cpu_forms", default=False)


@contextlib.contextmanager
def cpu_forms():
    """Trace the XLA:CPU forms of the kernels that have one (module docstring) in this block:
    the same values bit for bit as their plain twins, faster on XLA:CPU."""
    token = _CPU_FORMS.set(True)
    try:
        yield
    finally:
        _CPU_FORMS.reset(token)


@contextlib.contextmanager
def backend_forms():
    """The kernels' forms for the backend being traced for (the default backend): `cpu_forms`
    on the CPU, the plain twins elsewhere. Used as a decorator, it decides at each call (each
    trace), so a programme traced for the CPU traces the CPU forms wherever it is compiled
    (`_segment._plan_tile`)."""
    if jax.default_backend() == "cpu":
        with cpu_forms():
            yield
    else:
        yield


def cpu_forms_active() -> bool:
    """Whether the code being traced is inside `cpu_forms`."""
    return _CPU_FORMS.get()


def batch_minor(fn):
    """Trace `fn` with NumPy rank promotion allowed.

    Batch-minor code broadcasts per-segment scalars (B,) against vectors (k, B) and matrices
    (k, k, B) by design; a caller that sets `jax_numpy_rank_promotion="raise"` (as the test
    suite does) keeps that setting everywhere else.
    """
    import functools

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.numpy_rank_promotion("allow"):
            return fn(*args, **kwargs)

    return wrapped


def lead_sum(x: jax.Array) -> jax.Array:
    """Sum over axis 0."""
    return jnp.sum(x, axis=0)


def lead_max(x: jax.Array) -> jax.Array:
    """Maximum over axis 0."""
    return jnp.max(x, axis=0)


def lead_min(x: jax.Array) -> jax.Array:
    """Minimum over axis 0."""
    return jnp.min(x, axis=0)


def lead_argmin(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(minimum, first index of the minimum) over axis 0; index int32. A NaN counts as the
    minimum (the value is then NaN and the index the first NaN's), as in `jnp.argmin`."""
    if _CPU_FORMS.get():
        return lead_argmin_two_pass(x)
    return jnp.min(x, axis=0), jnp.argmin(x, axis=0).astype(jnp.int32)


def lead_argmin_two_pass(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`lead_argmin`'s XLA:CPU form (module docstring): the minimum, then the smallest index
    whose entry equals it, or is NaN (where one is, the minimum is NaN and equals nothing), by
    two plain reductions. The same value and index as `jnp.min` and `jnp.argmin`, ties, signed
    zeros, infinities and NaN included (tests/test_core.py).

    Both reductions read one stored x (`optimization_barrier`): fused into each of them, the
    expression that makes x was computed twice, and the two copies can round differently
    (XLA:CPU's fusion emitters, a grid stage's pricing at 8 segments, float64), so that no
    entry equalled the minimum and the index came back out of range."""
    x = jax.lax.optimization_barrier(x)
    low = jnp.min(x, axis=0)
    rows = jax.lax.broadcasted_iota(jnp.int32, x.shape, 0)
    hit = (x == low[None]) | jnp.isnan(x)
    return low, jnp.min(jnp.where(hit, rows, x.shape[0]), axis=0)


def mv(a: jax.Array, x: jax.Array) -> jax.Array:
    """Per-segment matrix times vector: (i, j, ...) @ (j, ...) -> (i, ...), as a product and a
    sum over j (module docstring: not `jnp.einsum`)."""
    return jnp.sum(a * x[None], axis=1)


def mtv(a: jax.Array, x: jax.Array) -> jax.Array:
    """Per-segment transposed matrix times vector: (i, j, ...)' @ (i, ...) -> (j, ...), as a
    product and a sum over i (module docstring: not `jnp.einsum`)."""
    return jnp.sum(a * x[:, None], axis=0)


def dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """Per-segment inner product over axis 0: (j, ...) . (j, ...) -> (...)."""
    return lead_sum(x * y)


def cmv(m, x: jax.Array) -> jax.Array:
    """Constant matrix (i, j) times (j, ...) -> (i, ...), as a dense product at full precision."""
    m = jnp.asarray(m, x.dtype)
    flat = x.reshape(x.shape[0], -1)
    out = jnp.dot(m, flat, precision=jax.lax.Precision.HIGHEST)
    return out.reshape((m.shape[0],) + x.shape[1:])


def cmv_many(ms: list, x: jax.Array) -> list[jax.Array]:
    """[cmv(m, x) for m in ms] as one product of the matrices stacked by rows: one XLA:CPU dot,
    whose call costs more than the work of these small products (the module docstring's
    `bench/products_ab.py`). The same bits as one product each in the CPU tile programmes
    (their options, the solver's shapes: tests/test_core.py); elsewhere the same to
    rounding."""
    sizes = [m.shape[0] for m in ms]
    out = cmv(np.concatenate([np.asarray(m) for m in ms], axis=0), x)
    return list(jnp.split(out, np.cumsum(sizes)[:-1], axis=0))


def cmv_each(m, xs: list) -> list[jax.Array]:
    """[cmv(m, x) for x in xs] as one product of m with the xs side by side (one dot; the same
    bits as `cmv_many`'s, where its docstring says)."""
    out = cmv(m, jnp.stack(xs, axis=1))  # (i, len(xs), ...)
    return [out[:, i] for i in range(len(xs))]


def solve_small(a: jax.Array, b: jax.Array) -> jax.Array:
    """Solve per-segment systems a (n, n, ...) x = b (n, ...): LU elimination with partial
    pivoting, then back substitution, one column (one unknown) per trip of a `fori_loop`.

    Every step is elementwise over the trailing (segment) axes and reduces over the short
    leading axis only, so it vectorises across segments on any backend and is compiled once
    whatever n. Rows are not swapped: trip k takes as pivot the unused row of largest |entry| in
    column k, stores it as row k of the upper factor and eliminates column k from the other
    unused rows: two passes over the system per trip (pick the pivot row, eliminate), where
    swapping the pivot row into place cost two more.
    It replaced a batched LAPACK LU (`jnp.linalg.solve`), whose XLA:CPU custom call waits on the
    intra-op thread pool and so could deadlock two tile programmes run side by side
    (`_segment._plan_flat`). A zero pivot (an exactly singular system) gives non-finite
    entries; a nearly singular one, as with LAPACK, huge ones, which the caller's checks of the
    result reject (`_exchange.newton_finish`).
    """
    n = a.shape[0]
    rows = jnp.arange(n).reshape((n,) + (1,) * (a.ndim - 2))
    aug = jnp.concatenate([a, b[:, None]], axis=1)  # (n, n + 1, ...)

    def eliminate(k, carry):
        aug, used, upper = carry
        col = jax.lax.dynamic_index_in_dim(aug, k, axis=1, keepdims=False)  # (n, ...)
        # Partial pivoting: the largest |entry| of column k among the rows not used yet.
        _, p = lead_argmax(jnp.where(used, -1.0, jnp.abs(col)))  # (...)
        at_p = rows == p[None]
        row_p = jnp.sum(jnp.where(at_p[:, None], aug, 0.0), axis=0)  # (n + 1, ...)
        pivot = jax.lax.dynamic_index_in_dim(row_p, k, axis=0, keepdims=False)
        used = used | at_p
        factor = jnp.where(used, 0.0, col / pivot[None])
        upper = jax.lax.dynamic_update_index_in_dim(upper, row_p, k, axis=0)
        return aug - factor[:, None] * row_p[None], used, upper

    def substitute(i, x):
        k = n - 1 - i
        row = jax.lax.dynamic_index_in_dim(upper, k, axis=0, keepdims=False)  # (n + 1, ...)
        # x is still 0 at k and before it, so the sum runs over the solved unknowns only.
        done = jnp.sum(row[:n] * x, axis=0)
        pivot = jax.lax.dynamic_index_in_dim(row, k, axis=0, keepdims=False)
        return jnp.where(rows == k, ((row[n] - done) / pivot)[None], x)

    used = jnp.zeros(b.shape, bool)
    _, _, upper = jax.lax.fori_loop(0, n, eliminate, (aug, used, jnp.zeros_like(aug)))
    return jax.lax.fori_loop(0, n, substitute, jnp.zeros_like(b))


def solve_small_linear(a: jax.Array, b: jax.Array) -> jax.Array:
    """`solve_small` whose derivatives are solves (`jax.lax.custom_linear_solve`): the same
    values, and the JVP solves once more with `a` and its transpose (reverse mode) once with
    `a'`, where differentiating `solve_small` itself runs through its elimination loops and
    transposes them, storing every trip's system. For a solve that is differentiated (the
    implicit derivative of the exact solve, `_exact`): there the gradient of 1,000 float64
    plans took 180 against 217 ms, 2.65 against 3.20 times the plan, the gradients 7e-16 of
    the largest entry apart (`python bench/gradient_ab.py`, best of 7 interleaved calls)."""

    def transpose_solve(_, rhs):
        return solve_small(jnp.swapaxes(a, 0, 1), rhs)

    return jax.lax.custom_linear_solve(lambda x: mv(a, x), b, lambda _, rhs: solve_small(a, rhs),
                                       transpose_solve)  # fmt: skip


def inverse_small(a: jax.Array) -> jax.Array:
    """Per-segment inverses of a (n, n, ...): Gauss-Jordan elimination of [a | I] with partial
    pivoting, one column per trip of a `fori_loop`, elementwise over the trailing (segment)
    axes as in `solve_small` (rows are not swapped: the row that pivots on column k is
    recorded and holds row k of the inverse at the end). A zero pivot gives non-finite
    entries, which the caller rejects (`_exchange.reinvert`). One trip passes over the n x 2n
    system; `solve_small` with n right-hand sides would pass over n (n + 1) columns."""
    n = a.shape[0]
    lead = (1,) * (a.ndim - 2)
    rows = jnp.arange(n).reshape((n,) + lead)
    eye = jnp.broadcast_to(jnp.eye(n, dtype=a.dtype).reshape((n, n) + lead), a.shape)
    aug = jnp.concatenate([a, eye], axis=1)  # (n, 2n, ...)

    def eliminate(k, carry):
        aug, used, order = carry
        col = jax.lax.dynamic_index_in_dim(aug, k, axis=1, keepdims=False)  # (n, ...)
        _, p = lead_argmax(jnp.where(used, -1.0, jnp.abs(col)))  # (...)
        at_p = rows == p[None]
        row_p = jnp.sum(jnp.where(at_p[:, None], aug, 0.0), axis=0)  # (2n, ...)
        pivot = jax.lax.dynamic_index_in_dim(row_p, k, axis=0, keepdims=False)
        row_p = row_p / pivot[None]
        factor = jnp.where(at_p, 0.0, col)
        aug = jnp.where(at_p[:, None], row_p[None], aug - factor[:, None] * row_p[None])
        return aug, used | at_p, jnp.where(at_p, k, order)

    used = jnp.zeros((n,) + a.shape[2:], bool)
    order = jnp.zeros((n,) + a.shape[2:], jnp.int32)
    aug, _, order = jax.lax.fori_loop(0, n, eliminate, (aug, used, order))
    # Row k of the inverse is the right half of the row that pivoted on column k.
    at = order[None] == rows[:, None]  # (k, row, ...)
    return jnp.sum(jnp.where(at[:, :, None], aug[None, :, n:], 0.0), axis=1)


def lead_argmax(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(maximum, first index of the maximum) over axis 0; index int32."""
    value, index = lead_argmin(-x)
    return -value, index


# --------------------------------------------------------------------------- double-float
# Error-free transformations (Knuth's two-sum, Dekker's split and two-product): a value is a
# pair (hi, lo) of floats with hi + lo exact to about eps^2. They rely on IEEE rounding of each
# operation, which XLA keeps (it does not reassociate floating-point arithmetic). Used where a
# result must be exact beyond the working precision (`_exact.meet_boundary_conditions`).


def two_sum(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(s, e) with s = fl(a + b) and s + e = a + b exactly."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _split(a: jax.Array) -> tuple[jax.Array, jax.Array]:
    factor = 4097.0 if a.dtype == jnp.float32 else 134217729.0  # 2^ceil(p / 2) + 1
    t = jnp.asarray(factor, a.dtype) * a
    hi = t - (t - a)
    return hi, a - hi


def two_prod(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(p, e) with p = fl(a * b) and p + e = a * b exactly (no overflow assumed)."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def df_add(x: tuple, y: tuple) -> tuple[jax.Array, jax.Array]:
    """Sum of two double-floats."""
    s, e = two_sum(x[0], y[0])
    return two_sum(s, e + x[1] + y[1])


def df_mul(x: tuple, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A double-float times a float."""
    p, e = two_prod(x[0], b)
    return two_sum(p, e + x[1] * b)


def df_div(x: tuple, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A double-float divided by a float."""
    q = x[0] / b
    p, e = two_prod(q, b)
    return two_sum(q, (((x[0] - p) - e) + x[1]) / b)
