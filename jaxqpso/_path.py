"""Continuous-path (CP) planning: every segment of every joint of a sampled path in one call.

Why one long file: path planning and its error reporting in the user's terms (joint,
sample, time, source of the value) belong together.

A CP task gives the joints' (or driving limbs') positions p_k at via times t_0 < ... < t_K,
usually by inverse kinematics of a sampled end-effector motion (paper, Section 4.2). Each of the
K x J segments is one `SegmentProblem` (paper, Eq. 36-41): joint j goes from the via state
{p_k, v_k, a_k} to {p_k+1, v_k+1, a_k+1} in T_k = t_k+1 - t_k. Consecutive segments share their
via state, and the segment planner meets the boundary conditions by construction, so position,
velocity and acceleration are continuous along the path; all joints share the via times, so the
joints stay synchronised (they pass every via point together).

Via velocities and accelerations: where the target motion is known (for a parallel robot, the
limb rates from the pose derivatives by `jax.jvp`, `jaxqpso.stewart_limb_rates`) pass them.
Where they are not given they are estimated from the samples (`jaxqpso.cubic_spline`):

- positions only: the C2 cubic spline through the positions (end condition `bc`, default
  not-a-knot; "clamped" with `end_velocities=(0, 0)` for a path that starts and stops at rest)
  gives velocities and accelerations;
- positions and velocities: the not-a-knot cubic spline through the velocities gives the
  accelerations (third-order accurate, instead of second-order from the position spline).

Tracking: minimising the peak acceleration inside each segment (the paper's objective, Eq. 36)
lets the motion leave the target between the via points (for the Stewart example the deviation
shrinks about as the fourth power of the sample spacing). With `target` (a function of time
giving the target positions) and a `tracking` weight w in [0, 1], the coefficients of every
segment become

    coeffs = (1 - w) * coeffs_peak + w * coeffs_fit,

where coeffs_peak is the minimum-peak plan of `jaxqpso.plan_segments` and coeffs_fit is the
closed-form least-squares fit to the target at `tracking_points` interior times of the
segment, among all trajectories with the segment's boundary states (an equality-constrained
linear least-squares problem in the n - 3 free coefficients, solved exactly per segment).
Both meet the boundary conditions, so the blend does too and the path stays C2. Peak |a|, |v|
and |jerk| and the deviation from the target are convex in the coefficients, so the blend's
peaks and deviation are at most (1 - w) and w times those of the two ends: w = 0 is the
paper's minimum-peak plan, w = 1 follows the target (to about 1e-12 mm for the Stewart example
at 40 samples) at the price of the target's own acceleration peaks, and where both ends are
feasible every blend is. The limits of the result are certified again in continuous time
(`_certificate`).

A user objective of the trajectory can also be given to the swarm (`objective=callable`,
passed to `jaxqpso.plan_segments`). We tried peak + w * deviation there first: on the Stewart
helix with 41 samples and w from 1e4 to 1e8 (1/s^2) the swarm stalled at 2e-4 to 1e-3 mm, where
the exact fit reaches 2e-12 mm; the optimum sits within 0.3 % of the search-box radius of the
box centre, so the swarm would have to resolve about 1e-7 of its box. Hence the closed form.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso._bernstein import (
    affine_parametrisation,
    bernstein_basis,
    bernstein_eval,
    evaluate,
    integral_matrix,
    particular_coeffs,
    position_coeffs,
)
from jaxqpso._certificate import certify_any
from jaxqpso._problem import SegmentProblem
from jaxqpso._segment import plan_segments
from jaxqpso._spline import cubic_spline
from jaxqpso._validate import InvalidInputError, check_path, is_tracer


class PathPlan(NamedTuple):
    """A planned multi-joint path: K segments of J joints.

    Attributes:
      times: via times t_0 < ... < t_K, shape (K+1,).
      coeffs: acceleration Bernstein coefficients of every segment, shape (K, J, n+1), in the
        convention of `jaxqpso.evaluate` (time from each segment's start).
      problems: the `SegmentProblem` of every segment, fields of shape (K, J): via states,
        durations and limits.
      feasible: (K, J) bool, every limit holds for every t in the segment.
      peak_acceleration: (K, J) max |a(t)| over each segment.
      max_violation: (K, J) largest relative limit violation (0 where feasible).
      objective: (K, J) the swarm's minimised objective of each segment (with tracking, the
        peak acceleration of the blend).
    """

    times: jax.Array
    coeffs: jax.Array
    problems: SegmentProblem
    feasible: jax.Array
    peak_acceleration: jax.Array
    max_violation: jax.Array
    objective: jax.Array


@functools.partial(jax.jit, static_argnames=("degree",))
def tracking_fit(
    problems: SegmentProblem, tau: jax.Array, target: jax.Array, *, degree: int
) -> jax.Array:
    """Least-squares fit to target positions among the trajectories with given boundary states.

    Every degree-n acceleration meeting the four boundary conditions is c_p + N z (the affine
    parametrisation of the segment planner), and its position is affine in z:
    p(tau_i) = p_p(tau_i) + T^2 B(tau_i) I_{n+1} I_n N z. The z minimising
    sum_i (p(tau_i) - target_i)^2 solves a small (n - 3) x (n - 3) linear system.

    Args:
      problems: SegmentProblem, batch shape (*batch,).
      tau: normalised times t / T in (0, 1), shape (*batch, m) or (m,), m >= n - 3.
      target: target positions at those times, shape (*batch, m).
      degree: Bernstein degree n of the acceleration (static), n >= 4.

    Returns:
      Acceleration coefficients (*batch, n + 1) meeting the boundary conditions.
    """
    dtype = target.dtype
    batch = target.shape[:-1]
    problems = SegmentProblem(*(jnp.broadcast_to(jnp.asarray(f, dtype), batch) for f in problems))
    tau = jnp.broadcast_to(jnp.asarray(tau, dtype), target.shape)
    _, null = affine_parametrisation(degree)
    c_p = particular_coeffs(problems, degree, dtype)  # (*batch, n + 1)
    residual = target - bernstein_eval(position_coeffs(problems, c_p), tau)  # (*batch, m)
    lift = integral_matrix(degree + 1) @ integral_matrix(degree) @ null  # (n + 3, d)
    basis = bernstein_basis(degree + 2, tau)  # (*batch, m, n + 3)
    t2 = (problems.duration**2)[..., None, None]
    design = t2 * jnp.einsum("...mk,kd->...md", basis, jnp.asarray(lift, dtype))
    gram = jnp.einsum("...md,...me->...de", design, design)
    rhs = jnp.einsum("...md,...m->...d", design, residual)
    z = jnp.linalg.solve(gram, rhs[..., None])[..., 0]
    coeffs = c_p + jnp.einsum("kd,...d->...k", jnp.asarray(null, dtype), z)
    # The boundary accelerations are coefficients themselves: make them exact.
    return coeffs.at[..., 0].set(problems.a0).at[..., -1].set(problems.a1)


def certified_violation(problems: SegmentProblem, coeffs: jax.Array):
    """Largest relative limit violation of planned segments in continuous time, clipped at 0.

    max(|v|/vmax, |a|/amax, |jerk|/jmax) - 1 over every t in [0, T], from the certificate of
    `jaxqpso.plan_segments` (`_certificate`): 0 means every limit holds for every t.

    Args:
      problems: SegmentProblem, batch shape (*batch,).
      coeffs: (*batch, n + 1) acceleration coefficients.

    Returns:
      (*batch,) violation >= 0 and the certified peak |a| (*batch,).
    """
    cert = certify_any(problems, coeffs)
    return cert.max_violation, cert.peak_acceleration


def via_states(
    times: jax.Array,
    positions: jax.Array,
    velocities: jax.Array | None = None,
    accelerations: jax.Array | None = None,
    *,
    bc: str = "not-a-knot",
    end_velocities=None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Via velocities and accelerations: the given ones, else estimated by cubic splines.

    Args:
      times: (K+1,) via times.
      positions: (K+1, J) via positions.
      velocities, accelerations: optional (K+1, J) known via states.
      bc, end_velocities: end condition of the position spline (`jaxqpso.cubic_spline`), used
        only when `velocities` is None.

    Returns:
      (positions, velocities, accelerations), each (K+1, J).

    >>> import jax.numpy as jnp
    >>> t = jnp.linspace(0.0, 2.0, 5)
    >>> _, v, a = via_states(t, (t**3)[:, None])  # a cubic: the spline is exact
    >>> [round(float(x), 3) for x in v[:, 0]], [round(float(x), 3) for x in a[:, 0]]
    ([0.0, 0.75, 3.0, 6.75, 12.0], [0.0, 3.0, 6.0, 9.0, 12.0])
    """
    if velocities is None:
        spline = cubic_spline(times, positions, bc=bc, end_velocities=end_velocities)
        velocities = spline.velocities
        if accelerations is None:
            accelerations = spline.accelerations
    elif accelerations is None:
        accelerations = cubic_spline(times, velocities).velocities
    return positions, velocities, accelerations


class PathError(InvalidInputError):
    """A via state of a path beyond a limit, in the path's terms.

    Attributes (beside `InvalidInputError`'s): joint (index), sample (index), time (s),
    source ("given" or "estimated by the cubic spline"), quantity ("velocity" or
    "acceleration"), value (the offending |value|), limit ("vmax" or "amax") and limit_value.
    """

    def __init__(self, field, joint, sample, time, source, quantity, value, limit, limit_value,
                 reason):  # fmt: skip
        self.joint, self.sample, self.time, self.source = joint, sample, time, source
        self.quantity, self.value = quantity, value
        self.limit, self.limit_value = limit, limit_value
        super().__init__(field, (sample, joint), reason, owner=None)


def _in_path_terms(err, problems, times, velocities_given, accelerations_given):
    """An error of a segment's via state (SegmentProblem.v0[k, j], ...) as one of the path; the
    value and its limit are read from the segments themselves."""
    if not isinstance(err.index, tuple) or len(err.index) != 2:
        return err
    if err.field not in ("v0", "v1", "a0", "a1"):
        return err
    k, j = err.index
    sample = k + (1 if err.field.endswith("1") else 0)
    velocity = err.field[0] == "v"
    given = velocities_given if velocity else accelerations_given
    # Accelerations come from the velocities' spline when only velocities are given.
    source = "given" if given else "estimated by the cubic spline"
    what = "velocity" if velocity else "acceleration"
    limit = "vmax" if velocity else "amax"
    t = float(times[sample])
    value = f"{abs(float(getattr(problems, err.field)[k, j])):.9g}"
    limit_value = f"{float(getattr(problems, limit)[k, j]):.9g}"
    hint = (
        f"raise joint {j}'s {limit}, or give this sample the {what} you want"
        if given
        else f"raise joint {j}'s {limit} or slow the path near t = {t:.6g} (longer times between "
        "samples)"
    )
    return PathError(
        "velocities" if velocity else "accelerations", j, sample, t, source, what, value, limit,
        limit_value,
        f"joint {j}, sample {sample} (t = {t:.6g}): the {what} {source}, |{what[0]}| = {value}, "
        f"exceeds {limit} = {limit_value}: {hint}",
    )  # fmt: skip


@jax.jit
def _segments(times, positions, velocities, accelerations, vmax, amax, jmax) -> SegmentProblem:
    """The (K, J) segments between consecutive vias, limits broadcast per joint (compiled: one
    programme per path shape instead of one per operation)."""
    dtype = positions.dtype
    shape = (times.shape[0] - 1, positions.shape[1])

    def limit(x):
        return jnp.broadcast_to(jnp.asarray(x, dtype), shape)

    return SegmentProblem(
        positions[:-1],
        velocities[:-1],
        accelerations[:-1],
        positions[1:],
        velocities[1:],
        accelerations[1:],
        jnp.broadcast_to(jnp.diff(times)[:, None], shape),
        limit(vmax),
        limit(amax),
        limit(jmax),
    )


@jax.jit
def _via_jerks(times, accelerations, jmax) -> jax.Array:
    """(K + 1, J) via jerks of a C3 path. The spline's jerk is constant on each segment; each
    via takes the mean of its two sides (one side at the ends), so both segments meeting there
    start and end with the same jerk, clipped to +-jmax."""
    side = jnp.diff(accelerations, axis=0) / jnp.diff(times)[:, None]  # (K, J)
    via = jnp.concatenate([side[:1], 0.5 * (side[:-1] + side[1:]), side[-1:]], axis=0)
    jlim = jnp.broadcast_to(jnp.asarray(jmax, accelerations.dtype), via.shape[1:])
    return jnp.clip(via, -jlim[None], jlim[None])


def plan_path(
    times: jax.Array,
    positions: jax.Array,
    *,
    velocities: jax.Array | None = None,
    accelerations: jax.Array | None = None,
    vmax,
    amax,
    jmax,
    key: jax.Array,
    bc: str = "not-a-knot",
    end_velocities=None,
    target: Callable[[jax.Array], jax.Array] | None = None,
    tracking: float = 0.0,
    tracking_points: int = 16,
    jerk_continuous: bool = False,
    **options,
) -> PathPlan:
    """Plan all K x J segments of a sampled path in one `plan_segments` call.

    Args:
      times: (K+1,) strictly increasing via times, s.
      positions: (K+1, J) joint positions at `times`.
      velocities: optional (K+1, J) via velocities (else estimated, module docstring).
      accelerations: optional (K+1, J) via accelerations (else estimated).
      vmax, amax, jmax: limits, scalars or (J,) (one per joint).
      key: PRNG key (`jax.random.key`); segment (k, j) uses its own fold of it
        (`plan_segments`), so the plan depends only on the inputs and the key.
      bc, end_velocities: end condition of the position spline when `velocities` is None
        (`jaxqpso.cubic_spline`).
      target: optional function t (N,) -> (N, J) of target positions, for tracking (module
        docstring); called once, outside the swarm, at `tracking_points` interior times of
        every segment (equally spaced, ends excluded).
      tracking: blend weight w in [0, 1] between the minimum-peak plan (0, the paper's
        objective) and the least-squares fit to `target` (1); needs `target` when > 0.
      tracking_points: interior tracking times per segment (static), >= degree - 3.
      jerk_continuous: make the path C3: each via gets one jerk, met by both segments
        (`plan_segments(boundary_jerk=...)`, exact solver, degree >= 6). The via jerk is the
        mean of the spline's jerks on the two sides (one side at the ends), clipped to +-jmax.
        Not with tracking > 0 (the fit does not keep the end jerks).
      **options: passed to `jaxqpso.plan_segments` (degree, objective, num_particles,
        num_iters, subdivisions, ...).

    Returns:
      A :class:`PathPlan`.

    >>> import jax, jax.numpy as jnp
    >>> t = jnp.linspace(0.0, 2.0, 5)
    >>> q = jnp.stack([jnp.sin(t), t**2], axis=1)
    >>> plan = plan_path(t, q, vmax=5.0, amax=5.0, jmax=20.0, key=jax.random.key(0))
    >>> plan.coeffs.shape, bool(plan.feasible.all())
    ((4, 2, 11), True)
    """
    checked = check_path(
        times, positions, velocities, accelerations, vmax=vmax, amax=amax, jmax=jmax
    )
    times, positions, velocities, accelerations = (
        None if x is None else jnp.asarray(x) for x in checked[:4]
    )
    dtype = jnp.result_type(times, positions, jnp.float32)
    times, positions = times.astype(dtype), positions.astype(dtype)
    velocities_given, accelerations_given = velocities is not None, accelerations is not None
    positions, velocities, accelerations = via_states(
        times,
        positions,
        None if velocities is None else velocities.astype(dtype),
        None if accelerations is None else accelerations.astype(dtype),
        bc=bc,
        end_velocities=end_velocities,
    )
    num_segments, num_joints = times.shape[0] - 1, positions.shape[1]
    problems = _segments(
        times, positions, velocities, accelerations, checked.vmax, checked.amax, checked.jmax
    )
    if not 0.0 <= tracking <= 1.0:
        raise ValueError(f"tracking must lie in [0, 1], got {tracking}")
    if tracking > 0 and target is None:
        raise ValueError("tracking > 0 needs target, a function t -> target positions (N, J)")
    defaults = inspect.signature(plan_segments).parameters
    degree = options.get("degree", defaults["degree"].default)
    extra = {}
    if jerk_continuous:
        if tracking > 0:
            raise ValueError("jerk_continuous=True cannot be combined with tracking > 0")
        via = _via_jerks(times, accelerations, checked.jmax)
        extra = dict(boundary_jerk=(via[:-1], via[1:]), solver=options.pop("solver", "exact"))
    if tracking < 1:
        try:
            segments = plan_segments(problems, key=key, **options, **extra)
        except InvalidInputError as err:
            raise _in_path_terms(
                err, problems, times, velocities_given, accelerations_given
            ) from None
        coeffs = segments.coeffs
    if tracking > 0:
        if tracking_points < degree - 3:
            raise ValueError(
                f"tracking_points must be >= degree - 3 = {degree - 3}, got {tracking_points}"
            )
        tau = jnp.arange(1, tracking_points + 1, dtype=dtype) / (tracking_points + 1)
        t_track = times[:-1, None] + tau[None, :] * jnp.diff(times)[:, None]  # (K, m)
        goal = jnp.asarray(target(t_track.reshape(-1)), dtype)
        if goal.shape != (num_segments * tracking_points, num_joints):
            raise ValueError(
                f"target(t) must return shape (len(t), J) = "
                f"({num_segments * tracking_points}, {num_joints}), got {goal.shape}"
            )
        goal = jnp.moveaxis(goal.reshape(num_segments, tracking_points, num_joints), 1, 2)
        fit = tracking_fit(problems, tau, goal, degree=degree)
        coeffs = fit if tracking == 1 else (1 - tracking) * coeffs + tracking * fit
        violation, peak = certified_violation(problems, coeffs)
        objective = peak
    else:
        violation, peak = segments.max_violation, segments.peak_acceleration
        objective = segments.objective
    return PathPlan(
        times=times,
        coeffs=coeffs,
        problems=problems,
        feasible=violation <= 0,
        peak_acceleration=peak,
        max_violation=violation,
        objective=objective,
    )


@functools.partial(jax.jit)
def _sample(plan: PathPlan, t: jax.Array):
    num_segments = plan.coeffs.shape[0]
    idx = jnp.clip(jnp.searchsorted(plan.times, t, side="right") - 1, 0, num_segments - 1)
    local = (t - plan.times[idx])[:, None, None]  # (N, 1, 1) -> broadcast over joints
    problems = SegmentProblem(*(f[idx] for f in plan.problems))  # (N, J)
    local = jnp.broadcast_to(local, (*problems.duration.shape, 1))
    outs = evaluate(problems, plan.coeffs[idx], local)
    return tuple(o[..., 0] for o in outs)


def sample_path(plan: PathPlan, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Position, velocity, acceleration and jerk of a planned path at times t.

    Each time is mapped to its segment by `searchsorted` on the via times (a via time belongs to
    the segment that starts there; the last one to the last segment) and evaluated there with
    `jaxqpso.evaluate`.

    Args:
      plan: a :class:`PathPlan`.
      t: times (N,) in [times[0], times[-1]], s.

    Returns:
      (position, velocity, acceleration, jerk), each (N, J).

    Raises:
      ValueError: for times outside the path (checked where t is concrete).

    >>> import jax, jax.numpy as jnp
    >>> t = jnp.linspace(0.0, 2.0, 5)
    >>> q = jnp.stack([t, -t], axis=1)  # a constant-velocity move is planned exactly
    >>> plan = plan_path(t, q, vmax=5.0, amax=5.0, jmax=20.0, key=jax.random.key(0))
    >>> p, v, a, j = sample_path(plan, jnp.asarray([0.25, 2.0]))
    >>> jnp.round(p, 4).tolist()
    [[0.25, -0.25], [2.0, -2.0]]
    """
    t = jnp.asarray(t, plan.times.dtype)
    if t.ndim != 1:
        raise ValueError(f"t must have shape (N,), got {t.shape}")
    if not (is_tracer(t) or is_tracer(plan.times)):
        tt, times = np.asarray(t), np.asarray(plan.times)
        span = times[-1] - times[0]
        bad = np.flatnonzero(~((tt >= times[0] - 1e-9 * span) & (tt <= times[-1] + 1e-9 * span)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"t[{i}] = {tt[i]} lies outside the path [{times[0]}, {times[-1]}]")
    return _sample(plan, t)
