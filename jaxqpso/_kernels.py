"""Small batched kernels over a leading axis, for arrays laid out batch-minor (..., B).

The exact solver (`_exchange`) and the certificate work on many small vectors and matrices per
segment, stored with the segment axis last so that every elementwise operation vectorises
across segments. What remains are reductions over a short leading axis (a sum over ~10
coefficients, the argmin over ~100 candidate rows) and products of per-segment matrices.

Each kernel has two forms:

* a plain `jnp` form (`jnp.sum`, `jnp.argmin`, `jnp.einsum`), used on accelerators;
* a CPU form, used when the default backend is the CPU: reductions as pairwise trees of
  elementwise operations and small matrix products unrolled over their inner dimension.
  XLA:CPU (jaxlib 0.10) emits a reduction over a non-minor axis, and an einsum with a batch
  axis, as a scalar loop or as one tiny library product per segment; on a (98, 512) argmin
  the tree is 6x faster than `jnp.argmin`, on a (12, 12, 512) matrix-vector product the
  unrolled form 10x faster than `jnp.einsum` (measured on a 2-core CPU).

`tests/test_core.py` checks that the two forms agree. `use_cpu_forms` decides at trace
time; `forms(True/False)` forces one (for tests and benchmarks).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp

_FORCED: list[bool] = []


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


def use_cpu_forms() -> bool:
    """Whether the CPU forms are traced: on the CPU backend unless `forms` says otherwise."""
    if _FORCED:
        return _FORCED[-1]
    return jax.default_backend() == "cpu"


@contextlib.contextmanager
def forms(cpu: bool):
    """Trace the CPU forms (True) or the plain forms (False) inside this context."""
    _FORCED.append(bool(cpu))
    try:
        yield
    finally:
        _FORCED.pop()


def _tree(x: jax.Array, combine):
    """Pairwise reduction over axis 0 by an elementwise `combine` of equal-shape slices."""
    while x.shape[0] > 1:
        half = x.shape[0] // 2
        head = combine(x[0 : 2 * half : 2], x[1 : 2 * half : 2])
        x = head if x.shape[0] % 2 == 0 else jnp.concatenate([head, x[-1:]], axis=0)
    return x[0]


def lead_sum(x: jax.Array) -> jax.Array:
    """Sum over axis 0."""
    if not use_cpu_forms():
        return jnp.sum(x, axis=0)
    return _tree(x, jnp.add)


def lead_max(x: jax.Array) -> jax.Array:
    """Maximum over axis 0 (NaN propagates as in `jnp.max` only on the plain form)."""
    if not use_cpu_forms():
        return jnp.max(x, axis=0)
    return _tree(x, jnp.maximum)


def lead_min(x: jax.Array) -> jax.Array:
    """Minimum over axis 0."""
    if not use_cpu_forms():
        return jnp.min(x, axis=0)
    return _tree(x, jnp.minimum)


def lead_argmin(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(minimum, first index of the minimum) over axis 0; index int32."""
    if not use_cpu_forms():
        return jnp.min(x, axis=0), jnp.argmin(x, axis=0).astype(jnp.int32)
    idx = jnp.broadcast_to(
        jnp.arange(x.shape[0], dtype=jnp.int32).reshape((-1,) + (1,) * (x.ndim - 1)), x.shape
    )
    val = x
    while val.shape[0] > 1:
        half = val.shape[0] // 2
        a, b = val[0 : 2 * half : 2], val[1 : 2 * half : 2]
        ia, ib = idx[0 : 2 * half : 2], idx[1 : 2 * half : 2]
        # b wins only when strictly smaller, so the first index is kept on ties.
        take = b < a
        nv, ni = jnp.where(take, b, a), jnp.where(take, ib, ia)
        if val.shape[0] % 2:
            nv = jnp.concatenate([nv, val[-1:]], axis=0)
            ni = jnp.concatenate([ni, idx[-1:]], axis=0)
        val, idx = nv, ni
    return val[0], idx[0]


def mv(a: jax.Array, x: jax.Array) -> jax.Array:
    """Per-segment matrix times vector: (i, j, ...) @ (j, ...) -> (i, ...)."""
    if not use_cpu_forms():
        return jnp.einsum("ij...,j...->i...", a, x)
    out = a[:, 0] * x[0]
    for j in range(1, a.shape[1]):
        out = out + a[:, j] * x[j]
    return out


def mtv(a: jax.Array, x: jax.Array) -> jax.Array:
    """Per-segment transposed matrix times vector: (i, j, ...)' @ (i, ...) -> (j, ...)."""
    if not use_cpu_forms():
        return jnp.einsum("ij...,i...->j...", a, x)
    out = a[0] * x[0]
    for i in range(1, a.shape[0]):
        out = out + a[i] * x[i]
    return out


def dot(x: jax.Array, y: jax.Array) -> jax.Array:
    """Per-segment inner product over axis 0: (j, ...) . (j, ...) -> (...)."""
    return lead_sum(x * y)


def cmv(m, x: jax.Array) -> jax.Array:
    """Constant matrix (i, j) times (j, ...) -> (i, ...), as a dense product at full precision."""
    m = jnp.asarray(m, x.dtype)
    flat = x.reshape(x.shape[0], -1)
    out = jnp.dot(m, flat, precision=jax.lax.Precision.HIGHEST)
    return out.reshape((m.shape[0],) + x.shape[1:])


def solve_small(a: jax.Array, b: jax.Array) -> jax.Array:
    """Solve per-segment systems a (n, n, ...) x = b (n, ...) (LU with partial pivoting).

    One batched LAPACK-style solve on every backend: an unrolled elimination is slower on
    XLA:CPU for n >= 10. A singular system gives non-finite entries.
    """
    am = jnp.moveaxis(a, (0, 1), (-2, -1))
    bm = jnp.moveaxis(b, 0, -1)[..., None]
    return jnp.moveaxis(jnp.linalg.solve(am, bm)[..., 0], -1, 0)


def lead_argmax(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(maximum, first index of the maximum) over axis 0; index int32."""
    value, index = lead_argmin(-x)
    return -value, index
