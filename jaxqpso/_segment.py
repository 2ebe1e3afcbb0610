"""Batched segment planning: the Bernstein model of Section 3, the exact LP and the swarm.

Why one long file: it is the planner's front (arguments, pipeline, tile programmes), kept
together so that the jit boundary and its static arguments are defined in one place.

Each segment takes a joint from {p0, v0, a0} to {p1, v1, a1} in a given time with its
acceleration a Bernstein polynomial of degree n (paper, Section 3). Its coefficients are
b = b_p + N z (`_bernstein.affine_parametrisation`): b_p meets the four boundary conditions and
N spans the coefficients that leave them unchanged, so the boundary conditions hold by
construction and every solver searches z in R^(n - 3).

Three solvers (`solver`):

* "exact": the peak objectives are a linear programme, solved by `_exchange` (a batched dual
  simplex with continuous-time exchange; `_exact` scales it and differentiates it);
* "swarm": the paper's IQPSO (`_minimize`) on the normalised model, its limits measured on the
  Bernstein coefficients of `subdivisions` equal sub-intervals (convex hulls); the integral and
  custom objectives use it alone;
* "swarm+exact" (the default for the peak objectives): both, and of the two plans the one that
  Deb's rules prefer on the certified objective and violation.

Whatever the solver, the returned plan's limits are proved in continuous time by
`_certificate`, and `feasible=True` rests on that proof alone.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import _bernstein as bz
from jaxqpso import _certificate
from jaxqpso import _kernels as kn
from jaxqpso._exact import (
    MARGIN,
    PEAK_OBJECTIVES,
    exact_coefficients,
    exact_coeffs,
    exact_grid,
    exact_rounds,
)
from jaxqpso._exchange import ExchangeSettings
from jaxqpso._problem import SegmentProblem, float_dtype
from jaxqpso._swarm_common import deb_better
from jaxqpso._validate import BOUNDARY_RTOL

OBJECTIVES = ("peak_acceleration", "peak_jerk", "acceleration_squared", "jerk_squared")
SOLVERS = ("swarm+exact", "exact", "swarm")
DEFAULT_DEGREE = 10
DEFAULT_EXACT = ExchangeSettings()


class SegmentPlan(NamedTuple):
    """Planned segments; every field has the problems' batch shape (*batch,) leading.

    The peaks and violations are those of the continuous-time certificate (`_certificate`):
    upper bounds on max |v(t)|, |a(t)|, |jerk(t)| over [0, T] that equal the true maxima up to
    rounding wherever each maximum is isolated (measured: <= 2e-9 relative at the 99th
    percentile for velocity and acceleration, 2.3e-5 for jerk, README).

    Attributes:
      coeffs: (*batch, degree + 1) acceleration Bernstein coefficients (public convention,
        `jaxqpso.evaluate`).
      peak_velocity, peak_acceleration, peak_jerk: (*batch,) certified maxima of |v|, |a|,
        |jerk|.
      velocity_violation, acceleration_violation, jerk_violation: (*batch,) relative excess of
        each certified maximum over its limit (peak / limit - 1), clipped at 0.
      max_violation: (*batch,) the largest of the three.
      feasible: (*batch,) bool, `max_violation == 0`: every limit holds for every t in [0, T].
      objective: (*batch,) the minimised objective in physical units (for the peak objectives
        the certified peak, without the tie-break term).
      history: (*batch, num_iters) the swarm's best-so-far fitness in physical units (empty for
        solver="exact").
      history_violation: (*batch, num_iters) the swarm's best-so-far relative violation.
    """

    coeffs: jax.Array
    peak_velocity: jax.Array
    peak_acceleration: jax.Array
    peak_jerk: jax.Array
    velocity_violation: jax.Array
    acceleration_violation: jax.Array
    jerk_violation: jax.Array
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

    Returns (primary, to_physical, secondary): primary(a, b) of the absolute hull rows `a`
    (R,) and a thunk `b` giving the (n + 1,) coefficients; secondary(b) the tie-break term
    (None for the integral objectives).
    """
    lay = _layout(n, pieces)
    gram_a = bz.gram_matrix(n)
    deriv = bz.derivative_matrix(n)
    gram_j = deriv.T @ bz.gram_matrix(n - 1) @ deriv
    # The rows of one kind are contiguous (acceleration, velocity, jerk; `_layout`).
    bounds = {k: np.flatnonzero(lay.kind == k)[[0, -1]] + (0, 1) for k in (0, 2)}

    def peak_of(a, which):
        lo, hi = bounds[which]
        return jnp.max(a[lo:hi])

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


def _swarm_tile(problems, key, index_offset, objective_data, *, degree, objective, num_particles,
                num_iters, subdivisions, method, tie_break, options):
    """The swarm's plans of a (B,) tile: coefficients (B, n + 1), history and its violation."""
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
            return user(b() * m.scale, prob, data)

        def to_physical(m):
            return jnp.ones_like(m.scale)

        secondary = None
    else:
        primary, to_physical, secondary = _objective_parts(objective, n, pieces)

        def objective_fn(a, b, m, prob, data):
            return primary(a, b)

    def fitness(z, args):
        # One particle: hull rows h = h0 + M z and coefficients b = bp + N z, each a sum over
        # the d free coordinates of (R,) vectors (`_bernstein._matvec`): a few elementwise
        # operations, whatever the degree and number of rows.
        m, prob, data = args
        a = jnp.abs(m.h0 + bz._matvec(null_hull, z))

        def b():
            return m.bp + bz._matvec(lay.null, z)

        f = objective_fn(a, b, m, prob, data)
        if secondary is not None and tie_break > 0:
            # Tie-break: among trajectories of (nearly) equal peak prefer the smallest RMS value.
            f = f + tie_break * secondary(b)
        # Relative violation max_r |h_r| / limit_r - 1, clipped at 0 (the limits of Eq. 40-41).
        ratio = jnp.max(a * m.inv_limit)
        violation = jnp.maximum(ratio - 1.0, 0.0)
        return f, violation

    radius = jnp.asarray(lay.z_radius, dtype)
    batch = problems.duration.shape[0]
    indices = index_offset + jnp.arange(batch, dtype=jnp.uint32)
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, indices)
    x0 = jnp.zeros((d,), dtype)

    def solve(k, m, prob, data):
        return minimize(
            fitness, -radius, radius, key=k, method=method, num_particles=num_particles,
            num_iters=num_iters, args=(m, prob, data), x0=x0, **dict(options),
        )

    if d == 0:
        # Degree 3: the boundary conditions fix the quintic; there is nothing to search.
        res = _fixed_result(
            fitness, jnp.zeros((batch, 0), dtype), (model, problems, objective_data), num_iters
        )
    else:
        res = jax.vmap(solve)(keys, model, problems, objective_data)
    # The swarm is not differentiated: its z is held fixed (README, "Derivatives").
    z = jax.lax.stop_gradient(res.x)
    b = model.bp + bz._matvec(lay.null, z)
    coeffs = b * model.scale[:, None]
    coeffs = coeffs.at[:, 0].set(problems.a0).at[:, -1].set(problems.a1)
    factor = jax.lax.stop_gradient(to_physical(model))[:, None]
    history = jax.lax.stop_gradient(res.history) * factor
    return coeffs, history, jax.lax.stop_gradient(res.history_violation)


def objective_value(problems, coeffs, cert, objective, objective_data):
    """(B,) objective of planned (B,) segments in physical units (peaks: the certified ones)."""
    n = coeffs.shape[-1] - 1
    if callable(objective):
        return jax.vmap(objective)(coeffs, problems, objective_data)
    if objective == "peak_acceleration":
        return cert.peak_acceleration
    if objective == "peak_jerk":
        return cert.peak_jerk
    gram = bz.gram_matrix(n)
    if objective == "acceleration_squared":  # integral of a^2 dt = T c'Gc
        return problems.duration * bz.quadratic_form(gram, coeffs)
    # jerk_squared: integral of (da/dtau / T)^2 T dtau = c'D'GDc / T
    deriv = bz.derivative_matrix(n)
    gram_j = deriv.T @ bz.gram_matrix(n - 1) @ deriv
    return bz.quadratic_form(gram_j, coeffs) / problems.duration


def _where_rows(take, a, b):
    return jnp.where(take.reshape(take.shape + (1,) * (a.ndim - 1)), a, b)


def _benign(problems: SegmentProblem, valid: jax.Array) -> SegmentProblem:
    """Invalid rows replaced by a zero move at unit limits (their plans are discarded)."""
    safe = dict(p0=0.0, v0=0.0, a0=0.0, p1=0.0, v1=0.0, a1=0.0, duration=1.0, vmax=1.0,
                amax=1.0, jmax=1.0)
    return SegmentProblem(*(jnp.where(valid, f, jnp.asarray(safe[name], f.dtype))
                            for name, f in zip(SegmentProblem._fields, problems, strict=True)))


class _Prepared(NamedTuple):
    """A (B,) tile after its first stage (`_tile_prepare`): the screen, the swarm's plan."""

    valid: jax.Array  # (B,) rows that passed the in-jit screen
    safe: SegmentProblem  # the problems, invalid rows replaced by a benign one
    plans: tuple  # (B, n + 1) coefficients per solver: the swarm's first, then the exact one
    history: jax.Array  # (B, num_iters) the swarm's best objective per iteration
    history_violation: jax.Array  # (B, num_iters)
    objective_data: Any  # what the objective reads (None for the boundary jerks' data)


@kn.backend_forms()
def _tile_prepare(problems, key, index_offset, objective_data, *, degree, objective, solver,
                  num_particles, num_iters, subdivisions, method, tie_break, options,
                  jerk_ends=False) -> _Prepared:  # fmt: skip
    """The first stage of a (B,) tile: the in-jit screen and, for the swarm's modes, the
    swarm's plan."""
    dtype = problems.duration.dtype
    valid = _valid_rows(problems)
    safe = _benign(problems, valid)
    batch = problems.duration.shape[0]
    plans = ()
    if solver in ("swarm", "swarm+exact"):
        coeffs, history, history_v = _swarm_tile(
            safe, key, index_offset, objective_data, degree=degree, objective=objective,
            num_particles=num_particles, num_iters=num_iters, subdivisions=subdivisions,
            method=method, tie_break=tie_break, options=options,
        )
        plans = (coeffs,)
    else:
        history = jnp.zeros((batch, 0), dtype)
        history_v = jnp.zeros((batch, 0), dtype)
    if jerk_ends:  # the boundary jerks are the exact stage's data (`_tile_exact`)
        objective_data = None
    return _Prepared(valid, safe, plans, history, history_v, objective_data)


@kn.backend_forms()
def _tile_exact(problems, jerk_data, *, degree, objective, tie_break, margin, exact,
                jerk_ends=False) -> jax.Array:  # fmt: skip
    """The exact solve of a (B,) tile in one trace (`_candidates`); on concrete arrays it runs
    as three stages, `_tile_exact_grid`, `_tile_exact_rounds` and `_tile_exact_coefficients`,
    which need nothing of the swarm's (`_through_stages`). Those that take the problems screen
    the rows themselves (a few elementwise operations, the same values as `_tile_prepare`'s).
    With `jerk_ends`, `jerk_data` is {"j0": (B,), "j1": (B,)}."""
    safe, jerks = _exact_rows(problems, jerk_data, jerk_ends)
    return exact_coeffs(safe, degree=degree, objective=objective, tie_break=tie_break,
                        margin=margin, settings=exact, jerks=jerks)  # fmt: skip


def _exact_rows(problems, jerk_data, jerk_ends: bool):
    """The rows the exact solve plans (invalid ones benign) and their end jerks, or None."""
    valid = _valid_rows(problems)
    safe = _benign(problems, valid)
    jerks = None
    if jerk_ends:
        # Invalid rows plan a benign problem; their end jerks become 0 with it.
        jerks = tuple(jnp.where(valid, jerk_data[k], 0.0) for k in ("j0", "j1"))
    return safe, jerks


@kn.backend_forms()
def _tile_exact_grid(problems, jerk_data, *, degree, objective, tie_break, margin, exact,
                     jerk_ends=False) -> tuple:  # fmt: skip
    """`_tile_exact` up to the end of the grid stage (`_exact.exact_grid`): a stage of the
    tile programme on concrete arrays."""
    safe, jerks = _exact_rows(problems, jerk_data, jerk_ends)
    return exact_grid(safe, degree=degree, objective=objective, tie_break=tie_break,
                      margin=margin, settings=exact, jerks=jerks)  # fmt: skip


@kn.backend_forms()
def _tile_exact_rounds(grid, *, degree, exact, jerk_ends=False):
    """`_tile_exact`'s exchange rounds from `_tile_exact_grid`'s output (`_exact.exact_rounds`):
    the solve's x."""
    return exact_rounds(grid, degree=degree, settings=exact, jerk_ends=jerk_ends)


@kn.backend_forms()
def _tile_exact_coefficients(problems, jerk_data, grid, x, *, degree, jerk_ends=False):
    """The rest of `_tile_exact`: the plans' coefficients from the rounds' x
    (`_exact.exact_coefficients`)."""
    safe, jerks = _exact_rows(problems, jerk_data, jerk_ends)
    return exact_coefficients(safe, grid, x, degree=degree, jerks=jerks)


@kn.backend_forms()
def _tile_choose(prep: _Prepared, *, objective) -> SegmentPlan:
    """The last stage of a (B,) tile: every candidate certified, the best by Deb's rules."""
    safe, plans, objective_data = prep.safe, prep.plans, prep.objective_data
    batch = safe.duration.shape[0]
    # One certificate call for every candidate (side by side on the batch axis).
    count = len(plans)
    both = SegmentProblem(*(jnp.concatenate([f] * count) for f in safe))
    stacked = jnp.concatenate(plans, axis=0)
    cert_all = _certificate.certify(both, stacked)
    data_all = jax.tree_util.tree_map(lambda x: jnp.concatenate([x] * count), objective_data)
    obj_all = objective_value(both, stacked, cert_all, objective, data_all)
    best = None
    for i in range(count):
        rows = slice(i * batch, (i + 1) * batch)
        cand = jax.tree_util.tree_map(lambda x, r=rows: x[r], (stacked, cert_all, obj_all))
        if best is None:
            best = cand
        else:
            f_new = jax.lax.stop_gradient(cand[2])
            f_old = jax.lax.stop_gradient(best[2])
            take = deb_better(f_new, cand[1].max_violation, f_old, best[1].max_violation)
            best = jax.tree_util.tree_map(functools.partial(_where_rows, take), cand, best)
    coeffs, cert, obj = best
    plan = SegmentPlan(
        coeffs=coeffs,
        **cert._asdict(),  # the certificate's fields, by name
        objective=obj,
        history=prep.history,
        history_violation=prep.history_violation,
    )
    return _sanitised(plan, prep.valid)


# The statics each stage takes (`_stage_static`): a stage is compiled again only when one of
# its own statics changes (the exact solve's stages serve the exact mode and the default
# pipeline alike, and every swarm budget).
_PREPARE_STATIC = ("degree", "objective", "solver", "num_particles", "num_iters",
                   "subdivisions", "method", "tie_break", "options", "jerk_ends")  # fmt: skip
_EXACT_STATIC = ("degree", "objective", "tie_break", "margin", "exact", "jerk_ends")
_ROUNDS_STATIC = ("degree", "exact", "jerk_ends")
_COEFFICIENTS_STATIC = ("degree", "jerk_ends")
_CHOOSE_STATIC = ("objective",)


def _stage_static(names: tuple, static: dict) -> dict:
    return {k: static[k] for k in names if k in static}


def _through_stages(prepare, exact, choose, args, solver: str, jerk_ends: bool):
    """A tile's plans from its stages: `prepare(*args)`, `exact(problems, jerk_data)` and
    `choose(prepared)`. The one wiring of the stages, for the tile traced as one programme
    (`_plan_tile`), for the compiled stages (`_StagedTile`) and for lowering those on abstract
    arguments (`_StagedTile.compile`). The exact solve goes first: it depends on the tile's
    arguments alone, so it is dispatched (and compiled) while the swarm's stage is traced."""
    problems, _, _, objective_data = args
    plan = None
    if solver in ("exact", "swarm+exact"):
        plan = exact(problems, objective_data if jerk_ends else None)
    prep = prepare(*args)
    if plan is not None:
        prep = prep._replace(plans=(*prep.plans, plan))
    return choose(prep)


def _candidates(problems, key, index_offset, objective_data, **static) -> _Prepared:
    """The candidate plans of one (B,) tile, one per solver of `solver`, traced in the
    caller's programme (`_plan_tile`; bench/swarm_budget.py certifies them one by one to count
    Deb's choices)."""
    return _through_stages(
        functools.partial(_tile_prepare, **_stage_static(_PREPARE_STATIC, static)),
        functools.partial(_tile_exact, **_stage_static(_EXACT_STATIC, static)),
        lambda prep: prep,
        (problems, key, index_offset, objective_data),
        static["solver"], static.get("jerk_ends", False),
    )  # fmt: skip


def _plan_tile(problems: SegmentProblem, key: jax.Array, index_offset: jax.Array,
               objective_data: Any, **static) -> SegmentPlan:  # fmt: skip
    """Plans of one (B,) tile: the solver's candidates, certified, the best by Deb's rules (the
    stages in one trace: inside a caller's transformation, `_plan_flat_impl`).

    With `jerk_ends` the per-segment data is {"j0": (B,), "j1": (B,)}: the boundary jerks the
    exact solve meets (`plan_segments(boundary_jerk=...)`)."""
    prep = _candidates(problems, key, index_offset, objective_data, **static)
    return _tile_choose(prep, objective=static["objective"])


_STATIC = (
    "degree",
    "objective",
    "solver",
    "num_particles",
    "num_iters",
    "subdivisions",
    "method",
    "tie_break",
    "margin",
    "exact",
    "options",
    "jerk_ends",
)


def _plan_flat_impl(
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


# On the CPU backend every tile programme compiles with YNNPACK's fusions off
# (`_YNN_OFF`, where this jaxlib has the option: `_ynn_off`). XLA:CPU (jaxlib 0.10) hands the
# reductions over short leading axes that fill the exact solver (sums of products over ~10
# slots or coefficients, batch-minor) to YNNPACK, which runs them several times slower than
# XLA's own loops: the Newton step's 10 x 10 Hessian of 64 segments, a sum over 10 slots, took
# 298 against 8.5 us (float32, a check run). With them off and the CPU forms
# (`_kernels.cpu_forms`) the exact mode planned 4,096 segments 1.5x faster than with the CPU
# forms alone, and those 1.3x faster than the plain programme (interleaved calls in one
# process, check runs; the committed figures are in bench/results/core_speed.md). The plans
# differ from the plain programme's at the rounding (README, "Throughput, compilation and
# memory").
#
# XLA:CPU runs the swarm's fitness faster with its legacy emitters than with the newer
# fusion emitters, and the exact solve slower (profiling runs, tile of 512, float32, 2-core
# CPU, not committed benchmarks: swarm of 16 x 50, 110 against 124 ms; exact 165 against 139
# ms). On the CPU the tile programme of solver="swarm" is compiled with the legacy ones;
# "swarm+exact" (a small swarm) and "exact" use the fusion emitters in tiles of more than
# `_QUICK_TILE` segments (below). The plain programme, without options and without the CPU
# forms, is what other backends compile; a caller's own `jax.jit` on the CPU traces the CPU
# forms (`_plan_tile` decides by the backend) and compiles with the caller's options (XLA
# takes compiler options at the top level only: `cpu_compiler_options`); all give the same
# plans to rounding
# (tests/test_segment.py::test_batch_shapes_jit_and_no_retrace compares the two, and
# tests/test_core.py the exact solve's under jit, vmap and scan).
#
# The tiles of up to `_QUICK_TILE` segments (a single segment, and a batch of up to 32 on two
# cores) compile with the legacy emitters in every solver mode (`set_quick_compile_tile`), as
# does the swarm alone in every tile; both with LLVM at -O1 instead of XLA:CPU's default -O3.
# -O1 there plans the same bits at the default degree (`bench/bitwise.py`: `bitwise_quick_o1`,
# `bitwise_swarm_o1`) and the same to another programme's rounding at degree 12
# (`bitwise_quick_o1_deg12`: float32 peaks 3.6e-6 apart, float64 8e-15); it shortens the
# quick tiles' first call (`bench/results/core_speed_c01b47f.md`: 6.5 and 7.2 s against 8.2
# and 9.0 s) and runs the swarm alone faster (`bench/results/core_speed.md`: 18,283 against
# 11,811 segments/s). The fusion emitters' tiles keep the default: there -O1 changes the bits
# and runs slower (`bench/cpu_options.py`), and so does -O0 with the legacy emitters (979 of
# 1,000 float32 rows in tiles of 8, peaks up to 2.9e-5 apart, 2 verdicts, a check run).
_LEGACY_CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False, "xla_backend_optimization_level": 1}
_YNN_OFF = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def _ynn_off() -> dict:
    """`_YNN_OFF` where this jaxlib's CPU compiler takes the option, else {} (one trivial
    compilation, once per process)."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=_YNN_OFF).lower(np.float32(0)).compile()
    except Exception:  # a jaxlib without YNNPACK fusions, or with the option renamed
        return {}
    return dict(_YNN_OFF)


_QUICK_TILE = 8


def set_quick_compile_tile(max_tile: int) -> int:
    """Compile the tile programmes of up to `max_tile` segments for a quick first call on the
    CPU; returns the previous setting (default 8; 0: none).

    A small batch's first call is mostly XLA's compilation of its tile programme. With
    XLA:CPU's legacy emitters it compiles a sixth to a third faster (10 segments, fresh
    processes: 7.5 against 8.8 s, half the peak memory; `python bench/quick_compile.py` on
    1857b26), and its calls of a few segments ran about as fast (one segment 1.67 against 1.69
    ms, 10 segments 14.1 against 15.9 ms, 32 segments 22.3 against 18.6 ms there); from a tile
    of 64 segments the fusion emitters' faster calls win (a check run: 56 against 36 ms per
    call, compile 7.8 against 11.6 s). So by default the tiles of 1 and 8 segments
    (`default_tile`: one segment, and batches of up to 32 on two cores) compile with the
    legacy emitters, and larger tiles with the fusion emitters (solver="swarm" uses the legacy
    ones in every tile). Every CPU tile programme traces the same kernel forms
    (`_kernels.cpu_forms`) and compiles with YNNPACK's fusions off (`_cpu_options`), so the
    emitters are the only difference. The measured trade, on a 2-core CPU at the defaults, is
    in README ("Throughput, compilation and memory"). A process that plans many small batches
    can set 0 to trade a slower first call for faster calls.

    The quick tiles also compile with LLVM at -O1 (`_LEGACY_CPU_OPTIONS`; the same bits at the
    default degree): on c01b47f a first call of 10 segments took 3.6 s against 7.0 s without
    the quick tiles (`python bench/quick_compile.py`).

    Plans of one tile size are the same with either emitters to the rounding of another
    programme: on 1,000 problems in tiles of 8 the verdicts were the same and the certified
    peaks agreed to 3.7e-7 (float32) and 1.3e-12 (float64) (quick_compile on 1857b26); the
    tiles of 8 (legacy) and 64 (fusion) gave the same coefficients on 1,000 problems in both
    dtypes (`python bench/tile_agreement.py`, on 6b14575). Only the CPU backend's tile
    programmes are affected; inside a caller's `jax.jit` the caller's compiler options apply.

    >>> previous = set_quick_compile_tile(0)
    >>> previous, set_quick_compile_tile(previous)
    (8, 0)
    """
    global _QUICK_TILE
    if isinstance(max_tile, bool) or not isinstance(max_tile, (int, np.integer)) or max_tile < 0:
        raise ValueError(f"max_tile must be an integer >= 0, got {max_tile!r}")
    previous, _QUICK_TILE = _QUICK_TILE, int(max_tile)
    return previous


_TILE_STATIC = ("tile", *_STATIC)
_plan_flat_traced = jax.jit(_plan_flat_impl, static_argnames=_TILE_STATIC)

# A tile programme on concrete arrays is five compiled programmes, one per stage (`_Stage`):
# the exact solve's grid stage, its exchange rounds and its coefficients (`_exact.exact_grid`,
# `exact_rounds`, `exact_coefficients`), the screen and the swarm (`_tile_prepare`), and the
# choice (`_tile_choose`). At their first
# call each is lowered (traced) in turn and compiled in a thread of its own from then on
# (`_StagedTile.compile`): XLA compiles a programme mostly on one core, so the others compile
# while the largest, the rounds, does. At run time the exact and the swarm's stages of a tile
# are dispatched without waiting for each other (README). Every value that crosses a stage
# boundary is an array the one programme computed as well, so the plans are the same bits
# (bench/bitwise.py; the measurements are in README, "Throughput, compilation and memory").
_STAGES = (_tile_prepare, _tile_exact_grid, _tile_exact_rounds, _tile_exact_coefficients,
           _tile_choose)  # fmt: skip
_STAGE_STATIC = (_PREPARE_STATIC, _EXACT_STATIC, _ROUNDS_STATIC, _COEFFICIENTS_STATIC,
                 _CHOOSE_STATIC)  # fmt: skip


@functools.cache
def _stage_jit(stage: int, options: tuple | None):
    """Stage `stage`'s jitted function, compiled with `options` (sorted (name, value) pairs;
    None: the backend's defaults)."""
    kw = {} if options is None else {"compiler_options": dict(options)}
    return jax.jit(_STAGES[stage], static_argnames=_STAGE_STATIC[stage], **kw)


class _Stage(NamedTuple):
    """One stage's call: a jitted function and the statics it is called with."""

    fn: Callable
    static: dict

    def __call__(self, *args):
        return self.fn(*args, **self.static)

    def lower(self, *args):
        return self.fn.lower(*args, **self.static)


class _StagedTile(NamedTuple):
    """A tile programme on concrete arrays: its stages' calls, wired by `_through_stages`."""

    stages: list  # `_STAGES`' calls; each a `_Stage` or a loaded `_aot` programme
    solver: str
    jerk_ends: bool

    def __call__(self, *args):
        return self.wired(lambda i, *a: self.stages[i](*a), args)

    def wired(self, call, args):
        """`_through_stages` with stage i run as `call(i, *its arguments)` (0: prepare, 1-3:
        the exact solve's grid stage, its rounds and its coefficients, 4: choose)."""
        def exact(problems, data):
            grid = call(1, problems, data)
            return call(3, problems, data, grid, call(2, grid))

        return _through_stages(functools.partial(call, 0), exact, functools.partial(call, 4),
                               args, self.solver, self.jerk_ends)  # fmt: skip

    def compile(self, args) -> None:
        """Compile the stages for `args` (their jits keep what they compiled): each is lowered
        (traced) in this thread, on the abstract outputs of the stages before it, and compiled
        in a thread of its own from then on, so that the others are traced and compiled while
        the exact stage, the largest, compiles."""
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(len(_STAGES), thread_name_prefix="jaxqpso-compile") as pool:
            compiling = []

            def lower(i, *a):
                low = self.stages[i].lower(*a)
                compiling.append(pool.submit(low.compile))
                return low.out_info  # the outputs' shapes and dtypes

            self.wired(lower, args)
            for done in compiling:
                done.result()


def _staged_tile(options: dict | None, args: tuple, tile: int, static: dict) -> _StagedTile:
    """The stages of the tile programme for `args` and `static`, compiled with `options`;
    stages exported by an earlier process are loaded where the CLI keeps them (`_aot`)."""
    from jaxqpso import _aot

    opts = None if options is None else tuple(sorted(options.items()))
    stages = [_Stage(_stage_jit(i, opts), _stage_static(_STAGE_STATIC[i], static))
              for i in range(len(_STAGES))]  # fmt: skip
    tiled = _StagedTile(stages, static["solver"], static.get("jerk_ends", False))
    if not _aot.active():
        return tiled

    def stage(i, *a):
        call = _aot.tile_call(_STAGES[i], options, a, tile, stages[i].static)
        if call is not None:
            stages[i] = call
        return stages[i].lower(*a).out_info  # the next stage's arguments, abstract

    tiled.wired(stage, args)
    return tiled


def cpu_compiler_options() -> dict:
    """XLA compiler options for a caller's own `jax.jit` of code that plans on the CPU:
    YNNPACK's fusions off, as in this package's CPU tile programmes (where this jaxlib has the
    option; {} otherwise, and on other backends).

    Inside a caller's `jax.jit` (or `jax.grad`, `jax.vmap`) the planner compiles as part of
    the caller's programme, which XLA compiles with the caller's options only (the planner
    traces the kernels' CPU forms there itself, `_kernels.backend_forms`). With these, 1,000
    float64 plans inside a jit took 0.248 s and their gradient 0.504 s, against 0.425 and
    0.612 s without the options and the CPU forms in an earlier run (2-core CPU, jaxlib 0.10;
    README, "Throughput, compilation and memory"):

    >>> import jax
    >>> options = cpu_compiler_options()
    >>> planned = jax.jit(lambda p, k: plan_segments(p, key=k), compiler_options=options)
    """
    return dict(_ynn_off()) if jax.default_backend() == "cpu" else {}


def _cpu_options(solver: str, tile: int) -> dict:
    """Compiler options of a tile programme on the CPU backend: YNNPACK's fusions off
    (`_ynn_off`), and for the swarm and the quick tiles the legacy emitters with LLVM at -O1
    (`_LEGACY_CPU_OPTIONS`)."""
    legacy = solver == "swarm" or tile <= _QUICK_TILE
    return {**_ynn_off(), **(_LEGACY_CPU_OPTIONS if legacy else {})}


def _trace_context():
    """The configuration a jitted call is keyed on in this thread (None where unknown)."""
    try:
        from jax._src import config as _config

        return _config.trace_context()
    except Exception:  # a JAX without it: tiles run in the calling thread
        return None


_WARM: set = set()  # tile programmes this process has compiled (`_signature`)


def _signature(args, options, tile: int, static: dict):
    """What a tile programme is compiled for: its options, statics and argument types."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = tuple((x.shape, str(x.dtype), getattr(x, "weak_type", False)) for x in leaves)
    opts = None if options is None else tuple(sorted(options.items()))
    return (opts, jax.default_backend(), tile, tuple(sorted(static.items())), tree, avals)


def _tile_workers(count: int) -> int:
    """Threads that run the tiles of one call on the CPU: one per core, at most one per tile.

    One tile programme keeps about one core busy (its kernels are small and sequential), so
    the tiles of a call run side by side, one thread per core. Each tile is the same compiled
    programme on its own rows, so the plans do not depend on the threads (bitwise).
    """
    return max(1, min(count, _cpu_cores()))


def _plan_flat(problems, key, index_offset, objective_data, *, tile, **static):
    """Plan (B,) segments, B a multiple of `tile`.

    Called with concrete arrays, each tile is one call of the compiled tile programme (its
    stages, `_StagedTile`, compiled side by side at the first call), so one programme per
    tile size serves every batch size. On the CPU the tiles run in `_tile_workers` threads (on
    other backends they are dispatched asynchronously in turn).
    Inside a caller's transformation (jit, vmap, grad) the tiles run as a `lax.map`.

    The tile programmes contain no custom calls (the small solves are plain `jnp`,
    `_kernels.solve_small`): an earlier batched LAPACK LU waited on XLA:CPU's intra-op pool
    from inside a kernel, and two tiles run side by side could deadlock on it (seen in float64
    at 1,000 segments). tests/test_core.py runs float64 tiles in threads and compares them with
    tiles run in turn.
    """
    leaves = jax.tree_util.tree_leaves((problems, key, index_offset, objective_data))
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        offset = jnp.asarray(index_offset, jnp.uint32)
        return _plan_flat_traced(problems, key, offset, objective_data, tile=tile, **static)
    cpu = jax.default_backend() == "cpu"
    options = _cpu_options(static["solver"], tile) if cpu else None
    batch = problems.duration.shape[0]
    if cpu and batch != tile and len(jax.local_devices()) == 1:
        # The tiles' rows are sliced on the host: slicing a jax array is one dispatched
        # operation per field and tile (~0.1 ms each in a profiler trace; the gain of the views
        # was not measured on its own), a NumPy view of a CPU array costs nothing, and
        # the tile programme receives the same values on the same (only) device. Weakly typed
        # leaves stay jax arrays (as NumPy arrays they would be traced as strongly typed).
        # With several CPU devices (a shard planned where it lies, `_chunked.plan_sharded`)
        # the rows stay on their device.
        def host(x):
            return x if getattr(x, "weak_type", False) else np.asarray(x)

        problems, objective_data = jax.tree_util.tree_map(host, (problems, objective_data))

    def tile_args(start):
        if isinstance(index_offset, (int, np.integer)):
            offset = np.uint32((int(index_offset) + start) % 2**32)
        else:
            offset = jnp.asarray(index_offset, jnp.uint32) + jnp.uint32(start)
        if batch == tile:
            return problems, key, offset, objective_data
        rows = slice(start, start + tile)
        return (
            SegmentProblem(*(f[rows] for f in problems)), key, offset,
            jax.tree_util.tree_map(lambda x, r=rows: x[r], objective_data),
        )

    first = tile_args(0)
    call = _staged_tile(options, first, tile, static)
    signature = _signature(first, options, tile, static)
    if signature not in _WARM:
        call.compile(first)
        _WARM.add(signature)
    starts = list(range(0, batch, tile))
    workers = _tile_workers(len(starts)) if cpu else 1
    context = _trace_context() if workers > 1 else None
    if context is None:
        parts = [call(*(first if s == 0 else tile_args(s))) for s in starts]
    else:
        from concurrent.futures import ThreadPoolExecutor

        def run(start):
            # A thread keyed differently (a caller's thread-local configuration) would trace
            # again under other settings: such a tile runs in the calling thread instead.
            if _trace_context() != context:
                return None
            return jax.block_until_ready(call(*tile_args(start)))

        with ThreadPoolExecutor(workers, thread_name_prefix="jaxqpso-tile") as pool:
            done = list(pool.map(run, starts))
        parts = [call(*tile_args(s)) if r is None else r
                 for s, r in zip(starts, done, strict=True)]  # fmt: skip
    return _join_rows(parts)


_JOIN_GROUP = 64


def _join_rows(parts: list):
    """Pytrees of arrays with leading row axes (the tiles' plans), joined along the rows.

    In groups of `_JOIN_GROUP`, then the groups: XLA:CPU compiles one concatenation of many
    operands in a time that grows faster than their count (1,250 operands 3.1 s, 2,500 15 s,
    per field, a check run). 20,000 segments at `tile=8` spent 33 s of a 65.5 s first call
    there, and 10,000 at `tile=1` were still compiling it after four minutes (check runs).
    Concatenation is exact: the same arrays as one call, and groups of equal size share one
    compiled programme.
    """
    def join(group):
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, axis=0), *group)

    while len(parts) > 1:
        parts = [join(parts[i : i + _JOIN_GROUP]) for i in range(0, len(parts), _JOIN_GROUP)]
    return parts[0]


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

    out = {name: clean(getattr(plan, name), inf) for name in plan._fields
           if name not in ("coeffs", "feasible")}
    out["coeffs"] = clean(plan.coeffs, 0.0)
    out["feasible"] = plan.feasible & valid & (out["max_violation"] <= 0)
    return SegmentPlan(**out)


def default_solver(objective: str | Callable = "peak_acceleration") -> str:
    """The solver `plan_segments` uses when `solver` is None.

    >>> default_solver(), default_solver("jerk_squared")
    ('swarm+exact', 'swarm')
    """
    return "swarm+exact" if _is_peak(objective) else "swarm"


def _is_peak(objective) -> bool:
    return not callable(objective) and objective in PEAK_OBJECTIVES


# The swarm's budget beside the exact solver, particles x iterations (README, "Solvers";
# bench/results/swarm_budget.md). Its plan is a second candidate, kept for ~3 % of mixed
# problems, and which it keeps hardly changed with the budget (323-327 of 10,240 from 2 x 1
# to 16 x 8, the same 23 rescues); at 8 x 1 all of them are its first particle's, at z = 0.
# What the budget costs does change: 16 x 8 made the default 1.5x slower than the exact
# mode; the smallest cost what a near-empty swarm does (2 x 1 the same), likely mostly the
# certificate of its plan. 8 particles is the smallest power-of-two swarm in which IQPSO's
# natural selection (Section 2.3) moves a particle (round(0.1 P) >= 1); one iteration keeps
# one step of it.
SWARM_PARTICLES_WITH_EXACT = 8
SWARM_ITERS_WITH_EXACT = 1
# Particles and iterations per solver when `plan_segments` is given None (the exact solver
# alone has no swarm).
_SWARM_BUDGET = {
    "swarm+exact": (SWARM_PARTICLES_WITH_EXACT, SWARM_ITERS_WITH_EXACT),
    "exact": (0, 0),
    "swarm": (16, 50),
}


def default_num_iters(
    objective: str | Callable = "peak_acceleration", solver: str | None = None
) -> int:
    """The swarm iterations `plan_segments` runs when `num_iters` is None.

    Beside the exact solver (solver="swarm+exact") the swarm is the paper's pipeline kept as a
    second candidate, and the exact plan does not start from it (a dual method starts from a
    dual-feasible basis). Which plans the swarm adds hardly changed with its budget (2 x 1 to
    16 x 8, bench/swarm_budget.py), what it costs did, so it gets a small one: 8 particles x 1
    iteration. Alone it gets 16 x 50.

    >>> default_num_iters(), default_num_iters("jerk_squared"), default_num_iters(solver="exact")
    (1, 50, 0)
    """
    solver = default_solver(objective) if solver is None else solver
    return _SWARM_BUDGET[solver][1]


def default_num_particles(
    objective: str | Callable = "peak_acceleration", solver: str | None = None
) -> int:
    """The swarm size `plan_segments` uses when `num_particles` is None: 8 beside the exact
    solver, 16 alone (`default_num_iters`); the exact solver alone has no swarm (0).

    >>> default_num_particles(), default_num_particles("jerk_squared")
    (8, 16)
    >>> default_num_particles(solver="exact")
    0
    """
    solver = default_solver(objective) if solver is None else solver
    return _SWARM_BUDGET[solver][0]


MAX_TILE = 512


# Relative time of one call of the tile programme of 8, 64 and 512 segments on the CPU (float32,
# defaults, 2-core CPU, one thread per tile): about 12, 25-30 and 170-185 ms per round of
# calls when they were set. On the CPU tile programmes of 6a3bddc (bench/results/tile_choice.md):
# about 11, 16-26 and 80-150 ms; the costs pick the faster tile, or one within 11 % of it
# (48 segments: tiles of 8 20.7 against 23.0 ms in one of 64), at every batch measured.
_TILE_COST = {8: 1.0, 64: 2.5, 512: 15.0}


def _cpu_cores() -> int:
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, cores or 1)


def default_tile(batch: int, workers: int | None = None) -> int:
    """Segments per compiled tile for a batch: 1 for one segment, else 8, 64 or 512.

    On the CPU the tiles of a call run side by side, one thread per core (`workers`, default
    the cores this process may use; `_tile_workers`), so the tile is the one whose calls take
    least time in all: rounds of `workers` tile calls, each round costing what one call of that
    tile programme costs (`_TILE_COST`, measured; ties go to the larger tile). Small tiles keep
    every core busy on small batches, the tile of 512 plans most segments per core-second
    (float32, 4,096 segments, 2-core CPU: 3.0k segments/s at tile 128, 3.8k at 512, 3.2k at
    2,048). On two cores: 2-32 segments in tiles of 8 (16 segments: 10.8 against 27.1 ms in
    one tile of 64; 32 segments: 17.4 against 30.5 ms), 33-640 in tiles of 64 (64 segments:
    16.3 against 32.2 ms in tiles of 8; 512 segments: 74.9 against 79.7 ms in one tile of
    512; at 48 segments the tiles of 8 were faster, 20.7 against 23.0 ms), more in tiles of
    512 (1,024: 79.3 against 161.4 ms in tiles of 64; `python bench/tile_choice.py`,
    `bench/results/tile_choice.md`, on the CPU tile programmes of 6a3bddc). The tiles of 1
    and 8 compile quick on the CPU (`set_quick_compile_tile`). On other backends, whose tiles
    run in turn, and with `workers=0`, the smallest of 8, 64 and 512 that holds the batch.

    A call of one segment is mostly the fixed cost of the programme's loop trips, and a
    programme of one row runs them faster than one of two rows (likely as XLA can drop a
    batch axis of size 1; not examined further): 3.41 against 5.25 ms per call in a tile of 2,
    float32, 2-core CPU (`bench/results/core_speed.md`). Four sizes only, so a session that
    plans batches of many sizes compiles at most four tile programmes per setting. Plans are
    bitwise the same for one tile size and agree to rounding across sizes (README,
    "Guarantees").

    >>> [default_tile(n, workers=2) for n in (1, 2, 32, 33, 640, 641, 10_000)]
    [1, 8, 8, 64, 64, 512, 512]
    >>> default_tile(100, workers=0)
    512
    """
    if batch <= 1:
        return 1
    if workers is None:
        workers = _cpu_cores() if jax.default_backend() == "cpu" else 0
    if workers <= 0:
        for tile in (8, 64):
            if batch <= tile:
                return tile
        return MAX_TILE

    def cost(tile):
        tiles = -(-batch // tile)
        return -(-tiles // workers) * _TILE_COST[tile]  # rounds of calls times their cost

    return min((8, 64, MAX_TILE), key=lambda tile: (cost(tile), -tile))


def plan_segments(
    problems: SegmentProblem,
    *,
    key: jax.Array,
    degree: int = DEFAULT_DEGREE,
    objective: str | Callable = "peak_acceleration",
    solver: str | None = None,
    num_particles: int | None = None,
    num_iters: int | None = None,
    subdivisions: int = 4,
    method: str = "iqpso",
    tie_break: float = 1e-5,
    margin: float = MARGIN,
    exact: ExchangeSettings = DEFAULT_EXACT,
    index_offset: int = 0,
    objective_data: Any = None,
    check: bool = True,
    tile: int | None = None,
    boundary_jerk: Any = None,
    **options,
) -> SegmentPlan:
    """Plan a batch of segments in one compiled call (paper, Eq. 36-44).

    Each segment takes a joint from {p0, v0, a0} to {p1, v1, a1} in `duration`, with the
    acceleration a degree-`degree` Bernstein polynomial, minimising `objective` subject to
    |v| <= vmax, |a| <= amax and |jerk| <= jmax for every t in [0, T]. A segment with no
    feasible plan gets the plan of smallest relative violation found, with `feasible=False`.

    Args:
      problems: SegmentProblem with any batch shape (*batch,); scalars broadcast.
      key: a PRNG key for the swarm. Segment i (in C order over the batch) uses
        `fold_in(key, index_offset + i)`, so a plan depends only on its problem, the key and
        its index. The exact solver uses no randomness.
      degree: Bernstein degree n >= 4 of the acceleration (n - 3 free coefficients). Default 10:
        the lowest degree whose optimum is within 10 % of the best any jerk-limited profile can
        do at the median (8.7 %; degree 8: 13.8 %, 12: 6.4 %), README.
      objective: "peak_acceleration" (the paper's Eq. 36, default), "peak_jerk",
        "acceleration_squared" (integral of a^2 dt), "jerk_squared" (integral of jerk^2 dt), or
        a JAX function `f(coeffs, problem, data) -> scalar` of one segment's (n + 1,)
        coefficients, its scalar SegmentProblem and its slice of `objective_data`.
      solver: "swarm+exact", "exact" (peak objectives only) or "swarm"; None picks
        `default_solver(objective)` (module docstring).
      num_particles, num_iters: the swarm's size and iterations; None picks
        `default_num_particles(objective, solver)` (8 beside the exact solver, 16 alone) and
        `default_num_iters(objective, solver)` (1 beside it, 50 alone).
      subdivisions: sub-intervals on which the swarm's fitness takes convex-hull bounds.
      method: swarm method passed to `jaxqpso.minimize` ("iqpso", "qpso" or "pso").
      tie_break: weight of the secondary term. The exact solver minimises the peak plus
        tie_break times the other peak (peak jerk for "peak_acceleration", peak acceleration
        for "peak_jerk", in normalised units), the swarm adds tie_break times the RMS value;
        many trajectories share the optimal peak (the paper's Table 1 case) and this picks a
        smooth one. 0 disables it.
      margin: relative shrink of the limits inside the exact solve, so that its last
        continuous-time error lies inside them and the certificate proves the plan (`_exact`).
      exact: `ExchangeSettings` of the exact solver.
      index_offset: index of the first segment, for chunked planning.
      objective_data: optional pytree with leading axes (*batch,) passed to a callable objective.
      check: validate concrete inputs first (`ValueError` naming field and index).
      boundary_jerk: optional (j0, j1), each broadcast to (*batch,): the jerk at t = 0 and
        t = T, met exactly (for jerk-continuous paths, `plan_path(jerk_continuous=True)`). It
        needs the exact solver (`solver="exact"`, the default when given) and degree >= 6;
        None (default) leaves the end jerks free. All rows of a call have them or none: the
        two conditions remove two free coefficients, a different compiled programme.
      tile: segments per compiled tile (static); None picks `default_tile(batch)`. The batch is
        padded to whole tiles and planned tile after tile. Within one tile size plans are
        bitwise the same in any batch size, chunking (`plan_segments_chunked`) or sharding;
        across tile sizes XLA may vectorise differently: in float32 the certified peaks agree
        to 5e-3 and a row within 1e-4 of a limit can flip feasibility (tests/test_core.py).
      **options: passed to the swarm method (see `jaxqpso.iqpso`).

    Returns:
      SegmentPlan with batch shape (*batch,).

    Derivatives: `jax.grad` (tested) and forward mode of the plan with respect to the problem
    data go
    through the exact solve by implicit differentiation (`_exact`); the swarm's plan is
    differentiated with its free coefficients held fixed.

    >>> import jax
    >>> from jaxqpso import SegmentProblem, plan_segments
    >>> table1 = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 6.0, 800.0, 400.0, 200.0)
    >>> plan = plan_segments(table1, key=jax.random.key(0))
    >>> bool(plan.feasible), round(float(plan.peak_acceleration))
    (True, 350)
    """
    if solver is None:
        solver = "exact" if boundary_jerk is not None else default_solver(objective)
    if boundary_jerk is not None:
        if solver != "exact":
            raise ValueError(f"boundary_jerk needs solver='exact', got solver={solver!r}")
        if objective_data is not None:
            raise ValueError("boundary_jerk and objective_data cannot be combined")
        if degree < 6:
            raise ValueError(f"boundary_jerk needs degree >= 6, got {degree}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if "exact" in solver and not _is_peak(objective):
        raise ValueError(
            f"solver={solver!r} needs a peak objective {PEAK_OBJECTIVES}; the integral and "
            f"custom objectives are solved by solver='swarm', got objective={objective!r}"
        )
    if not callable(objective) and objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES} or a callable, got {objective!r}")
    if num_iters is None:
        num_iters = default_num_iters(objective, solver)
    if num_particles is None:
        num_particles = default_num_particles(objective, solver)
    if degree < 4 and "exact" in solver:
        raise ValueError(f"degree must be >= 4 for solver={solver!r}, got {degree}")
    if degree < 3:
        raise ValueError(f"degree must be >= 3, got {degree}")
    if subdivisions < 1:
        raise ValueError(f"subdivisions must be >= 1, got {subdivisions}")
    if not 0.0 <= margin < 0.1:
        raise ValueError(f"margin must lie in [0, 0.1), got {margin}")
    if "swarm" in solver and num_iters < 1:
        raise ValueError(f"num_iters must be >= 1 for solver={solver!r}, got {num_iters}")
    from jaxqpso import _chunked

    sharding = _chunked.batch_sharding(SegmentProblem(*problems))
    if check and sharding is not None and _chunked.spans_processes(SegmentProblem(*problems)):
        # A global batch over several processes: each process checks its own rows.
        _chunked.check_local_shards(SegmentProblem(*problems))
    elif check:
        from jaxqpso._validate import check_segment_problem

        problems = check_segment_problem(problems)
    problems = SegmentProblem(*problems)
    batch = problems.batch_shape
    if tile is None:
        tile = default_tile(int(np.prod(batch, dtype=np.int64)))
    static = dict(
        degree=degree,
        objective=objective,
        solver=solver,
        num_particles=num_particles if "swarm" in solver else 0,
        num_iters=num_iters if "swarm" in solver else 0,
        subdivisions=subdivisions,
        method=method,
        tie_break=float(tie_break),
        margin=float(margin),
        exact=exact,
        options=tuple(sorted(options.items())),
        jerk_ends=boundary_jerk is not None,
    )
    if sharding is None and boundary_jerk is None:
        return plan_flat(problems, key, index_offset, objective_data, tile=tile, shape=batch,
                         **static)  # fmt: skip
    problems = problems.broadcast()
    if boundary_jerk is not None:
        objective_data = _boundary_jerk_data(boundary_jerk, problems, check)
    flat = SegmentProblem(*(f.reshape(-1) for f in problems))
    data = jax.tree_util.tree_map(
        lambda x: jnp.reshape(x, (-1,) + jnp.shape(x)[len(batch) :]), objective_data
    )
    if sharding is not None and len(batch) == 1:
        plan = _chunked.plan_sharded(flat, key, index_offset, data, sharding, tile=tile, **static)
    else:
        plan = plan_flat(flat, key, index_offset, data, tile=tile, **static)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), plan)


@functools.partial(jax.jit, static_argnames=("dtype", "shape", "size"))
def _flat_padded(problems: SegmentProblem, data, *, dtype, shape: tuple, size: int):
    """Fields broadcast to `shape` in `dtype`, flattened and padded to `size` rows (`_pad_rows`);
    `objective_data` flattened over the batch axes and padded alike."""
    flat = SegmentProblem(*(jnp.broadcast_to(jnp.asarray(f, dtype), shape).reshape(-1)
                            for f in problems))  # fmt: skip
    data = jax.tree_util.tree_map(
        lambda x: _pad_rows(jnp.reshape(x, (-1,) + jnp.shape(x)[len(shape) :]), size), data
    )
    return SegmentProblem(*(_pad_rows(f, size) for f in flat)), data


@functools.partial(jax.jit, static_argnames=("count", "shape"))
def _cut_back(plan: SegmentPlan, *, count: int, shape: tuple) -> SegmentPlan:
    """The first `count` rows of a padded flat plan, with the batch shape `shape`."""
    return jax.tree_util.tree_map(lambda x: x[:count].reshape(shape + x.shape[1:]), plan)


def _boundary_jerk_data(boundary_jerk, problems: SegmentProblem, check: bool) -> dict:
    """{"j0", "j1"} of the batch's shape and dtype; checked (finite, within jmax) when concrete."""
    try:
        j0, j1 = boundary_jerk
    except (TypeError, ValueError):
        raise ValueError("boundary_jerk must be a pair (j0, j1)") from None
    shape, dtype = problems.batch_shape, problems.duration.dtype
    out = {}
    for name, x in (("j0", j0), ("j1", j1)):
        if np.shape(x) and jnp.broadcast_shapes(np.shape(x), shape) != shape:
            raise ValueError(f"boundary_jerk {name}: shape {np.shape(x)} does not broadcast to "
                             f"the batch {shape}")  # fmt: skip
        x = jnp.broadcast_to(jnp.asarray(x, dtype), shape)
        if check and not isinstance(x, jax.core.Tracer):
            from jaxqpso._validate import InvalidInputError

            host = np.asarray(x)
            jmax = np.asarray(problems.jmax)
            bad = ~np.isfinite(host) | (np.abs(host) > jmax * (1 + BOUNDARY_RTOL))
            if bad.any():
                i = tuple(int(k) for k in np.argwhere(bad)[0])
                if np.isfinite(host[i]):
                    reason = f"|{name}| = {host[i]:.9g} exceeds jmax = {jmax[i]:.9g}"
                else:
                    reason = f"{name} = {host[i]} is not finite"
                raise InvalidInputError(name, i, reason, owner="boundary_jerk")
        out[name] = x
    return out


def _checked_tile(tile) -> int:
    """A valid `tile` argument: an integer >= 1.

    A tile of 1 once exhausted XLA:CPU's memory (jaxlib 0.10, the swarm fitness of that time,
    unrolled per hull row) and then ran as a tile of 2. Nothing is unrolled per row now: a
    tile of 1 compiled in 0.88-1.02 GB peak RSS for the swarm+exact, exact, float64,
    degree-12, peak-jerk and boundary-jerk programmes and in 0.3 GB for the swarm's (a one-off
    check, one process each)."""
    if not (isinstance(tile, int) and tile >= 1):
        raise ValueError(f"tile must be an integer >= 1, got {tile!r}")
    return tile


def plan_flat(
    problems, key, index_offset, data, *, tile: int, shape: tuple | None = None, **static
) -> SegmentPlan:
    """Plan segments on one device: broadcast to the batch `shape` and flatten (None: the
    problems are (B,) already), pad to whole tiles (`padded_size`), plan, drop the pads and
    restore `shape`. The reshaping runs as two small compiled calls around the tiles
    (`_flat_padded`, `_cut_back`): one segment per call would otherwise spend most of its time
    in ~50 eager operations."""
    tile = _checked_tile(tile)
    shape = problems.duration.shape if shape is None else shape
    count = int(np.prod(shape, dtype=np.int64))
    size = padded_size(count, tile)
    dtype = jnp.dtype(float_dtype(problems))
    padded, data = _flat_padded(problems, data, dtype=dtype, shape=shape, size=size)
    plan = _plan_flat(padded, key, index_offset, data, tile=tile, **static)
    return _cut_back(plan, count=count, shape=shape)
