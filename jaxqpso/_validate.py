"""Input validation: bad input becomes a clear error before any planner is compiled.

Why one long file: every host-side check lives here, so that the wording and order of the
error messages stay the same for the API and the CLI.

Every check here works on concrete values with NumPy (no `jax.jit`, no device work), except
`_screen_on_device`, a pre-check for fields that are already JAX arrays: it decides on the
device that a problem certainly passes, and leaves every other case to the NumPy checks. The errors
name the field and, for batches, the first offending index, so that a user with a million rows
can find the one that is wrong.

Inside a user's `jax.jit` (or `jax.vmap`) the fields are tracers and their values are unknown;
then only the static checks (dtype, shapes, empty batch) run, the value checks are skipped, and
the problem is returned unchanged. The planner is NaN-free on such input: it reports
`feasible=False` with finite outputs instead of raising.

Tolerance on the boundary states: a boundary velocity or acceleration is accepted when
`|x| <= limit * (1 + rtol)` with `rtol = BOUNDARY_RTOL = 1e-6` by default, so that values equal
to the limit (v0 = vmax) and values a rounding error above it (a limit computed in float32 and
a state in float64) are valid. The check runs in float64 on the values after conversion to the
returned dtype, that is on the numbers the planner will see.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso._problem import FIELDS, SegmentProblem

BOUNDARY_RTOL = 1e-6
"""Relative tolerance of the boundary-state checks |v0|, |v1| <= vmax and |a0|, |a1| <= amax."""

_LIMITS = ("duration", "vmax", "amax", "jmax")
_BOUNDARY = (("v0", "vmax"), ("v1", "vmax"), ("a0", "amax"), ("a1", "amax"))


class InvalidInputError(ValueError):
    """Bad input to the planner, naming the field and the first offending index.

    Attributes:
      field: name of the offending field (for example "v0"); several names separated by ", "
        when the problem lies between fields (shapes that do not broadcast).
      index: first offending index as a tuple of ints (in the field's own array for checks on
        one field, in the common batch shape for checks between fields), or None when the
        error is not about one element.
      reason: what is wrong, without the location.
    """

    def __init__(
        self,
        field: str,
        index: tuple[int, ...] | None,
        reason: str,
        *,
        owner: str | None = "SegmentProblem",
    ):
        self.field = field
        self.index = index
        self.reason = reason
        where = field if owner is None else f"{owner}.{field}"
        if index:
            where += "[" + ", ".join(str(i) for i in index) + "]"
        super().__init__(f"{where}: {reason}")


def is_tracer(x: Any) -> bool:
    """True if `x` is a JAX tracer (its value is unknown at this point)."""
    return isinstance(x, jax.core.Tracer)


def _fmt(x: float) -> str:
    return f"{float(x):.9g}"


def _first_index(mask: np.ndarray) -> tuple[int, ...]:
    flat = int(np.flatnonzero(mask.ravel())[0])
    return tuple(int(i) for i in np.unravel_index(flat, mask.shape))


def _static_dtype(name: str, x: Any, owner: str | None) -> np.dtype:
    """The dtype of `x` after JAX canonicalisation; rejects non-numeric dtypes."""
    if is_tracer(x) or isinstance(x, jax.Array | np.ndarray | np.generic):
        dtype = np.dtype(x.dtype)
    else:
        try:
            dtype = np.asarray(x).dtype
        except (ValueError, TypeError) as err:
            raise InvalidInputError(
                name, None, f"cannot be read as an array ({err})", owner=owner
            ) from None
    if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        raise InvalidInputError(name, None, "is a PRNG key, not a number", owner=owner)
    if dtype == np.bool_ or not (
        jnp.issubdtype(dtype, jnp.integer) or jnp.issubdtype(dtype, jnp.floating)
    ):
        kind = "boolean" if dtype == np.bool_ else str(dtype)
        hint = " (got None)" if x is None else ""
        raise InvalidInputError(
            name, None, f"dtype {kind}{hint} is not a real number type", owner=owner
        )
    return jax.dtypes.canonicalize_dtype(dtype)


def _is_weak(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool | np.generic)


def _common_float_dtype(values: Sequence[Any], dtypes: Sequence[np.dtype]) -> np.dtype:
    """JAX's promotion of the fields' dtypes, at least float32.

    Python scalars are weak and follow the arrays, as in `jnp.result_type`; integers alone (or
    Python scalars alone) give the default float: float64 only with `jax_enable_x64`.
    """
    strong = [d for x, d in zip(values, dtypes, strict=True) if not _is_weak(x)]
    dtype = jax.dtypes.canonicalize_dtype(np.float64)
    if strong:
        dtype = strong[0]
        for d in strong[1:]:
            dtype = jnp.promote_types(dtype, d)
        if not jnp.issubdtype(dtype, jnp.floating):
            dtype = jax.dtypes.canonicalize_dtype(np.float64)
    return np.dtype(jnp.promote_types(dtype, np.float32))


def _to_host(name: str, x: Any, dtype: np.dtype, owner: str | None) -> np.ndarray:
    """`x` as a NumPy array of `dtype`; values that are finite before the cast must stay so."""
    raw = np.asarray(x)
    with np.errstate(over="ignore", invalid="ignore"):
        out = raw.astype(dtype)
    finite = np.isfinite(out)
    if not finite.all():
        index = _first_index(~finite)
        value = raw[index] if raw.ndim else raw[()]
        if np.isfinite(value):
            reason = f"value {_fmt(value)} overflows {dtype.name}"
        else:
            reason = f"value is {_fmt(value)} (NaN and infinite values are not allowed)"
        raise InvalidInputError(name, index, reason, owner=owner)
    return out


def check_segment_problem(
    problem: SegmentProblem, *, dtype: Any = None, rtol: float = BOUNDARY_RTOL
) -> SegmentProblem:
    """Validates a batch of segment problems and broadcasts it to one shape and dtype.

    Checks, in this order, raising `InvalidInputError` (a `ValueError`) at the first failure:
    numeric dtypes (integers are accepted and converted; bool, complex, object and strings are
    not), shapes that broadcast (the two fields that do not are named), a non-empty batch,
    finite values (NaN, inf, or a value that overflows the target dtype), positive
    `duration`, `vmax`, `amax`, `jmax`, and boundary states within the limits,
    `|v0|, |v1| <= vmax * (1 + rtol)` and `|a0|, |a1| <= amax * (1 + rtol)` (paper, Eq. 40-41
    and Table 1). Valid problems with no feasible trajectory (a duration too short for the
    limits) are not errors: the planner reports them with `feasible=False`.

    If any field is a JAX tracer (called inside `jax.jit` or `jax.vmap`), only the dtype,
    shape and empty-batch checks run and `problem` is returned unchanged.

    If every field is a JAX array on one device, the values are first screened there
    (`_screen_on_device`): one small compiled call and one flag read back, instead of a transfer
    to the host per field (and one back for the planner). Where the screen clears every value
    the result stays on that device; anything it cannot clear (a failing value, a boundary
    state above its limit even within `rtol`) goes through the NumPy checks below, so the
    errors and the accepted values do not depend on where the fields live.

    Args:
      problem: a `SegmentProblem`; fields are scalars or arrays that broadcast to (*batch,).
      dtype: floating dtype of the result; by default JAX's promotion of the fields' dtypes
        (Python scalars are weak and follow the arrays), at least float32, float64 only with
        `jax_enable_x64`.
      rtol: relative tolerance of the boundary-state checks (default `BOUNDARY_RTOL`).

    Returns:
      The problem with every field of shape (*batch,) and one floating dtype: NumPy arrays, or
      JAX arrays on their device where the screen cleared them (the same values).

    Raises:
      InvalidInputError: with `field`, `index` and a message naming both, for example
        ``SegmentProblem.v0[1]: |v0| = 900 exceeds vmax = 800``.

    >>> p = SegmentProblem(0.0, [0.0, 900.0], 0.0, 1.0, 0.0, 0.0, 2.0, 800.0, 400.0, 200.0)
    >>> check_segment_problem(p)
    Traceback (most recent call last):
    ...
    jaxqpso._validate.InvalidInputError: SegmentProblem.v0[1]: |v0| = 900 exceeds vmax = 800
    >>> p = SegmentProblem(0, [0.0, 800.0], 0, 1, 0, 0, 2, 800, 400, 200)
    >>> check_segment_problem(p).duration
    array([2., 2.], dtype=float32)
    """
    if not isinstance(problem, SegmentProblem):
        raise TypeError(f"expected a SegmentProblem, got {type(problem).__name__}")
    dtypes = [
        _static_dtype(name, x, "SegmentProblem") for name, x in zip(FIELDS, problem, strict=True)
    ]
    shapes = [tuple(np.shape(x)) for x in problem]
    shape = _broadcast_or_raise(FIELDS, shapes, "SegmentProblem")
    if 0 in shape:
        name, s = next((n, s) for n, s in zip(FIELDS, shapes, strict=True) if 0 in s)
        raise InvalidInputError(
            name, None, f"the batch is empty ({name} has shape {s})", owner="SegmentProblem"
        )
    if any(is_tracer(x) for x in problem):
        return problem
    if dtype is None:
        dtype = _common_float_dtype(list(problem), dtypes)
    dtype = np.dtype(dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"dtype must be a floating dtype, got {dtype}")
    screened = _screen_on_device(problem, dtype, shape)
    if screened is not None:
        return screened
    values = {
        name: _to_host(name, x, dtype, "SegmentProblem")
        for name, x in zip(FIELDS, problem, strict=True)
    }
    for name in _LIMITS:
        x = values[name]
        bad = ~(x > 0)
        if bad.any():
            index = _first_index(bad)
            raise InvalidInputError(name, index, f"{name} = {_fmt(x[index])} must be > 0")
    for name, limit in _BOUNDARY:
        x, lim = np.broadcast_arrays(values[name], values[limit])
        x64, lim64 = x.astype(np.float64), lim.astype(np.float64)
        bad = np.abs(x64) > lim64 * (1.0 + rtol)
        if bad.any():
            index = _first_index(bad)
            raise InvalidInputError(
                name,
                index,
                f"|{name}| = {_fmt(abs(x64[index]))} exceeds {limit} = {_fmt(lim64[index])}",
            )
    return SegmentProblem(*(np.broadcast_to(values[name], shape) for name in FIELDS))


@functools.partial(jax.jit, static_argnames=("dtype", "shape"))
def _screen(problem: SegmentProblem, *, dtype, shape):
    """The fields cast to `dtype` and broadcast to `shape`, and whether every value certainly
    passes `check_segment_problem`: finite, positive limits, boundary states within their
    limits without the tolerance (a stricter test than the NumPy one, never a looser one)."""
    f = {name: jnp.broadcast_to(jnp.asarray(x, dtype), shape)
         for name, x in zip(FIELDS, problem, strict=True)}  # fmt: skip
    ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in f.values()]))
    for name in _LIMITS:
        ok &= jnp.all(f[name] > 0)
    for name, limit in _BOUNDARY:
        ok &= jnp.all(jnp.abs(f[name]) <= f[limit])
    return SegmentProblem(*f.values()), ok


def _screen_on_device(
    problem: SegmentProblem, dtype: np.dtype, shape: tuple
) -> SegmentProblem | None:
    """The fields as JAX arrays of `dtype` and `shape` where every field is a JAX array on one
    device and every value certainly passes (`_screen`); None where the NumPy checks must
    decide: another kind of field, fields on more than one device (sharded, or committed to
    different devices, which a compiled call would refuse), or a value that may fail."""
    if not all(isinstance(x, jax.Array) for x in problem):
        return None
    if len({d for x in problem for d in x.devices()}) != 1:
        return None
    out, ok = _screen(problem, dtype=dtype, shape=shape)
    return out if bool(ok) else None


def _broadcast_or_raise(
    names: Sequence[str], shapes: Sequence[tuple[int, ...]], owner: str | None
) -> tuple[int, ...]:
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        pass
    # Name the first pair that fails: the user fixes one field at a time.
    shape: tuple[int, ...] = ()
    first = None
    for name, s in zip(names, shapes, strict=True):
        try:
            shape = tuple(np.broadcast_shapes(shape, s))
            if first is None and s:
                first = (name, s)
        except ValueError:
            other = first if first is not None else (names[0], shapes[0])
            raise InvalidInputError(
                f"{other[0]}, {name}",
                None,
                f"shapes {other[1]} ({other[0]}) and {s} ({name}) do not broadcast "
                f"(common shape so far {shape})",
                owner=owner,
            ) from None
    raise AssertionError("unreachable")  # pragma: no cover


class CheckedPath(NamedTuple):
    """A validated sampled path: NumPy arrays of one floating dtype.

    Attributes:
      times: (K+1,) strictly increasing.
      positions: (K+1, J).
      velocities: (K+1, J) or None.
      accelerations: (K+1, J) or None.
      vmax, amax, jmax: (J,) positive, or None where not given.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None
    accelerations: np.ndarray | None
    vmax: np.ndarray | None
    amax: np.ndarray | None
    jmax: np.ndarray | None


def check_path(
    times: Any,
    positions: Any,
    velocities: Any = None,
    accelerations: Any = None,
    *,
    vmax: Any = None,
    amax: Any = None,
    jmax: Any = None,
    dtype: Any = None,
    rtol: float = BOUNDARY_RTOL,
) -> CheckedPath:
    """Validates a sampled multi-joint path (K segments through K+1 via points, J joints).

    Checks that `times` is (K+1,) with K >= 1, finite and strictly increasing; that
    `positions` (and `velocities`, `accelerations` when given) are (K+1, J) with J >= 1 and
    finite; that each limit is a scalar or (J,), finite and > 0; and that given via velocities
    and accelerations are within `vmax` and `amax` (same tolerance as the segment check).
    Errors are `InvalidInputError` naming the field and the first offending index, for example
    ``times[2]: times must be strictly increasing: times[2] = 1 <= times[1] = 1``.

    If any argument is a JAX tracer, only the shape and dtype checks run and the arguments are
    returned unchanged (limits as given).

    Args:
      times: (K+1,) sample times.
      positions: (K+1, J) joint positions at `times`.
      velocities: optional (K+1, J) known velocities at `times`.
      accelerations: optional (K+1, J) known accelerations at `times`.
      vmax, amax, jmax: optional limits, scalars or (J,).
      dtype: floating dtype of the result (default: JAX's promotion, at least float32).
      rtol: relative tolerance of the via-state checks.

    Returns:
      A `CheckedPath` of NumPy arrays, limits broadcast to (J,).

    >>> check_path([0.0, 1.0, 1.0], [[0.0], [1.0], [2.0]])
    Traceback (most recent call last):
    ...
    jaxqpso._validate.InvalidInputError: times[2]: times must be strictly increasing: \
times[2] = 1 <= times[1] = 1
    >>> check_path([0, 1, 2], [[0.0], [1.0], [2.0]], vmax=3.0).vmax
    array([3.], dtype=float32)
    """
    arrays = {
        "times": times,
        "positions": positions,
        "velocities": velocities,
        "accelerations": accelerations,
        "vmax": vmax,
        "amax": amax,
        "jmax": jmax,
    }
    given = {k: v for k, v in arrays.items() if v is not None}
    dtypes = [_static_dtype(k, v, None) for k, v in given.items()]
    shapes = {k: tuple(np.shape(v)) for k, v in given.items()}
    if len(shapes["times"]) != 1 or shapes["times"][0] < 2:
        raise InvalidInputError(
            "times",
            None,
            f"must have shape (K+1,) with K >= 1 segments, got shape {shapes['times']}",
            owner=None,
        )
    num_points = shapes["times"][0]
    if len(shapes["positions"]) != 2 or shapes["positions"][1] < 1:
        raise InvalidInputError(
            "positions",
            None,
            f"must have shape (K+1, J) = ({num_points}, J) with J >= 1 joints, got shape "
            f"{shapes['positions']} (a single joint is positions[:, None])",
            owner=None,
        )
    if shapes["positions"][0] != num_points:
        raise InvalidInputError(
            "positions",
            None,
            f"has {shapes['positions'][0]} rows but times has {num_points}",
            owner=None,
        )
    num_joints = shapes["positions"][1]
    for name in ("velocities", "accelerations"):
        if name in shapes and shapes[name] != shapes["positions"]:
            raise InvalidInputError(
                name,
                None,
                f"must have the shape of positions {shapes['positions']}, got {shapes[name]}",
                owner=None,
            )
    for name in ("vmax", "amax", "jmax"):
        if name in shapes and shapes[name] not in ((), (num_joints,)):
            raise InvalidInputError(
                name,
                None,
                f"must be a scalar or have shape ({num_joints},) (one per joint), got "
                f"{shapes[name]}",
                owner=None,
            )
    if any(is_tracer(v) for v in given.values()):
        return CheckedPath(times, positions, velocities, accelerations, vmax, amax, jmax)
    dtype = np.dtype(_common_float_dtype(list(given.values()), dtypes) if dtype is None else dtype)
    values = {k: _to_host(k, v, dtype, None) for k, v in given.items()}
    t = values["times"]
    steps = np.diff(t)
    bad = ~(steps > 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0]) + 1
        raise InvalidInputError(
            "times",
            (i,),
            f"times must be strictly increasing: times[{i}] = {_fmt(t[i])} <= "
            f"times[{i - 1}] = {_fmt(t[i - 1])}",
            owner=None,
        )
    for name in ("vmax", "amax", "jmax"):
        if name in values:
            lim = values[name]
            bad = ~(lim > 0)
            if bad.any():
                index = _first_index(bad)
                raise InvalidInputError(
                    name, index, f"{name} = {_fmt(lim[index])} must be > 0", owner=None
                )
            values[name] = np.broadcast_to(lim, (num_joints,))
    for name, limit, short in (("velocities", "vmax", "v"), ("accelerations", "amax", "a")):
        if name in values and limit in values:
            x = values[name].astype(np.float64)
            lim = values[limit].astype(np.float64)
            bad = np.abs(x) > lim * (1.0 + rtol)
            if bad.any():
                index = _first_index(bad)
                raise InvalidInputError(
                    name,
                    index,
                    f"|{short}| = {_fmt(abs(x[index]))} exceeds {limit} = "
                    f"{_fmt(lim[index[1]])} of joint {index[1]}",
                    owner=None,
                )
    return CheckedPath(*(values.get(k) for k in arrays))


def check_key(key: Any) -> jax.Array:
    """Validates a PRNG key and returns it as a typed key (`jax.random.key`).

    Accepts a typed key array (from `jax.random.key`, any batch shape) or a raw uint32 key
    (from `jax.random.PRNGKey`, shape (*batch, 2) for the default implementation), which is
    wrapped. Works inside `jax.jit` (the checks are on dtype and shape only).

    Args:
      key: typed key of shape (*batch,) or raw uint32 key of shape (*batch, 2).

    Returns:
      A typed key array of shape (*batch,).

    Raises:
      InvalidInputError: for integers, floats or arrays of the wrong dtype or shape.

    >>> check_key(jax.random.key(0)).shape
    ()
    >>> check_key(0)
    Traceback (most recent call last):
    ...
    jaxqpso._validate.InvalidInputError: key: expected a PRNG key from jax.random.key(seed), \
got int (use jax.random.key(0) instead of a plain seed)
    """
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return key
    hint = ""
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        hint = f" (use jax.random.key({int(key)}) instead of a plain seed)"
    if dtype is None or np.dtype(dtype) != np.uint32:
        got = type(key).__name__ if dtype is None else f"an array of dtype {dtype}"
        raise InvalidInputError(
            "key",
            None,
            f"expected a PRNG key from jax.random.key(seed), got {got}{hint}",
            owner=None,
        )
    raw_shape = jax.random.key_data(jax.random.key(0)).shape
    if tuple(np.shape(key))[-len(raw_shape) :] != raw_shape:
        raise InvalidInputError(
            "key",
            None,
            f"a raw uint32 key must have shape (*batch, {', '.join(map(str, raw_shape))}), got "
            f"{tuple(np.shape(key))}; prefer typed keys from jax.random.key(seed)",
            owner=None,
        )
    return jax.random.wrap_key_data(key)
