"""The segment problem: one joint (driving limb) from {p0, v0, a0} to {p1, v1, a1} in `duration`."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

FIELDS = ("p0", "v0", "a0", "p1", "v1", "a1", "duration", "vmax", "amax", "jmax")


def float_dtype(fields) -> jnp.dtype:
    """The floating dtype that a set of fields computes in.

    The promoted dtype of the fields (Python scalars are weak and follow the others); integer or
    all-weak inputs give JAX's default float (float64 only when `jax_enable_x64` is on).
    """
    dtype = jnp.result_type(*fields)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return jnp.dtype(dtype)


class SegmentProblem(NamedTuple):
    """Boundary states, movement time and limits of a batch of segments (paper, Eq. 36-41).

    Every field is an array (or scalar) and all fields broadcast to one common batch shape.
    Units are free but consistent (for example mm, mm/s, mm/s^2, mm/s^3 and s).

    Attributes:
      p0, v0, a0: start position, velocity, acceleration, shape (*batch,).
      p1, v1, a1: end position, velocity, acceleration, shape (*batch,).
      duration: movement time T_k > 0, shape (*batch,).
      vmax, amax, jmax: symmetric limits |v| <= vmax, |a| <= amax, |jerk| <= jmax, all > 0.

    >>> import jax.numpy as jnp
    >>> problem = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 6.0, 800.0, 400.0, 200.0)
    >>> problem.broadcast().duration.shape
    ()
    """

    p0: jax.Array
    v0: jax.Array
    a0: jax.Array
    p1: jax.Array
    v1: jax.Array
    a1: jax.Array
    duration: jax.Array
    vmax: jax.Array
    amax: jax.Array
    jmax: jax.Array

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return jnp.broadcast_shapes(*(jnp.shape(f) for f in self))

    def broadcast(self, dtype=None) -> SegmentProblem:
        """All fields as arrays of the common batch shape and one floating dtype.

        The dtype is `dtype` if given, else the result type of the fields (see
        `float_dtype`).
        """
        if dtype is None:
            dtype = float_dtype(self)
        shape = self.batch_shape
        return SegmentProblem(*(jnp.broadcast_to(jnp.asarray(f, dtype), shape) for f in self))
