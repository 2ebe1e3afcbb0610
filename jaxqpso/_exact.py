"""The peak objectives as a linear programme: scaling, the exact solve, and its derivatives.

With the peak acceleration (paper, Eq. 36) or the peak jerk as objective, the segment problem
(Eq. 36-44) is a semi-infinite linear programme in the free coefficients z of
b = b_p + N z (`_bernstein.affine_parametrisation`):

    minimise   s_a + w s_j + M sigma                   (peak acceleration; the peak jerk
    subject to |a(tau)| <= s_a,                          swaps the weights of s_a and s_j)
               |v(tau)| / vmax <= 1 + sigma,
               |jerk(tau)| / jmax <= s_j,
               s_a / amax <= 1 + sigma,  s_j <= 1 + sigma,  s_j >= 0,  sigma >= 0,

for every tau in [0, 1]. w (`tie_break`) picks, among plans of one peak, the one of smallest
peak jerk (peak acceleration); sigma with its large weight M (`ExchangeSettings.penalty`)
makes every problem solvable and gives an infeasible one its plan of least relative violation.

Scaling. Each segment is solved in normalised units: time by T, acceleration by
U = max(|a0|, |a1|, |v1 - v0| / T, |p1 - p0 - v0 T| / T^2) (floored at 1e-6 amax), the
magnitudes the boundary conditions force, so that one compiled programme serves scales from
1e-3 to 1e3. The limits are shrunk by `margin` before the solve, so that the exchange's last
error (continuous-time rows are met to ~1e-8 relative in float64, ~1e-6 in float32) lies
inside them and the certificate (`_certificate`) proves the plan.

Derivatives. The solver runs under a `custom_jvp`: its tangent is that of one Newton step of
the local reduction's optimality system (`_exchange._newton_step`) taken at the solution with
the active set held fixed. At the solution the step is zero, and its derivative in the problem
data is -K^-1 dF/dtheta, the implicit-function derivative of the optimum. Reverse mode
transposes that linear map, so `jax.grad` costs about one Newton step more than the solve
(2.65x the plan inside one jit, bench/gradient_ab.py) and never differentiates the simplex
iterations. Where the active set is not unique (ties between maxima, a limit exactly at its
bound) the optimum is not differentiable; the derivative returned is that of the active set
the solver ended on.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxqpso import _bernstein as bz
from jaxqpso import _exchange as ex
from jaxqpso import _kernels as kn
from jaxqpso._problem import SegmentProblem

PEAK_OBJECTIVES = ("peak_acceleration", "peak_jerk")
MARGIN = 1e-4  # relative shrink of the limits before the solve (module docstring)


@kn.batch_minor
def scaled_problem(
    problems: SegmentProblem, degree: int, objective: str, tie_break: float, margin: float,
    jerks=None,
):
    """The normalised LP tile of flat (B,) problems (module docstring).

    `jerks`: optional (j0, j1), each (B,): boundary jerks fixed as two more equality rows
    (`_bernstein.boundary_matrix(n, jerk_ends=True)`).

    Returns:
      (prob, bp, scale): `_exchange.Problem` (batch-minor), the particular solution b_p
      (n + 1, B) in normalised units and the acceleration scale U (B,).
    """
    n = degree
    p = problems
    dtype = p.duration.dtype
    t = p.duration
    dp = p.p1 - p.p0 - p.v0 * t
    scale = jnp.maximum(
        jnp.maximum(jnp.abs(p.a0), jnp.abs(p.a1)),
        jnp.maximum(jnp.abs(p.v1 - p.v0) / t, jnp.abs(dp) / (t * t)),
    )
    if jerks is not None:
        scale = jnp.maximum(scale, jnp.maximum(jnp.abs(jerks[0]), jnp.abs(jerks[1])) * t / n)
    scale = jnp.maximum(scale, p.amax * jnp.asarray(1e-6, dtype))
    # Boundary conditions in normalised units (rows of `_bernstein.boundary_matrix`).
    rhs = jnp.stack([
        p.a0 / scale,
        p.a1 / scale,
        (n + 1) * (p.v1 - p.v0) / (t * scale),
        (n + 1) * (n + 2) * dp / (t * t * scale),
    ] + ([] if jerks is None else [
        (p.a0 + jerks[0] * t / n) / scale,
        (p.a1 - jerks[1] * t / n) / scale,
    ]))  # fmt: skip
    pinv, _ = bz.affine_parametrisation(n, jerks is not None)
    bp = kn.cmv(pinv, rhs)  # (n + 1, B)
    maps = bz.family_maps(n)
    coef = jnp.stack([kn.cmv(maps[f], bp) for f in range(3)])  # (3, n + 2, B)
    coef = coef.at[1].add((p.v0 / (scale * t))[None])
    shrink = jnp.asarray(1.0 - margin, dtype)
    # The margin never shrinks a limit below a boundary state's own value (a boundary state at
    # its limit would otherwise make the problem infeasible by the margin).
    vmax = jnp.maximum(p.vmax * shrink, jnp.maximum(jnp.abs(p.v0), jnp.abs(p.v1)))
    amax = jnp.maximum(p.amax * shrink, jnp.maximum(jnp.abs(p.a0), jnp.abs(p.a1)))
    vel_limit = jnp.minimum(vmax, p.vmax) / (scale * t)
    jmax = p.jmax * shrink
    if jerks is not None:
        # As for the boundary states: the margin never shrinks jmax below a given end jerk.
        jmax = jnp.minimum(jnp.maximum(jmax, jnp.maximum(jnp.abs(jerks[0]), jnp.abs(jerks[1]))),
                           p.jmax)  # fmt: skip
    jerk_limit = jmax * t / scale
    acc_limit = jnp.minimum(amax, p.amax) / scale
    one = jnp.ones_like(t)
    primary = objective == "peak_acceleration"
    weight = jnp.stack([one if primary else one * tie_break, one * tie_break if primary else one])
    prob = ex.Problem(
        coef=coef,
        scale=jnp.stack([one, 1.0 / vel_limit, 1.0 / jerk_limit]),
        inv_amax=1.0 / acc_limit,
        weight=weight,
    )
    return prob, bp, scale


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3))
@kn.batch_minor
def _solve_x(degree: int, grid: int, jerk_ends: bool, settings: ex.ExchangeSettings,
             prob: ex.Problem):  # fmt: skip
    """x (k, B) of the exact solve (see the module docstring for its derivative)."""
    return ex.solve(ex.layout(degree, grid, jerk_ends), prob, settings).x


@_solve_x.defjvp
@kn.batch_minor
def _solve_x_jvp(degree, grid, jerk_ends, settings, primals, tangents):
    (prob,) = primals
    (prob_dot,) = tangents
    lay = ex.layout(degree, grid, jerk_ends)
    sol = ex.solve(lay, prob, settings)
    x = sol.x
    pts = jax.lax.stop_gradient(sol.points)
    cost = ex.cost_vector(prob, lay.d, settings.penalty)

    def step(p):
        # The KKT solve as a linear solve whose tangent and transpose are solves, not the
        # elimination loops differentiated (`kn.solve_small_linear`); x1 is x to rounding.
        x1, _ = ex._newton_step(lay, p, x, pts, cost, linear=True)
        return x1

    _, x_dot = jax.jvp(step, (prob,), (prob_dot,))
    return x, x_dot


@kn.batch_minor
def exact_coeffs(
    problems: SegmentProblem,
    *,
    degree: int,
    objective: str,
    tie_break: float,
    margin: float,
    settings: ex.ExchangeSettings,
    jerks=None,
) -> jax.Array:
    """(B, n + 1) acceleration coefficients (physical units) of the exact solve of (B,) problems.

    `jerks`: optional (j0, j1) boundary jerks, each (B,), met exactly (degree >= 6)."""
    n = degree
    prob, bp, scale = scaled_problem(problems, n, objective, tie_break, margin, jerks)
    x = _solve_x(n, settings.grid, jerks is not None, settings, prob)
    return _coefficients(problems, bp, scale, x, n, jerks)


@kn.batch_minor
def exact_grid(problems: SegmentProblem, *, degree: int, objective: str, tie_break: float,
               margin: float, settings: ex.ExchangeSettings, jerks=None) -> tuple:  # fmt: skip
    """The first part of `exact_coeffs` (its primal, undifferentiated): the scaled LP and every
    segment's state after the grid stage (`_exchange.grid_stage`), for `exact_rounds`.

    `_segment` compiles the three parts (this, `exact_rounds`, `exact_coefficients`) as
    programmes of their own, side by side; their values are those of `exact_coeffs` bit for
    bit (bench/bitwise.py)."""
    prob, bp, scale = scaled_problem(problems, degree, objective, tie_break, margin, jerks)
    lay = ex.layout(degree, settings.grid, jerks is not None)
    offsets, st = ex.grid_stage(lay, prob, settings)
    return prob, bp, scale, offsets, st


@kn.batch_minor
def exact_rounds(grid: tuple, *, degree: int, settings: ex.ExchangeSettings,
                 jerk_ends: bool = False) -> jax.Array:  # fmt: skip
    """The second part of `exact_coeffs`: the exchange rounds and the finish from `exact_grid`'s
    output; the solve's x (k, B), for `exact_coefficients`."""
    prob, _, _, offsets, st = grid
    lay = ex.layout(degree, settings.grid, jerk_ends)
    return ex.exchange(lay, prob, offsets, st, settings).x


@kn.batch_minor
def exact_coefficients(problems: SegmentProblem, grid: tuple, x: jax.Array, *, degree: int,
                       jerks=None) -> jax.Array:  # fmt: skip
    """The last part of `exact_coeffs`: the coefficients from `exact_rounds`' x.

    A part of its own: its float32 fix of the boundary conditions (`meet_boundary_conditions`,
    compensated arithmetic) was 1,080 of the rounds programme's 11,978 HLO instructions (a
    tile of 8, a check run), and the rounds' compilation decides a first call; apart, it
    compiles beside them (README, "Throughput, compilation and memory")."""
    _, bp, scale, _, _ = grid
    return _coefficients(problems, bp, scale, x, degree, jerks)


def _coefficients(problems, bp, scale, x, n: int, jerks) -> jax.Array:
    """(B, n + 1) physical coefficients from the solve's x (k, B) (`exact_coeffs`)."""
    _, null = bz.affine_parametrisation(n, jerks is not None)
    b = bp + kn.cmv(null, x[: null.shape[1]])
    coeffs = (b * scale[None]).T
    # The boundary accelerations (and jerks) are coefficients themselves: make them exact.
    coeffs = coeffs.at[:, 0].set(problems.a0).at[:, -1].set(problems.a1)
    if jerks is not None:
        t = problems.duration
        coeffs = coeffs.at[:, 1].set(problems.a0 + jerks[0] * t / n)
        coeffs = coeffs.at[:, -2].set(problems.a1 - jerks[1] * t / n)
    if coeffs.dtype == jnp.float32:
        coeffs = meet_boundary_conditions(coeffs, problems, 1 if jerks is None else 2)
    return coeffs


def meet_boundary_conditions(coeffs: jax.Array, problems: SegmentProblem, k: int) -> jax.Array:
    """Coefficients (B, n + 1) whose velocity and position conditions hold as stored.

    b = b_p + N z meets v(T) = v1 and p(T) = p1 in exact arithmetic, but in float32 the stored
    coefficients miss them by about eps times the largest coefficient, and the least-violation
    plans of infeasible problems nearly equioscillate, with coefficients several hundred times
    amax (the 10^7 verification found boundary errors up to 1.2e-5 of amax T^2: README,
    "Boundary conditions in float32").
    The residuals r1 = (n + 1)(v1 - v0) / T - sum_i c_i and r2 = (n + 1)(n + 2)(p1 - p0 - v0 T)
    / T^2 - sum_i (n + 1 - i) c_i (Eq. 42-43 at t = T) are computed in double-float arithmetic
    (`_kernels.two_sum` and kin: a plain float32 sum is no more accurate than the error it
    would correct) and removed through c_k and c_(n-k), the free coefficients next to the ends
    (k = 1; k = 2 where the end jerks fix c_1 and c_(n-1)), which are of the size of the
    boundary accelerations. The change is a rounding correction, held out of derivatives; the
    certificate runs on the corrected coefficients. float64 needs none (errors ~1e-14)."""
    n = coeffs.shape[1] - 1
    p = jax.lax.stop_gradient(problems)
    c = jax.lax.stop_gradient(coeffs)
    zero = jnp.zeros_like(p.duration)
    total, weighted = (zero, zero), (zero, zero)
    for i in range(n + 1):  # sum_i c_i and sum_i (n + 1 - i) c_i = sum_i (c_0 + ... + c_i)
        total = kn.df_add(total, (c[:, i], zero))
        weighted = kn.df_add(weighted, total)
    t = p.duration
    dv = kn.df_mul(kn.two_sum(p.v1, -p.v0), jnp.asarray(n + 1, c.dtype))
    target_v = kn.df_div(dv, t)
    v0t = kn.two_prod(p.v0, t)
    dp = kn.df_add(kn.two_sum(p.p1, -p.p0), (-v0t[0], -v0t[1]))
    target_p = kn.df_div(kn.df_div(kn.df_mul(dp, jnp.asarray((n + 1) * (n + 2), c.dtype)), t), t)
    r1 = kn.df_add(target_v, (-total[0], -total[1]))
    r2 = kn.df_add(target_p, (-weighted[0], -weighted[1]))
    r1, r2 = r1[0] + r1[1], r2[0] + r2[1]
    # c_k and c_(n-k) enter the sums with weights (1, n + 1 - k) and (1, k + 1).
    d_k = (r2 - (k + 1) * r1) / (n - 2 * k)
    d_n = r1 - d_k
    ok = jnp.isfinite(d_k) & jnp.isfinite(d_n)
    col = jnp.arange(n + 1)[None, :]  # one elementwise update, not two scatters
    fix = jnp.where(col == k, jnp.where(ok, d_k, 0.0)[:, None],
                    jnp.where(col == n - k, jnp.where(ok, d_n, 0.0)[:, None], 0.0))  # fmt: skip
    return coeffs + fix
