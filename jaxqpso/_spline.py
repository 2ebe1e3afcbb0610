"""C2 interpolating cubic splines in closed form, to estimate via velocities and accelerations.

A continuous-path (CP) task is often given as positions only: samples p_0..p_K of each joint at
times t_0 < ... < t_K. The segment planner (paper, Eq. 36-44) needs a full via state
{p, v, a} at every sample. This module estimates v and a by the C2 cubic spline that interpolates
the samples: the slopes s_i = v(t_i) solve one tridiagonal linear system per path (all joints at
once, as right-hand-side columns), solved by ``jax.lax.linalg.tridiagonal_solve`` (a fixed-size
LU with partial pivoting), and the accelerations follow in closed form.

On interval i (h_i = t_{i+1} - t_i, delta_i = (p_{i+1} - p_i) / h_i) the cubic in
tau = t - t_i is p_i + s_i tau + c2_i tau^2 + c3_i tau^3 with

    c2_i = (3 delta_i - 2 s_i - s_{i+1}) / h_i,   c3_i = (s_i + s_{i+1} - 2 delta_i) / h_i^2.

Continuity of the second derivative at the interior knots gives, for i = 1..K-1,

    h_i s_{i-1} + 2 (h_{i-1} + h_i) s_i + h_{i-1} s_{i+1} = 3 (h_i delta_{i-1} + h_{i-1} delta_i).

End conditions (``bc``):

- ``"not-a-knot"`` (default): the third derivative is also continuous at t_1 and t_{K-1}, so the
  first two and the last two intervals are one cubic each. It assumes nothing about the motion at
  the ends, reproduces any cubic exactly, and for smooth data its knot velocities are
  third-order and its knot accelerations second-order accurate in the sample spacing, so it is
  the right estimate when only positions are known. Eliminating s_2 from the condition at t_1
  with the row i = 1 above keeps the system tridiagonal:
  h_1 s_0 + (h_0 + h_1) s_1 = (h_1 (3 h_0 + 2 h_1) delta_0 + h_0^2 delta_1) / (h_0 + h_1), and the
  mirror image at the last knot. With three samples it is the parabola through them, with two
  the straight line.
- ``"clamped"``: the end velocities are given (``end_velocities``). This is what a CP path that
  starts and stops at rest needs (v = 0 at both ends): the ends are then exact instead of
  estimated, and the estimate is as accurate as not-a-knot inside.
- ``"natural"``: zero acceleration at both ends. Offered for comparison only: it imposes a = 0
  where the motion may accelerate, which costs the ends two orders of accuracy.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

BOUNDARY_CONDITIONS = ("not-a-knot", "clamped", "natural")


class CubicSpline(NamedTuple):
    """A C2 cubic spline by its knot states.

    Attributes:
      times: knot times t_0 < ... < t_K, shape (K+1,).
      positions: values at the knots, shape (K+1, J).
      velocities: first derivatives at the knots, shape (K+1, J).
      accelerations: second derivatives at the knots, shape (K+1, J).
    """

    times: jax.Array
    positions: jax.Array
    velocities: jax.Array
    accelerations: jax.Array


def _is_concrete(*xs) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in xs)


def _validate(times, values) -> None:
    if times.ndim != 1:
        raise ValueError(f"times must have shape (K+1,), got {times.shape}")
    if times.shape[0] < 2:
        raise ValueError(f"times needs at least 2 samples, got {times.shape[0]}")
    if values.ndim not in (1, 2) or values.shape[0] != times.shape[0]:
        raise ValueError(
            f"values must have shape (K+1,) or (K+1, J) with K+1 = {times.shape[0]}, "
            f"got {values.shape}"
        )
    if _is_concrete(times, values):
        t = np.asarray(times)
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise ValueError(f"times[{bad[0]}] is not finite: {t[bad[0]]}")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = bad[0] + 1
            raise ValueError(
                f"times must increase strictly: times[{i}] = {t[i]} <= times[{i - 1}] = {t[i - 1]}"
            )
        v = np.asarray(values).reshape(t.shape[0], -1)
        rows = np.flatnonzero(~np.all(np.isfinite(v), axis=1))
        if rows.size:
            raise ValueError(f"values[{rows[0]}] is not finite: {v[rows[0]]}")


def _slopes(times, values, v_start, v_end, bc):
    n = times.shape[0]
    h = jnp.diff(times)
    delta = jnp.diff(values, axis=0) / h[:, None]
    if n == 2 and bc != "clamped":
        # One interval: not-a-knot and natural both give the straight line.
        return jnp.concatenate([delta, delta], axis=0)
    if n == 3 and bc == "not-a-knot":
        # The single cubic through three points with a continuous third derivative at t_1 is
        # the parabola through them.
        s1 = (h[1] * delta[0] + h[0] * delta[1]) / (h[0] + h[1])
        curv = 2 * (delta[1] - delta[0]) / (h[0] + h[1])
        return jnp.stack([s1 - curv * h[0], s1, s1 + curv * h[1]], axis=0)
    zeros = jnp.zeros((n,), times.dtype)
    lower = zeros.at[1:-1].set(h[1:])
    diag = zeros.at[1:-1].set(2 * (h[:-1] + h[1:]))
    upper = zeros.at[1:-1].set(h[:-1])
    rhs = (
        jnp.zeros_like(values)
        .at[1:-1]
        .set(3 * (h[1:, None] * delta[:-1] + h[:-1, None] * delta[1:]))
    )
    if bc == "not-a-knot":
        d0, d1 = h[0] + h[1], h[-1] + h[-2]
        diag = diag.at[0].set(h[1]).at[-1].set(h[-2])
        upper = upper.at[0].set(d0)
        lower = lower.at[-1].set(d1)
        rhs = rhs.at[0].set((h[1] * (3 * h[0] + 2 * h[1]) * delta[0] + h[0] ** 2 * delta[1]) / d0)
        rhs = rhs.at[-1].set(
            (h[-2] * (3 * h[-1] + 2 * h[-2]) * delta[-1] + h[-1] ** 2 * delta[-2]) / d1
        )
    elif bc == "clamped":
        diag = diag.at[0].set(1).at[-1].set(1)
        rhs = rhs.at[0].set(v_start).at[-1].set(v_end)
    else:  # natural: c2_0 = 0 and the end acceleration of the last interval is 0.
        diag = diag.at[0].set(2).at[-1].set(2)
        upper = upper.at[0].set(1)
        lower = lower.at[-1].set(1)
        rhs = rhs.at[0].set(3 * delta[0]).at[-1].set(3 * delta[-1])
    return jax.lax.linalg.tridiagonal_solve(lower, diag, upper, rhs)


def _power_coeffs(spline: CubicSpline):
    h = jnp.diff(spline.times)[:, None]
    p, s = spline.positions, spline.velocities
    delta = (p[1:] - p[:-1]) / h
    c2 = (3 * delta - 2 * s[:-1] - s[1:]) / h
    c3 = (s[:-1] + s[1:] - 2 * delta) / (h * h)
    return c2, c3


def cubic_spline(
    times: jax.Array,
    values: jax.Array,
    *,
    bc: str = "not-a-knot",
    end_velocities: tuple[jax.Array, jax.Array] | None = None,
) -> CubicSpline:
    """The C2 cubic spline through (times, values), with its knot velocities and accelerations.

    Args:
      times: sample times, strictly increasing, shape (K+1,), K >= 1.
      values: samples, shape (K+1, J) (or (K+1,), treated as J = 1).
      bc: end condition, ``"not-a-knot"`` (default), ``"clamped"`` or ``"natural"`` (static; see
        the module docstring for what each assumes and costs).
      end_velocities: for ``"clamped"``, the velocities (v_start, v_end) at t_0 and t_K, each a
        scalar or shape (J,).

    Returns:
      A :class:`CubicSpline` (positions, velocities and accelerations of shape (K+1, J)).

    Raises:
      ValueError: on bad shapes, a bad ``bc``, non-increasing times or non-finite samples (the
        value checks run where the inputs are concrete, i.e. outside ``jax.jit``).

    >>> import jax.numpy as jnp
    >>> t = jnp.linspace(0.0, 1.0, 6)
    >>> spline = cubic_spline(t, (t**3)[:, None])  # not-a-knot reproduces cubics
    >>> bool(jnp.allclose(spline.velocities[:, 0], 3 * t**2, atol=1e-5))
    True
    """
    if bc not in BOUNDARY_CONDITIONS:
        raise ValueError(f"bc must be one of {BOUNDARY_CONDITIONS}, got {bc!r}")
    times, values = jnp.asarray(times), jnp.asarray(values)
    _validate(times, values)
    dtype = jnp.result_type(times, values, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    times = times.astype(dtype)
    values = values.astype(dtype).reshape(times.shape[0], -1)
    num_joints = values.shape[1]
    if bc == "clamped":
        if end_velocities is None:
            raise ValueError('end_velocities=(v_start, v_end) is required with bc="clamped"')
        ends = []
        for name, v in zip(("end_velocities[0]", "end_velocities[1]"), end_velocities, strict=True):
            v = jnp.asarray(v, dtype)
            if v.ndim > 1 or (v.ndim == 1 and v.shape[0] not in (1, num_joints)):
                raise ValueError(f"{name} must be a scalar or shape ({num_joints},), got {v.shape}")
            ends.append(jnp.broadcast_to(v, (num_joints,)))
        v_start, v_end = ends
    else:
        if end_velocities is not None:
            raise ValueError(f"end_velocities is only used with bc='clamped', not {bc!r}")
        v_start = v_end = jnp.zeros((num_joints,), dtype)
    return _build(times, values, v_start, v_end, bc)


@functools.partial(jax.jit, static_argnames=("bc",))
def _build(times, values, v_start, v_end, bc) -> CubicSpline:
    slopes = _slopes(times, values, v_start, v_end, bc)
    spline = CubicSpline(times, values, slopes, jnp.zeros_like(values))
    c2, c3 = _power_coeffs(spline)
    h_last = times[-1] - times[-2]
    acc = jnp.concatenate([2 * c2, 2 * c2[-1:] + 6 * c3[-1:] * h_last], axis=0)
    return spline._replace(accelerations=acc)


@jax.jit
def evaluate_spline(
    spline: CubicSpline, t: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Position, velocity, acceleration and jerk of the spline at times t.

    Times outside [t_0, t_K] use the first or last cubic (extrapolation).

    Args:
      spline: a :class:`CubicSpline`.
      t: times, any shape (...,).

    Returns:
      (position, velocity, acceleration, jerk), each (..., J). The jerk is piecewise constant;
      at a knot it is that of the interval to the right.

    >>> import jax.numpy as jnp
    >>> t = jnp.linspace(0.0, 2.0, 5)
    >>> spline = cubic_spline(t, jnp.stack([t**2, 1 - t], axis=1))
    >>> p, v, a, j = evaluate_spline(spline, jnp.asarray([0.25, 1.5]))
    >>> p.shape, jnp.round(p, 4).tolist()
    ((2, 2), [[0.0625, 0.75], [2.25, -0.5]])
    """
    t = jnp.asarray(t, spline.times.dtype)
    num = spline.times.shape[0]
    idx = jnp.clip(jnp.searchsorted(spline.times, t, side="right") - 1, 0, num - 2)
    c2, c3 = _power_coeffs(spline)
    tau = (t - spline.times[idx])[..., None]
    c0, c1, c2, c3 = spline.positions[idx], spline.velocities[idx], c2[idx], c3[idx]
    position = c0 + tau * (c1 + tau * (c2 + tau * c3))
    velocity = c1 + tau * (2 * c2 + 3 * tau * c3)
    acceleration = 2 * c2 + 6 * tau * c3
    return position, velocity, acceleration, 6 * c3 + jnp.zeros_like(tau)
