"""Batched segment planning: the Bernstein model of Section 3 solved by a swarm (paper, Section 4).

Each segment is normalised before the search, so that one compiled programme serves scales from
1e-3 to 1e3 units:

* time by the duration T (tau = t / T);
* acceleration by a per-segment scale U: the certified peak of the minimum-norm trajectory when
  that trajectory is feasible (any better trajectory has a smaller peak), else amax.

In normalised units the coefficients are b = coeffs / U = b_p + N z (see
`_bernstein.affine_parametrisation`): b_p meets the four boundary conditions, N spans the
coefficients that leave them unchanged, and the swarm searches z in R^(n - 3). The boundary
conditions therefore hold by construction, never by penalty.

Limits and the peak objective are measured on the Bernstein coefficients of `subdivisions` equal
sub-intervals (convex-hull property): every limit that holds on those coefficients holds for every
t in [0, T], which is what `feasible=True` certifies. All those coefficients are one fixed linear
map of z per degree, h = h0 + M z, so a fitness evaluation is a small matrix-vector product.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import _bernstein as bz
from jaxqpso._problem import SegmentProblem
from jaxqpso._refine import Refinement, refine_peak_batch
from jaxqpso._swarm_common import deb_better
from jaxqpso._validate import BOUNDARY_RTOL

OBJECTIVES = ("peak_acceleration", "peak_jerk", "acceleration_squared", "jerk_squared")
_REFINED = ("peak_acceleration", "peak_jerk")  # the objectives the barrier refinement applies to


class SegmentPlan(NamedTuple):
    """Planned segments; every field has the problems' batch shape (*batch,) leading.

    Attributes:
      coeffs: (*batch, degree + 1) acceleration Bernstein coefficients (public convention,
        `jaxqpso.evaluate`).
      peak_acceleration: (*batch,) max over t in [0, T] of |a(t)|, in continuous time (grid
        bracketing plus Newton polish; relative error below 1e-6 in float64).
      peak_bound: (*batch,) the certified upper bound on |a(t)| from the subdivided control
        polygon, the quantity the swarm minimises for the default objective.
      max_violation: (*batch,) the largest relative limit violation max(|v|/vmax, |a|/amax,
        |jerk|/jmax) - 1 on the subdivided control polygons, clipped at 0. It is an upper bound on
        the continuous-time violation.
      feasible: (*batch,) bool, `max_violation == 0`: every limit holds for every t in [0, T].
      objective: (*batch,) the minimised objective in physical units (for the peak objectives,
        the certified bound, without the tie-break term).
      history: (*batch, num_iters) best-so-far fitness, in the objective's physical units.
      history_violation: (*batch, num_iters) best-so-far relative violation.
    """

    coeffs: jax.Array
    peak_acceleration: jax.Array
    peak_bound: jax.Array
    max_violation: jax.Array
    feasible: jax.Array
    objective: jax.Array
    history: jax.Array
    history_violation: jax.Array


class _Model(NamedTuple):
    """Per-segment data of the normalised model (all leading batch axis)."""

    bp: jax.Array  # (B, n + 1) particular solution, normalised
    h0: jax.Array  # (B, R) hull rows at z = 0
    inv_limit: jax.Array  # (B, R) 1 / limit of each hull row, normalised
    scale: jax.Array  # (B,) acceleration scale U
    duration: jax.Array  # (B,)


class _Layout(NamedTuple):
    """Constant maps of one (degree, subdivisions) pair, in float64 NumPy."""

    null: np.ndarray  # (n + 1, d)
    rows: np.ndarray  # (R, n + 1) coefficients -> hull rows (velocity rows without the v0 offset)
    velocity_offset: np.ndarray  # (R,) 1 on velocity rows
    kind: np.ndarray  # (R,) 0 acceleration, 1 velocity, 2 jerk
    z_radius: np.ndarray  # (d,) box half-width of z that contains every trajectory with peak <= 1


@functools.cache
def _layout(n: int, pieces: int) -> _Layout:
    _, null = bz.affine_parametrisation(n)
    acc = bz.subdivision_matrix(n, pieces)
    vel = bz.subdivision_matrix(n + 1, pieces) @ bz.integral_matrix(n)
    jerk = bz.subdivision_matrix(n - 1, pieces) @ bz.derivative_matrix(n)
    rows = np.concatenate([acc, vel, jerk], axis=0)
    kind = np.concatenate([np.zeros(len(acc)), np.ones(len(vel)), np.full(len(jerk), 2.0)])
    # Any b whose subdivided acceleration coefficients are bounded by 1 has b = pinv(acc) h with
    # |h| <= 1, so |z_i| = |null_i . b| <= || pinv(acc)^T null_i ||_1.
    z_radius = np.abs(np.linalg.pinv(acc).T @ null).sum(axis=0)
    return _Layout(null, rows, (kind == 1).astype(float), kind, z_radius)


def _normalised_model(problems: SegmentProblem, n: int, pieces: int, dtype) -> _Model:
    lay = _layout(n, pieces)
    p = SegmentProblem(*(jnp.asarray(f, dtype) for f in problems))
    t = p.duration
    beta_p = bz.particular_coeffs(p, n, dtype)  # physical units
    kind = jnp.asarray(lay.kind, dtype)[None, :]
    # Hull rows of the particular solution in physical units: a, v, jerk.
    rows_phys = bz._matvec(lay.rows, beta_p)
    unit = jnp.where(kind == 1, t[:, None], jnp.where(kind == 2, 1.0 / t[:, None], 1.0))
    offset = jnp.asarray(lay.velocity_offset, dtype)[None, :] * p.v0[:, None]
    h_phys = rows_phys * unit + offset
    limit = jnp.where(
        kind == 0, p.amax[:, None], jnp.where(kind == 1, p.vmax[:, None], p.jmax[:, None])
    )
    viol_p = jnp.max(jnp.abs(h_phys) / limit, axis=-1)
    peak_p = jnp.max(jnp.where(kind == 0, jnp.abs(h_phys), 0.0), axis=-1)
    # The scale U: see the module docstring. The floor keeps a zero move (peak 0) well defined.
    scale = jnp.where(viol_p <= 1.0, peak_p, p.amax)
    scale = jnp.maximum(scale, p.amax * jnp.asarray(1e-6, dtype))
    h0 = h_phys / (scale[:, None] * unit)
    inv_limit = scale[:, None] * unit / limit
    return _Model(beta_p / scale[:, None], h0, inv_limit, scale, t)


def _objective_parts(objective, n: int, pieces: int):
    """Fitness of one particle in normalised units and its factor to physical units.

    Returns (primary, to_physical, secondary): primary(a, b) of the rows' absolute values `a`
    (a list, `_bernstein.affine_rows`) and a thunk `b` giving the coefficients as a list;
    secondary(b) the tie-break term (None for the integral objectives).
    """
    lay = _layout(n, pieces)
    gram_a = bz.gram_matrix(n)
    deriv = bz.derivative_matrix(n)
    gram_j = deriv.T @ bz.gram_matrix(n - 1) @ deriv

    def peak_of(a, which):
        return bz.running_max([x for x, k in zip(a, lay.kind, strict=True) if k == which])

    def rms(g):
        # max(., 0): rounding must not take the square root of a tiny negative number.
        return lambda b: jnp.sqrt(jnp.maximum(bz.quadratic_form(g, b()), 0.0))

    if objective == "peak_acceleration":
        return (lambda a, b: peak_of(a, 0), lambda m: m.scale, rms(gram_a))
    if objective == "peak_jerk":
        return (lambda a, b: peak_of(a, 2), lambda m: m.scale / m.duration, rms(gram_j))
    if objective == "acceleration_squared":
        return (
            lambda a, b: bz.quadratic_form(gram_a, b()),
            lambda m: m.scale**2 * m.duration,
            None,
        )
    if objective == "jerk_squared":
        return (
            lambda a, b: bz.quadratic_form(gram_j, b()),
            lambda m: m.scale**2 / m.duration,
            None,
        )
    raise ValueError(f"objective must be one of {OBJECTIVES} or a callable, got {objective!r}")


def _plan_tile(
    problems: SegmentProblem,
    key: jax.Array,
    index_offset: jax.Array,
    objective_data: Any,
    *,
    degree: int,
    objective: str | Callable,
    num_particles: int,
    num_iters: int,
    subdivisions: int,
    method: str,
    tie_break: float,
    refine: Refinement | None,
    options: tuple,
) -> SegmentPlan:
    from jaxqpso._minimize import minimize

    n, pieces = degree, subdivisions
    dtype = problems.duration.dtype
    lay = _layout(n, pieces)
    model = _normalised_model(problems, n, pieces, dtype)
    d = n - 3
    null_hull = lay.rows @ lay.null  # (R, d)

    if callable(objective):
        user = objective

        def objective_fn(a, b, m, prob, data):
            return user(jnp.stack(b(), axis=-1) * m.scale, prob, data)

        def to_physical(m):
            return jnp.ones_like(m.scale)

        secondary = None
    else:
        primary, to_physical, secondary = _objective_parts(objective, n, pieces)

        def objective_fn(a, b, m, prob, data):
            return primary(a, b)

    def fitness(z, args):
        # One particle: hull rows h = h0 + M z and coefficients b = bp + N z, unrolled per row
        # (`_bernstein.affine_rows`), so the swarm's evaluations fuse into one vectorised loop.
        m, prob, data = args
        a = [jnp.abs(x) for x in bz.affine_rows(null_hull, z, m.h0)]

        def b():
            return bz.affine_rows(lay.null, z, m.bp)

        f = objective_fn(a, b, m, prob, data)
        if secondary is not None and tie_break > 0:
            # Tie-break: among trajectories of (nearly) equal peak prefer the smallest RMS value.
            # It moves the optimum of the peak by at most a factor (1 + tie_break).
            f = f + tie_break * secondary(b)
        # Relative violation max_r |h_r| / limit_r - 1, clipped at 0 (the limits of Eq. 40-41).
        ratio = bz.running_max([x * m.inv_limit[..., r] for r, x in enumerate(a)])
        violation = jnp.maximum(ratio - 1.0, 0.0)
        return f, violation

    radius = jnp.asarray(lay.z_radius, dtype)
    batch = problems.duration.shape[0]
    indices = index_offset + jnp.arange(batch, dtype=jnp.uint32)
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, indices)
    x0 = jnp.zeros((d,), dtype)

    def solve(k, m, prob, data):
        return minimize(
            fitness,
            -radius,
            radius,
            key=k,
            method=method,
            num_particles=num_particles,
            num_iters=num_iters,
            args=(m, prob, data),
            x0=x0,
            **dict(options),
        )

    if d == 0:
        # Degree 3: the boundary conditions fix the quintic; there is nothing to search.
        res = _fixed_result(
            fitness, jnp.zeros((batch, 0), dtype), (model, problems, objective_data), num_iters
        )
    else:
        res = jax.vmap(solve)(keys, model, problems, objective_data)
    z = res.x
    if d > 0 and refine is not None and not callable(objective) and objective in _REFINED:
        z = _refined(z, model, problems, objective_data, fitness, lay, objective, tie_break, refine)
    b = model.bp + bz._matvec(lay.null, z)
    coeffs = b * model.scale[:, None]
    # The boundary accelerations are coefficients themselves: make them exact.
    coeffs = coeffs.at[:, 0].set(problems.a0).at[:, -1].set(problems.a1)
    h = model.h0 + bz._matvec(null_hull, z)
    violation = jnp.max(jnp.maximum(jnp.abs(h) * model.inv_limit - 1.0, 0.0), axis=-1)
    kind0 = jnp.asarray(lay.kind == 0)[None, :]
    peak_bound = jnp.max(jnp.where(kind0, jnp.abs(h), 0.0), axis=-1) * model.scale
    if callable(objective):
        obj = jax.vmap(lambda z_, a_: fitness(z_, a_)[0])(z, (model, problems, objective_data))
    else:
        rows = [jnp.abs(h[:, r]) for r in range(h.shape[1])]
        cols = [b[:, k] for k in range(b.shape[1])]
        obj = primary(rows, lambda: cols) * to_physical(model)
    factor = to_physical(model)[:, None]
    plan = SegmentPlan(
        coeffs=coeffs,
        peak_acceleration=bz.max_abs(coeffs),
        peak_bound=peak_bound,
        max_violation=violation,
        feasible=violation <= 0,
        objective=obj,
        history=res.history * factor,
        history_violation=res.history_violation,
    )
    return _sanitised(plan, _valid_rows(problems))


_STATIC = (
    "degree",
    "objective",
    "num_particles",
    "num_iters",
    "subdivisions",
    "method",
    "tie_break",
    "refine",
    "options",
)


@functools.partial(jax.jit, static_argnames=("tile", *_STATIC))
def _plan_flat(
    problems: SegmentProblem, key, index_offset, objective_data, *, tile: int, **static
) -> SegmentPlan:
    """Plan (B,) segments, B a multiple of `tile`, as a sequence of fixed-size tiles.

    Every tile runs the same compiled programme on `tile` segments, so a segment's plan depends
    only on its problem, the key and its index: XLA chooses how to vectorise a reduction from the
    shapes, and a batch-dependent choice would change the rounding. Tiles also keep the working
    set of the swarm and the refinement in cache.
    """
    batch = problems.duration.shape[0]
    count = batch // tile

    def split(x):
        return jnp.reshape(x, (count, tile) + jnp.shape(x)[1:])

    offsets = index_offset + jnp.arange(count, dtype=jnp.uint32) * jnp.uint32(tile)

    def one(xs):
        prob, data, offset = xs
        return _plan_tile(prob, key, offset, data, **static)

    xs = (jax.tree_util.tree_map(split, problems), jax.tree_util.tree_map(split, objective_data))
    plans = jax.lax.map(one, (*xs, offsets))
    return jax.tree_util.tree_map(lambda x: x.reshape((batch,) + x.shape[2:]), plans)


def padded_size(batch: int, tile: int) -> int:
    """The batch a planner call pads `batch` segments to: whole tiles, in few distinct sizes.

    The number of tiles is rounded up to m * 2**k with m < 8 (at most 1/8 extra work), so the
    number of distinct compiled programmes grows with the logarithm of the batch size only.
    """
    count = max(1, -(-batch // tile))
    shift = max(0, count.bit_length() - 3)
    return -(-count // (1 << shift)) * (1 << shift) * tile


def _pad_rows(x, size: int):
    """x with its first row repeated up to `size` rows (padding rows are valid, then dropped)."""
    x = jnp.asarray(x)
    extra = size - x.shape[0]
    if extra == 0:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[:1], (extra,) + x.shape[1:])], axis=0)


def _fixed_result(fitness, z, args, num_iters):
    """The swarm's result for a search space of dimension 0 (a single trajectory)."""
    from jaxqpso._minimize import OptimizeResult

    f, v = jax.vmap(fitness)(z, args)
    hist = jnp.broadcast_to(f[:, None], (f.shape[0], num_iters))
    hist_v = jnp.broadcast_to(v[:, None], (v.shape[0], num_iters))
    return OptimizeResult(
        x=z,
        fun=f,
        violation=v,
        feasible=v <= 0,
        history=hist,
        history_violation=hist_v,
        num_evaluations=jnp.ones(f.shape, jnp.int32),
    )


def _valid_rows(p: SegmentProblem) -> jax.Array:
    """(B,) rows whose data are finite, with positive duration and limits, boundary within limits.

    The same rule as host-side validation (`check=True`, `_validate`), including its tolerance
    `BOUNDARY_RTOL` on the boundary states, which raises on anything else before compiling;
    inside a user's `jax.jit` values cannot be checked, so such rows come back flagged instead
    (`_sanitised`). A boundary state a rounding error above its limit is valid and planned: it
    gets `feasible=False` with its least-violation plan.
    """
    finite = jnp.all(jnp.stack([jnp.isfinite(f) for f in p]), axis=0)
    positive = (p.duration > 0) & (p.vmax > 0) & (p.amax > 0) & (p.jmax > 0)
    grow = 1.0 + BOUNDARY_RTOL
    inside = (jnp.abs(p.v0) <= p.vmax * grow) & (jnp.abs(p.v1) <= p.vmax * grow)
    inside = inside & (jnp.abs(p.a0) <= p.amax * grow) & (jnp.abs(p.a1) <= p.amax * grow)
    return finite & positive & inside


def _sanitised(plan: SegmentPlan, valid: jax.Array) -> SegmentPlan:
    """NaN-free plans: invalid rows get zero coefficients, infinite violation, feasible=False."""
    inf = jnp.asarray(jnp.inf, plan.max_violation.dtype)

    def clean(x, bad_value):
        keep = valid.reshape(valid.shape + (1,) * (x.ndim - 1)) & jnp.isfinite(x)
        return jnp.where(keep, x, bad_value)

    violation = clean(plan.max_violation, inf)
    return SegmentPlan(
        coeffs=clean(plan.coeffs, 0.0),
        peak_acceleration=clean(plan.peak_acceleration, inf),
        peak_bound=clean(plan.peak_bound, inf),
        max_violation=violation,
        feasible=plan.feasible & valid & (violation <= 0),
        objective=clean(plan.objective, inf),
        history=clean(plan.history, inf),
        history_violation=clean(plan.history_violation, inf),
    )


def _refined(z, model, problems, data, fitness, lay, objective, tie_break, settings):
    """Barrier refinement of each swarm's best (`_refine`), kept where Deb's rules prefer it."""
    null_hull = lay.rows @ lay.null
    which = 0 if objective == "peak_acceleration" else 2
    objective_rows = lay.kind == which
    n = lay.null.shape[0] - 1
    gram = bz.gram_matrix(n)
    if objective == "peak_jerk":
        deriv = bz.derivative_matrix(n)
        gram = deriv.T @ bz.gram_matrix(n - 1) @ deriv
    # Tie-break of the refinement: w * b'Gb with b = bp + N z, i.e. z'(N'GN)z + 2 (N'G bp).z.
    quad = 2.0 * tie_break * (lay.null.T @ gram @ lay.null)
    lin = 2.0 * tie_break * bz._matvec(lay.null.T @ gram, model.bp)
    z_ref = refine_peak_batch(
        z, model.h0, null_hull, model.inv_limit, objective_rows, quad, lin, settings
    )
    args = (model, problems, data)
    f_s, v_s = jax.vmap(fitness)(z, args)
    f_r, v_r = jax.vmap(fitness)(z_ref, args)
    better = deb_better(f_r, v_r, f_s, v_s)
    return jnp.where(better[:, None], z_ref, z)


def default_num_iters(objective: str | Callable = "peak_acceleration", refine: Any = True) -> int:
    """The swarm iterations `plan_segments` runs when `num_iters` is None.

    With a peak objective and the refinement on, the barrier solve of the linear programme
    finishes from the swarm's best and the swarm is a warm start: on the seeded random sets
    its gap to the exact optimum is the same from 20 iterations as from 50 (README). Every
    other objective is searched by the swarm alone and gets 50.

    >>> default_num_iters(), default_num_iters("jerk_squared"), default_num_iters(refine=False)
    (20, 50, 50)
    """
    refined = bool(refine) and not callable(objective) and objective in _REFINED
    return 20 if refined else 50


def plan_segments(
    problems: SegmentProblem,
    *,
    key: jax.Array,
    degree: int = 8,
    objective: str | Callable = "peak_acceleration",
    num_particles: int = 16,
    num_iters: int | None = None,
    subdivisions: int = 4,
    method: str = "iqpso",
    tie_break: float = 1e-4,
    refine: bool | Refinement = True,
    index_offset: int = 0,
    objective_data: Any = None,
    check: bool = True,
    tile: int = 512,
    **options,
) -> SegmentPlan:
    """Plan a batch of segments in one compiled call (paper, Eq. 36-44, solved by IQPSO).

    Each segment takes a joint from {p0, v0, a0} to {p1, v1, a1} in `duration`, with the
    acceleration a degree-`degree` Bernstein polynomial, minimising `objective` subject to
    |v| <= vmax, |a| <= amax and |jerk| <= jmax for every t in [0, T]. Constraint handling follows
    Deb's rules, so an infeasible segment returns the plan of smallest violation found.

    Args:
      problems: SegmentProblem with any batch shape (*batch,); scalars broadcast.
      key: a PRNG key. Segment i (in C order over the batch) uses
        `fold_in(key, index_offset + i)`, so a plan depends only on its problem, the key and its
        index: the same in any batch size or chunking.
      degree: Bernstein degree n >= 3 of the acceleration (n - 3 free coefficients; n = 3 is the
        classic quintic). Default 8: on the seeded random set it is feasible in the model for
        97.7 % of problems (degree 7: 97.3 %, 10: 98.0 %) at 5 free coefficients; README
        gives the measurements.
      objective: "peak_acceleration" (the paper's Eq. 36, default), "peak_jerk",
        "acceleration_squared" (integral of a^2 dt), "jerk_squared" (integral of jerk^2 dt), or a
        JAX function `f(coeffs, problem, data) -> scalar` of one segment's (n + 1,) coefficients,
        its scalar SegmentProblem and its slice of `objective_data`.
      num_particles, num_iters: swarm size and iterations. `num_iters=None` picks
        `default_num_iters(objective, refine)`: 20 where the refinement finishes the search (the
        peak objectives with `refine` on; more iterations do not change its result, README),
        else 50.
      subdivisions: number of equal sub-intervals on which the convex-hull bounds are taken.
      method: swarm method passed to `jaxqpso.minimize` ("iqpso", "qpso" or "pso").
      tie_break: weight of the RMS acceleration (RMS jerk for "peak_jerk") added to the peak
        objectives; many trajectories can share the optimal peak (the paper's Table 1 case),
        and this picks the smoothest. 0 disables it.
      refine: finish each swarm's best with a barrier (interior-point) solve of the linear
        programme (`jaxqpso._refine`), kept only where Deb's rules prefer it; applies to the peak
        objectives. True uses the default `Refinement()` settings, False disables it.
      index_offset: index of the first segment, for chunked planning.
      objective_data: optional pytree with leading axes (*batch,) passed to a callable objective.
      check: validate concrete inputs first (`ValueError` naming field and index).
      tile: segments per compiled tile (static). The batch is padded to whole tiles (at most
        1/8 extra beyond the last tile) and planned tile after tile, so plans are bitwise
        the same in any batch size, chunking (`plan_segments_chunked`) or sharding: inputs
        whose arrays carry a `NamedSharding` over the batch axis are planned where they lie and
        the outputs keep that sharding. Larger tiles amortise per-operation overhead; smaller
        ones cut the padding of small batches. Inside your own `jax.vmap` (one segment per
        call, e.g. an outer optimisation over durations) pass a small tile such as 2, or every
        call pads its one segment to a whole tile. `tile=1` runs as 2 (an XLA:CPU
        compilation problem with all-size-1 batch axes).
      **options: passed to the swarm method (see `jaxqpso.iqpso`).

    Returns:
      SegmentPlan with batch shape (*batch,).

    >>> import jax
    >>> from jaxqpso import SegmentProblem, plan_segments
    >>> table1 = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 6.0, 800.0, 400.0, 200.0)
    >>> plan = plan_segments(table1, key=jax.random.key(0))
    >>> bool(plan.feasible), round(float(plan.peak_acceleration))
    (True, 350)
    """
    if num_iters is None:
        num_iters = default_num_iters(objective, refine)
    if degree < 3:
        raise ValueError(f"degree must be >= 3, got {degree}")
    if subdivisions < 1:
        raise ValueError(f"subdivisions must be >= 1, got {subdivisions}")
    from jaxqpso import _chunked

    sharding = _chunked.batch_sharding(SegmentProblem(*problems))
    if check:
        from jaxqpso._validate import check_segment_problem

        problems = check_segment_problem(problems)
    problems = SegmentProblem(*problems).broadcast()
    batch = problems.batch_shape
    flat = SegmentProblem(*(f.reshape(-1) for f in problems))
    data = jax.tree_util.tree_map(
        lambda x: jnp.reshape(x, (-1,) + jnp.shape(x)[len(batch) :]), objective_data
    )
    static = dict(
        degree=degree,
        objective=objective,
        num_particles=num_particles,
        num_iters=num_iters,
        subdivisions=subdivisions,
        method=method,
        tie_break=float(tie_break),
        refine=(Refinement() if refine is True else (refine or None)),
        options=tuple(sorted(options.items())),
    )
    if sharding is not None and len(batch) == 1:
        plan = _chunked.plan_sharded(flat, key, index_offset, data, sharding, tile=tile, **static)
    else:
        plan = plan_flat(flat, key, index_offset, data, tile=tile, **static)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), plan)


def plan_flat(problems, key, index_offset, data, *, tile: int, **static) -> SegmentPlan:
    """Plan (B,) segments on one device: pad to whole tiles (`padded_size`), plan, drop the pads."""
    if not (isinstance(tile, int) and tile >= 1):
        raise ValueError(f"tile must be an integer >= 1, got {tile!r}")
    # tile=1 runs as tile=2: with every batch axis of size 1, XLA:CPU (jaxlib 0.10) exhausts
    # memory compiling the row-unrolled fitness and the process is killed.
    tile = max(tile, 2)
    count = problems.duration.shape[0]
    size = padded_size(count, tile)
    padded = SegmentProblem(*(_pad_rows(f, size) for f in problems))
    data = jax.tree_util.tree_map(lambda x: _pad_rows(x, size), data)
    plan = _plan_flat(padded, key, jnp.asarray(index_offset, jnp.uint32), data, tile=tile, **static)
    if size == count:
        return plan
    return jax.tree_util.tree_map(lambda x: x[:count], plan)
