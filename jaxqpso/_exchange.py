"""The exact solver of the peak objectives: a batched dual simplex with continuous exchange.

Why one long file: the grid stage, the exchange and the polish share one batch-minor state
and its kernels; split apart, a pivot could not be read next to the rows it exchanges.

With a peak objective the segment problem is a semi-infinite linear programme (rows built in
`_rows`): minimise c . x over x = (z, s_a, s_j, sigma) subject to g(tau) . x <= h(tau) for
every tau in [0, 1] and each of three families (acceleration, velocity, jerk), plus two scalar
rows. It is solved in two stages, both fixed-shape batched kernels:

1. **Grid stage.** The dual simplex method on the rows at `grid` Chebyshev points per family.
   It starts from a dual-feasible basis that does not depend on the segment: the best, by dual
   objective, of three Remez-type references (alternating signs on `d + 1` points of the
   acceleration, or the boundary acceleration with alternating signs on the jerk). Each pivot
   brings in the most violated grid row and drops the row chosen by the ratio test; the basis
   inverse is updated in product form. This is Remez's exchange algorithm in linear
   programming form: the dual objective never decreases, and a segment is finished when no
   grid row is violated. The stage (`grid_stage`) runs as jobs of 8 pivot trips, each on the
   first `width` segments (those of a chunk of the first rounds, 3.) that are not finished
   (`_grid_jobs`): a finished segment's state no longer changes, so a result does not depend
   on the other segments of its job. Over the whole tile the stage ran until the tile's
   slowest segment was done, and over fixed chunks until each chunk's slowest was (the
   exact mode planned 6 % more segments/s in chunks than over the tile; the jobs: README).
   A second grid stage on `fine_grid` = 128 points per family continues from the first's
   refined state. Its plan is close enough to the optimum that the Newton finish (2.)
   resolves most segments without a continuous-time pivot (`ExchangeSettings.fine_grid`).
   `solve` is `grid_stage` and then `exchange` (2. and 3.), which the tile programme on
   concrete arrays compiles as programmes of their own (`_segment`).
2. **Continuous exchange.** Up to `exchange_pivots` further pivots, in rounds of 8, whose
   entering row is found in continuous time:
   the candidates are the maxima of each family near each basis row, near each family's
   worst grid point and near the grid points whose neighbourhood holds its most violated
   maximum by a quadratic model (`_grid_estimate`: a maximum between grid points that is
   neither of the others would otherwise go unpriced), among all grid points and among those
   away from the family's basis rows (`_candidates`), each located by Newton's method on the
   polynomial's derivative (`polish`). The violation between grid points falls from about
   1e-3 to below 1e-8 for almost all segments within 24-32 pivots (the convergence is linear:
   a maximum between grid points stays represented by two nearby rows); a Newton finish on the local
   reduction (`newton_finish`) then makes the last digits quadratic where it is no worse.
   Multiple pricing: each located set of candidates serves `repriced_pivots` = 2 more pivots,
   whose entering row is the most violated of the same candidate rows re-priced at the new x
   (`_repriced_row`: one product per candidate, against the grid values, the quadratic model
   and the polish of a full pricing), so a round of 8 pivots locates candidates 3 times, and
   once more for its violation, not 9 times. A re-priced row is a true row of the
   semi-infinite LP, only not at a maximum of the new x, so the dual objective still never
   decreases; a segment is finished only by a full pricing. The exact mode planned
   1.17-1.25x as many segments per CPU-second, with the quality table's counts the same or
   better (README, "Throughput, compilation and memory").
   Each segment keeps the state of its round of least continuous violation: in float32 a
   pivot on a nearly singular basis (two rows at nearly the same time) can undo what the
   rounds before it found (README, "Throughput, compilation and memory").
   Reinversion: in float32 each round after the first starts from the basis inverse
   computed afresh from its rows (`reinvert`, Gauss-Jordan per segment,
   `ExchangeSettings.reinvert`). The product-form inverse carries the rounding of every
   pivot since the start (after the grid stage binv G - I reached 0.65 in a check run,
   against 4.4e-3 afresh; tests/test_core.py checks the drift is at least 10x), and
   `refine`, which corrects x through that same inverse, cannot undo it: some exchanges
   stalled with the plan's acceleration 1-2 % above the optimum (15 % in one, uncertified),
   which the fresh inverse resolves.
3. **Chunks.** The rounds run on chunks of `width` = B / 8 segments (at least 8): first the
   first `first_pivots` pivots of every chunk (by default none: the Newton finish follows the
   grid stages), each followed by the Newton finish; a segment
   whose plan then meets every row (to 10 x the tolerance) with nonnegative multipliers, or
   within 100 x the tolerance of the exchange's objective (that of a relaxation), is optimal
   and stops (`_finish`). The others (about 9 % in float32, 11 % in float64, random problems) are
   gathered, `width` at a time, for the later rounds and a second finish. A round runs while
   some segment of its chunk found a violated candidate, so without the chunks a tile's
   rounds ran until its slowest segment was done: 48 pivots for nearly every tile. The first
   rounds and the later ones are one traced body (`solve`), so the programme compiles one
   exchange. A round without a pivot leaves a segment as it was, so the rounds its chunk
   runs (set by its other segments) do not change its plan.

The solver does not certify anything: `_certificate` proves the final plan's limits on hulls,
and the caller shrinks the limits by a small margin beforehand so that what remains of the
exchange's error lies inside them.

Arrays are batch-minor: a per-segment scalar is (B,), a vector (k, B), a matrix (k, k, B);
reductions over the short leading axes go through `_kernels`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import _bernstein as bz
from jaxqpso import _kernels as kn

# Row kinds (`fam` of a basis slot). The three polynomial families come first.
ACC, VEL, JERK, AMAX, JMAX, SJ_NONNEG, SIGMA_NONNEG = range(7)


class ExchangeSettings(NamedTuple):
    """Static settings of the exact solver (hashable).

    Attributes:
      grid: Chebyshev points per family in the grid stage. 32: 40 and 48 (with
        first_pivots=8) ran no faster than 32, and 40 left a float64 plan 1.6e-4 above the
        optimum (tests/test_core.py::test_gradients_match_central_differences, check runs).
      fine_grid: if > 0, a second grid stage on this many Chebyshev points per family, from
        the first's refined state (`grid_stage`). 128 with `first_pivots=0`: the Newton finish
        straight after the two grid stages resolves 90.8 % of a float32 tile of 512 (91.8 %
        after the 16 exchange pivots that were the default), and the exact mode planned 1.14x
        as many segments/s, the default pipeline 1.13x (`python bench/exact_settings.py`;
        79 % after the 32-point stage alone, a check run); 96 left one float32 plan of the
        seed-7 tuning set 2.3 % above the optimum (a check run; README, "Throughput,
        compilation and memory").
      max_pivots: cap on each grid stage's pivots.
      exchange_pivots: cap on the pivots of the continuous exchange, in rounds of 8; a chunk's
        rounds stop after the first in which every segment of the chunk is done.
      first_pivots: pivots of the first rounds, after which the segments that are optimal stop
        and the others continue in chunks (module docstring; first_pivots >= exchange_pivots:
        no later rounds; 0: the first finish follows the grid stages). 0 with the fine grid
        stage (`fine_grid`). Without it, 8 instead of 16 was ~1.2x faster with the same
        quality table, but in float64 in tiles of 8 it left problems uncertified that the
        dense LP solves with a 0.5 % margin and 16 certifies (2 of the first 60 of the 133
        verdicts that differ on bench/verify.py's 100,000 mixed problems). Against 16 without
        the fine stage, 0 with it certifies 1 such problem fewer and 5 more of the 139 that
        differ there (`python bench/verdicts.py --x64 --tile 8`), and in float32 in tiles of
        512 12 fewer and 12 more of 463 (`python bench/verdicts.py`; README, "Throughput,
        compilation and memory").
      newton_steps: Newton steps of the local reduction that finish the exchange (0: none).
      repriced_pivots: pivots after each location of the candidate maxima whose entering row
        is the most violated of those candidates re-priced at the new x (module docstring; 0:
        every pivot locates its candidates). 2: the exact mode 1.17-1.25x faster per
        CPU-second than 0, with no problem of the quality sets missed that 0 certifies, and fewer
        missed among bench/verify.py's mixed problems (README, "Throughput, compilation and
        memory"); 1 was 1.07x faster, and 3 missed a float32 problem of seed 0.
      reinvert: in float32, start every exchange round after the first from the basis
        inverse computed afresh from the basis rows (`reinvert`) instead of the one carried
        on in product form (module docstring; never in float64: `_reinverts`). On 10,000
        random float32 problems (exact mode) 9,978 certified against 9,970 without, and among
        the 49 problems where the variants' plans differ the largest excess over the dense LP
        was 1.0e-3 against 1.4e-2; the tuning set's largest float32 gap fell from 2.3e-2 to
        2.3e-4; the same speed within the noise (6,744 against 6,459 segments per
        CPU-second, interleaved). The variants tried are in README, "Throughput, compilation
        and memory".
      polish_steps: Newton steps that locate each candidate maximum.
      penalty: weight of the least-violation variable sigma in the objective; a problem with no
        feasible plan gets the plan of smallest relative violation (to within 1 / penalty).

    The defaults were chosen on the tuning set (seed 7, 1,000 problems) against a dense LP:
    README, "Solvers".
    """

    grid: int = 32
    fine_grid: int = 128
    max_pivots: int = 128
    exchange_pivots: int = 48
    first_pivots: int = 0
    newton_steps: int = 3
    polish_steps: int = 3
    penalty: float = 1e4
    repriced_pivots: int = 2
    reinvert: bool = True


class Layout(NamedTuple):
    """Constant maps of one degree and grid size (NumPy float64), see `layout`."""

    d: int  # free coefficients z
    m: int  # common degree of the family polynomials (degree + 1)
    qc: np.ndarray  # (3, m + 1, d) z -> family coefficients
    dq1: np.ndarray  # (m, m + 1) derivative map of degree m
    dq2: np.ndarray  # (m - 1, m + 1) second derivative map
    qg: np.ndarray  # (3 * g, d) z -> family values on the grid, family-major
    bg: np.ndarray  # (g, m + 1) coefficients -> values on the grid
    bg1: np.ndarray  # (g, m + 1) coefficients -> first tau-derivatives on the grid
    bg2: np.ndarray  # (g, m + 1) coefficients -> second tau-derivatives on the grid
    grid_step: np.ndarray  # (g, 1) the larger spacing to either neighbour of each grid point
    tau: np.ndarray  # (g,) the grid
    half_width: float  # polish bracket: a little more than the largest grid spacing
    starts: tuple  # three (fam (k,), tau (k,), sgn (k,), y_acc (k,), y_jerk (k,), binv (k, k))


def fine_layout(lay: Layout, grid: int) -> Layout:
    """`lay`'s degree and free coefficients on another grid: d = degree - 5 where the boundary
    jerks are fixed, degree - 3 otherwise (the second grid stage, `fine_grid`)."""
    return layout(lay.m - 1, grid, jerk_ends=lay.d == lay.m - 6)


def chebyshev_points(g: int) -> np.ndarray:
    """g Chebyshev-Lobatto points on [0, 1], ends included."""
    return (1.0 - np.cos(np.pi * np.arange(g) / (g - 1))) / 2.0


def _reference(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signs s and weights w >= 0 (sum 1) with sum_i w_i s_i rows_i = 0 (a Remez reference)."""
    _, _, vt = np.linalg.svd(rows.T)
    lam = vt[-1]
    return np.where(lam >= 0, 1.0, -1.0), np.abs(lam) / np.abs(lam).sum()


def _start_rows(lay_qc, m, d, fam, tau, sgn) -> np.ndarray:
    """Constant basis rows (k, k) of a start: z-part of jerk rows without the 1/jmax factor."""
    k = d + 3
    rows = np.zeros((k, k))
    basis = bz.basis_matrix(m, tau)
    extra = {
        ACC: (-1.0, 0.0, 0.0),
        JERK: (0.0, -1.0, 0.0),
        SJ_NONNEG: (0.0, -1.0, 0.0),
        SIGMA_NONNEG: (0.0, 0.0, -1.0),
    }
    for i, f in enumerate(fam):
        if f in (ACC, JERK):
            rows[i, :d] = sgn[i] * basis[i] @ lay_qc[f]
        rows[i, d:] = extra[int(f)]
    return rows


@functools.cache
def layout(degree: int, grid: int, jerk_ends: bool = False) -> Layout:
    """The constant maps of the exact solver for a degree and a grid size (with `jerk_ends`,
    the boundary jerks are fixed too: two fewer free coefficients)."""
    n = degree
    m = n + 1
    _, null = bz.affine_parametrisation(n, jerk_ends)
    d = null.shape[1]
    qc = bz.family_maps(n) @ null
    tau = chebyshev_points(grid)
    bg = bz.basis_matrix(m, tau)
    qg = np.concatenate([bg @ qc[f] for f in range(3)], axis=0)
    ref_tau = chebyshev_points(d + 3)[1:-1]
    ref = bz.basis_matrix(m, ref_tau)
    starts = []
    # (a) acceleration reference, s_j >= 0, sigma >= 0: multipliers w on the reference, and
    # the s_j and sigma weights on the two bounds.
    sign, weight = _reference(ref @ qc[ACC])
    fam = np.r_[np.full(d + 1, ACC), SJ_NONNEG, SIGMA_NONNEG]
    tau_s = np.r_[ref_tau, 0.0, 0.0]
    sgn = np.r_[sign, 1.0, 1.0]
    y_acc = np.r_[weight, 0.0, 0.0]
    y_jerk = np.r_[np.zeros(d + 1), 1.0, 0.0]
    starts.append((fam, tau_s, sgn, y_acc, y_jerk))
    # (b, c) the boundary acceleration at tau = 0 or 1, a jerk reference, sigma >= 0.
    sign, weight = _reference(ref @ qc[JERK])
    for end in (0.0, 1.0):
        fam = np.r_[ACC, np.full(d + 1, JERK), SIGMA_NONNEG]
        tau_s = np.r_[end, ref_tau, 0.0]
        sgn = np.r_[1.0, sign, 1.0]  # the end row's sign is the boundary acceleration's
        y_acc = np.r_[1.0, np.zeros(d + 2)]
        y_jerk = np.r_[0.0, weight, 0.0]
        starts.append((fam, tau_s, sgn, y_acc, y_jerk))
    out = []
    for fam, tau_s, sgn, y_acc, y_jerk in starts:
        rows = _start_rows(qc, m, d, fam, tau_s, sgn)
        out.append((fam.astype(np.int32), tau_s, sgn, y_acc, y_jerk, np.linalg.inv(rows)))
    dq1, dq2 = bz.derivative_power(m, 1), bz.derivative_power(m, 2)
    gaps = np.diff(tau)
    return Layout(
        d=d,
        m=m,
        qc=qc,
        dq1=dq1,
        dq2=dq2,
        qg=qg,
        bg=bg,
        bg1=bz.basis_matrix(m - 1, tau) @ dq1,
        bg2=bz.basis_matrix(m - 2, tau) @ dq2,
        grid_step=np.maximum(np.r_[gaps, 0.0], np.r_[0.0, gaps])[:, None],
        tau=tau,
        half_width=1.05 * float(np.max(np.diff(tau))),
        starts=tuple(out),
    )


class Problem(NamedTuple):
    """A tile of normalised segment LPs, batch-minor (`_rows.normalise` builds it).

    Attributes:
      coef: (3, m + 1, B) family polynomials at z = 0 (acceleration, velocity, jerk).
      scale: (3, B) factor of each family's rows: 1, 1 / vmax, 1 / jmax (normalised limits).
      inv_amax: (B,) 1 / amax (normalised).
      weight: (2, B) objective weights of s_a and s_j.
    """

    coef: jax.Array
    scale: jax.Array
    inv_amax: jax.Array
    weight: jax.Array


class Solution(NamedTuple):
    """The solver's result, batch-minor.

    Attributes:
      x: (k, B) the variables (z, s_a, s_j, sigma).
      violation: (B,) largest row violation the last pricing found (continuous time).
      basis_fam, basis_tau, basis_sgn: (k, B) the final basis rows.
      points: the active points of the local reduction at x (`_merge`), from which
        `_exact` differentiates the solution.
      early: (B,) bool, optimal after the first finish (after `first_pivots`); the others
        ran the later rounds too.
    """

    x: jax.Array
    violation: jax.Array
    basis_fam: jax.Array
    basis_tau: jax.Array
    basis_sgn: jax.Array
    points: _Points
    early: jax.Array


class _State(NamedTuple):
    binv: jax.Array  # (k, k, B) basis inverse: x = binv @ hb
    hb: jax.Array  # (k, B) right-hand sides of the basis rows
    x: jax.Array  # (k, B)
    y: jax.Array  # (k, B) multipliers of the basis rows
    fam: jax.Array  # (k, B) int32
    tau: jax.Array  # (k, B)
    sgn: jax.Array  # (k, B)
    done: jax.Array  # (B,) bool
    pivots: jax.Array  # (B,) int32


class _Row(NamedTuple):
    r: jax.Array  # (B,) residual h - g.x (negative: violated)
    g: jax.Array  # (k, B)
    h: jax.Array  # (B,)
    fam: jax.Array  # (B,) int32
    tau: jax.Array  # (B,)
    sgn: jax.Array  # (B,)


# --------------------------------------------------------------------------- rows


def _extra(fam: jax.Array, inv_amax: jax.Array) -> list[jax.Array]:
    """Coefficients of s_a, s_j, sigma in rows of kind `fam` (module docstring of `_rows`)."""
    one = jnp.ones_like(inv_amax)
    zero = jnp.zeros_like(inv_amax)
    s_a = jnp.where(fam == ACC, -one, jnp.where(fam == AMAX, inv_amax, zero))
    s_j = jnp.where((fam == JERK) | (fam == SJ_NONNEG), -one, jnp.where(fam == JMAX, one, zero))
    poly_or_bound = (fam == ACC) | (fam == JERK) | (fam == SJ_NONNEG)
    sigma = jnp.where(poly_or_bound, zero, -one)
    return [s_a, s_j, sigma]


def _rhs_const(fam: jax.Array, dtype) -> jax.Array:
    return jnp.where((fam == VEL) | (fam == AMAX) | (fam == JMAX), 1.0, 0.0).astype(dtype)


def _select(fam: jax.Array, per_family: list[jax.Array]) -> jax.Array:
    """per_family[fam] elementwise (fam in 0..2; other kinds get family 2's value)."""
    return jnp.where(fam == ACC, per_family[0], jnp.where(fam == VEL, per_family[1], per_family[2]))


def _row_at(lay: Layout, prob: Problem, fam, tau, sgn):
    """Row (k, B) and right-hand side (B,) of a row of any kind at (fam, tau, sgn), each (B,)."""
    basis = jnp.broadcast_to(bz.basis_values(lay.m, tau), (lay.m + 1,) + fam.shape)  # (m + 1, B)
    return _row_of(prob, fam, sgn, basis, _select(fam, _zparts(lay, basis)))


def _zparts(lay: Layout, basis: jax.Array) -> list[jax.Array]:
    """The z-parts (d, ...) of the three families' rows, before scale and sign, at the times
    whose Bernstein basis is `basis` (m + 1, ...): one product (`_kernels.cmv_many`)."""
    return kn.cmv_many([lay.qc[f].T for f in range(3)], basis)


def grid_tables(lay: Layout, dtype) -> tuple:
    """The grid's Bernstein basis (m + 1, g) and the z-part of every grid row before its scale
    and sign, (d, 3 g) family-major, computed at run time as `_row_at` computes them for one
    row, so that a grid row gathered from them has `_row_at`'s bits (`_grid_row`)."""
    # A traced grid (not a constant, which `basis_values` evaluates in NumPy and XLA may fold).
    tau = jax.lax.optimization_barrier(jnp.asarray(lay.tau, dtype))
    basis = bz.basis_values(lay.m, tau)
    return basis, jnp.concatenate(_zparts(lay, basis), axis=1)


def _row_of(prob: Problem, fam, sgn, basis, gz):
    """`_row_at`'s row from the basis at its time (m + 1, ..., B) and the z-part of its family
    (d, ..., B)."""
    dtype = basis.dtype
    poly = fam < 3
    scale = _select(fam, [prob.scale[0], prob.scale[1], prob.scale[2]])
    factor = jnp.where(poly, sgn * scale, 0.0)
    gz = gz * factor
    lead = (1,) * (fam.ndim - 1)  # rows may carry extra leading axes (slots): (..., B)
    coef = [c.reshape(c.shape[:1] + lead + c.shape[1:]) for c in prob.coef]
    off = kn.dot(basis, _select(fam, coef))
    g = jnp.concatenate([gz, jnp.stack(_extra(fam, prob.inv_amax))], axis=0)
    return g, _rhs_const(fam, dtype) - factor * off


def _caps(x: jax.Array, d: int) -> list[jax.Array]:
    """Right-hand bound of each family's rows at x: s_a, 1 + sigma, s_j."""
    return [x[d], 1.0 + x[d + 2], x[d + 1]]


def _scalar_residuals(x, prob: Problem, d: int) -> jax.Array:
    """(2, B) residuals of the AMAX and JMAX rows."""
    return jnp.stack([1.0 + x[d + 2] - x[d] * prob.inv_amax, 1.0 + x[d + 2] - x[d + 1]])


def grid_offsets(lay: Layout, prob: Problem) -> jax.Array:
    """(3 * g, B) family values on the grid at z = 0, family-major."""
    return jnp.concatenate([kn.cmv(lay.bg, prob.coef[f]) for f in range(3)], axis=0)


def _score(f: int, mag: jax.Array, x: jax.Array, prob: Problem, d: int) -> jax.Array:
    """Residual of family-f rows whose scaled value has magnitude `mag` (negative: violated).

    Acceleration rows are bounded by s_a, jerk rows by s_j, velocity rows by 1 + sigma.
    (Pricing the tie-break's rows at a discount was tried and missed more problems.)
    """
    cap = [x[d], 1.0 + x[d + 2], x[d + 1]][f]
    return cap - mag


def _grid_values(lay: Layout, prob: Problem, offsets, x):
    """Family values (3g, B) and pricing scores (3g, B) on the grid at x."""
    g = lay.tau.shape[0]
    d = lay.d
    vals = offsets + kn.cmv(lay.qg, x[:d])
    res = jnp.concatenate(
        [_score(f, jnp.abs(vals[f * g : (f + 1) * g]) * prob.scale[f], x, prob, d)
         for f in range(3)],
        axis=0,
    )
    return vals, res


# --------------------------------------------------------------------------- start and pivot


def _initial_state(lay: Layout, prob: Problem, penalty: float) -> _State:
    """The best of the three constant dual-feasible bases (largest dual objective)."""
    dtype = prob.coef.dtype
    d = lay.d
    batch = prob.coef.shape[-1]
    w_a, w_j = prob.weight[0], prob.weight[1]
    best = None
    for fam_c, tau_c, sgn_c, ya_c, yj_c, binv_c in lay.starts:
        fam = jnp.broadcast_to(jnp.asarray(fam_c)[:, None], (d + 3, batch))
        tau = jnp.broadcast_to(jnp.asarray(tau_c, dtype)[:, None], (d + 3, batch))
        sgn = jnp.broadcast_to(jnp.asarray(sgn_c, dtype)[:, None], (d + 3, batch))
        if fam_c[0] == ACC and fam_c[1] == JERK:  # the boundary-acceleration starts
            end = prob.coef[ACC, 0] if tau_c[0] == 0.0 else prob.coef[ACC, -1]
            sgn = sgn.at[0].set(jnp.where(end >= 0, 1.0, -1.0).astype(dtype))
        y = jnp.asarray(ya_c, dtype)[:, None] * w_a + jnp.asarray(yj_c, dtype)[:, None] * w_j
        y = y.at[-1].add(penalty)  # the sigma >= 0 row carries the least-violation weight
        # The points as a constant column: their basis is computed once, at trace time.
        _, hb = _row_at(lay, prob, fam, jnp.asarray(tau_c, dtype)[:, None], sgn)
        dual = -kn.dot(hb, y)
        # The z-columns of jerk rows carry 1 / jmax: binv = S^-1 binv_c, S = diag(1/jmax on z).
        unscale = jnp.concatenate([jnp.broadcast_to(1.0 / prob.scale[2], (d, batch)),
                                   jnp.ones((3, batch), dtype)])
        has_jerk = bool(np.any(fam_c == JERK))
        binv = jnp.asarray(binv_c, dtype)[:, :, None]
        if has_jerk:
            binv = binv * unscale[:, None, :]
        else:
            binv = jnp.broadcast_to(binv, (d + 3, d + 3, batch))
        cand = (binv, hb, y, fam, tau, sgn, dual)
        if best is None:
            best = cand
        else:
            take = cand[-1] > best[-1]
            best = tuple(jnp.where(take, a, b) for a, b in zip(cand, best, strict=True))
    binv, hb, y, fam, tau, sgn, _ = best
    x = kn.mv(binv, hb)
    return _State(binv, hb, x, y, fam, tau, sgn, jnp.zeros((batch,), bool),
                  jnp.zeros((batch,), jnp.int32))


def _tolerance(dtype) -> float:
    """Residual below which a row counts as violated (normalised units)."""
    return 1e-11 if dtype == jnp.float64 else 1e-6


class _Update(NamedTuple):
    """A pivot's rank-one change of the basis inverse: binv - colp w' (see `_plan`)."""

    colp: jax.Array  # (k, B)
    w: jax.Array  # (k, B)


def _no_update(st: _State) -> _Update:
    return _Update(jnp.zeros_like(st.x), jnp.zeros_like(st.x))


def _plan(st: _State, row: _Row, tol: float, may_finish=True) -> tuple[_State, _Update]:
    """One dual simplex pivot: `row` enters, the ratio test picks the row that leaves.

    A segment whose row is not violated is finished where `may_finish` (scalar bool) holds:
    a re-priced row (`_repriced_row`) that is not violated proves nothing about the maxima.

    Returns the state with its multipliers and basis rows already changed, and the rank-one
    change of the inverse that `_apply` makes. Pivots run as a loop that carries the pending
    change to the next trip: values that cross a loop boundary are stored once, where XLA
    would otherwise fuse the ratio test into every element of the k x k update and compute it
    k^2 times (XLA:CPU, jaxlib 0.10).
    """
    dtype = st.x.dtype
    k = st.x.shape[0]
    d = k - 3
    # A row already in the basis is satisfied up to the rounding of x: it never enters again.
    in_basis = (st.fam == row.fam[None]) & (st.sgn == row.sgn[None])
    in_basis = in_basis & (jnp.abs(st.tau - row.tau[None]) <= 1e-7)
    in_basis = kn.lead_max(in_basis.astype(dtype)) > 0
    # Residuals are in units of the row's bound (s_a for acceleration rows).
    scale = jnp.where(row.fam == ACC, jnp.maximum(1.0, jnp.abs(st.x[d])), 1.0)
    viol = (row.r < -tol * scale) & ~st.done & ~in_basis
    alpha = kn.mtv(st.binv, row.g)  # the entering row = sum_i alpha_i (basis row i)
    small = (1e-9 if dtype == jnp.float64 else 1e-5) * kn.lead_max(jnp.abs(alpha))
    pos = alpha > small
    ratio = jnp.where(pos, st.y / jnp.where(pos, alpha, 1.0), jnp.inf)
    theta, p = kn.lead_argmin(ratio)
    ok = viol & jnp.isfinite(theta)
    sel = jnp.arange(k, dtype=jnp.int32)[:, None] == p[None, :]
    onehot = sel.astype(dtype)
    alpha_p = jnp.where(ok, kn.dot(alpha, onehot), 1.0)
    colp = kn.mv(st.binv, onehot)
    step = jnp.where(ok, 1.0 / alpha_p, 0.0)
    theta = jnp.where(ok, theta, 0.0)
    put = sel & ok[None]
    new = _State(
        binv=st.binv,
        hb=jnp.where(put, row.h, st.hb),
        x=st.x,
        y=jnp.maximum(jnp.where(put, theta, st.y - theta * alpha), 0.0),
        fam=jnp.where(put, row.fam, st.fam),
        tau=jnp.where(put, row.tau, st.tau),
        sgn=jnp.where(put, row.sgn, st.sgn),
        done=st.done | (~viol & may_finish),
        pivots=st.pivots + ok.astype(jnp.int32),
    )
    return new, _Update(colp, (alpha - onehot) * step[None])


def _apply(st: _State, upd: _Update) -> _State:
    """The pending rank-one change of the basis inverse, and x from it."""
    binv = st.binv - upd.colp[:, None] * upd.w[None]
    return st._replace(binv=binv, x=kn.mv(binv, st.hb))


def _pivot_loop(st: _State, price, count, tol: float) -> _State:
    """Pivots with entering rows from `price(state) -> _Row` until every segment is finished
    or `count` trips are reached.

    The grid stage's loop over a chunk before it ran as jobs (`_grid_jobs`, whose trips are
    this loop's); kept as their reference (tests/test_core.py compares the two bit for bit,
    bench/grid_jobs.py times the two)."""
    carry = (st, _no_update(st), jnp.int32(0))

    def body(carry):
        st, upd, it = carry
        applied = _apply(st, upd)
        # The first trip has no pending change and prices at the state's own x: after
        # `refine` that x meets the basis rows, where binv @ hb carries the product-form
        # inverse's drift. Priced at the drifted x, a float32 exchange could find a basis row
        # "violated", skip it as already in the basis and stop with a real violation elsewhere
        # (2.3 % over vmax, tuning set problem 975, bench/core_quality.py).
        st = applied._replace(x=jnp.where(it == 0, st.x, applied.x))
        st, upd = _plan(st, price(st), tol)
        return st, upd, it + 1

    def cond(carry):
        st, _, it = carry
        return jnp.any(~st.done) & (it < count)

    st, upd, _ = jax.lax.while_loop(cond, body, carry)
    return _apply(st, upd)


def _priced_pivots(lay: Layout, prob: Problem, st: _State, price, count, tol: float,
                   points=None, repriced: int = 0):
    """`count` pivots priced by `price`, `refine` (one step), and the continuous violation at
    the refined x: (state, (2, B) residuals; row 0 that violation, >= 0).

    The violation is the pricing of one more trip, without its pivot: one traced copy of the
    candidates' pricing serves both (a `continuous_violation` after the loop compiled a second
    copy of every kernel of `_candidates`).

    `points`: (x (2, k, B), fam, tau, sgn (2, k, B), use scalar bool). Where `use` holds, trip
    i prices the state at x[i] with basis rows (fam, tau, sgn)[i] instead, without a pivot
    (the state's `done` must be all True) and without `refine`: with `count` = 1 this is the
    pricing of the Newton finish's two points, rows 0 and 1 of the residuals (`_rounds`),
    by the same traced copy of the candidates' pricing as the pivots'.

    `repriced` > 0: `price(state)` returns (row, `_Priced` candidates), and of every
    `repriced + 1` pivots the first is priced by `price` and the others by `_repriced_row`
    on its candidates (module docstring, multiple pricing); the last trip and the finish's
    points are always priced in full."""

    def body(it, carry):
        st, upd, r, priced = carry
        applied = _apply(st, upd)
        # As in `_pivot_loop`: the first trip prices at the state's own (refined) x.
        st = applied._replace(x=jnp.where(it == 0, st.x, applied.x))
        last = it == count
        slot = 0
        refine_here = last
        if points is not None:
            px, pfam, ptau, psgn, use = points
            slot = jnp.where(use, jnp.minimum(it, 1), 0)
            st = st._replace(x=jnp.where(use, px[slot], st.x),
                             fam=jnp.where(use, pfam[slot], st.fam),
                             tau=jnp.where(use, ptau[slot], st.tau),
                             sgn=jnp.where(use, psgn[slot], st.sgn))  # fmt: skip
            refine_here = last & ~use
        st = jax.lax.cond(refine_here, lambda s: refine(lay, prob, s, steps=1), lambda s: s, st)
        if repriced:
            full = (it % (repriced + 1) == 0) | last
            if points is not None:
                full = full | use
            row, priced = jax.lax.cond(
                full, lambda s, _: price(s), lambda s, p: (_repriced_row(lay, prob, s.x, p), p),
                st, priced)  # fmt: skip
            new, new_upd = _plan(st, row, tol, full)
        else:
            row = price(st)
            new, new_upd = _plan(st, row, tol)
        st, upd = jax.lax.cond(last, lambda: (st, _no_update(st)), lambda: (new, new_upd))
        return st, upd, r.at[slot].set(row.r), priced

    r0 = jnp.zeros((2,) + st.done.shape, st.x.dtype)
    # The first trip prices in full: any value of the right shape starts the carry. Written
    # out, not `jax.eval_shape(price)`, which traced the whole pricing once more (about 0.2 s
    # of a first call's tracing in a check run, on its critical path); the loop refuses a
    # carry whose shapes differ from what `price` returns.
    priced = _no_priced(st) if repriced else None
    st, _, r, _ = jax.lax.fori_loop(0, count + 1, body, (st, _no_update(st), r0, priced))
    return st, jnp.maximum(-r, 0.0)


def _grid_pick(lay: Layout, prob: Problem, offsets, x) -> tuple:
    """The most violated grid row (or scalar row) at x: its residual, kind, index among the grid
    rows (a scalar row's clipped to the last), sign and time, each (B,)."""
    dtype = x.dtype
    g = lay.tau.shape[0]
    vals, res = _grid_values(lay, prob, offsets, x)
    allres = jnp.concatenate([res, _scalar_residuals(x, prob, lay.d)], axis=0)
    r, q = kn.lead_argmin(allres)
    fam = jnp.where(q < 3 * g, q // g, AMAX + (q - 3 * g)).astype(jnp.int32)
    qc = jnp.clip(q, 0, 3 * g - 1)
    val = jnp.take_along_axis(vals, qc[None], axis=0)[0]
    sgn = jnp.where(val >= 0, 1.0, -1.0).astype(dtype)
    tau = jnp.asarray(np.tile(lay.tau, 3), dtype)[qc]
    return r, fam, qc, sgn, tau


def _grid_row(lay: Layout, prob: Problem, offsets, x, tables) -> _Row:
    """The most violated grid row (or scalar row) at x (`_grid_pick`), gathered from `tables`
    (`grid_tables`): the bits of `_row_at` at its grid point without a product per pivot (an
    XLA:CPU dot cost 7-9 us to call on 64 segments in a profiler check run, README)."""
    basis_g, zparts_g = tables
    r, fam, qc, sgn, tau = _grid_pick(lay, prob, offsets, x)
    # A scalar row takes the last grid point's jerk row times a zero factor, as `_row_at` does
    # at its clipped time.
    basis = jnp.take(basis_g, qc % lay.tau.shape[0], axis=1)
    g_row, h = _row_of(prob, fam, sgn, basis, jnp.take(zparts_g, qc, axis=1))
    return _Row(r, g_row, h, fam, tau, sgn)


# --------------------------------------------------------------------------- continuous time


def family_coefs(lay: Layout, prob: Problem, x: jax.Array) -> list[jax.Array]:
    """The three family polynomials at x, each times its row scale: (m + 1, B) each."""
    z = x[: lay.d]
    parts = kn.cmv_many([lay.qc[f] for f in range(3)], z)
    return [(prob.coef[f] + parts[f]) * prob.scale[f] for f in range(3)]


def candidate_polys(lay: Layout, coefs: list[jax.Array], fam: jax.Array) -> tuple:
    """Per-candidate polynomials of families `fam` (C, B) and their first two tau-derivatives:
    ((m + 1, C, B), (m, C, B), (m - 1, C, B)).

    The derivative coefficients are computed once per family and then selected: a polish step
    evaluates them for every candidate, and there are ~4 times more candidates than families.
    """
    orders = [coefs, kn.cmv_each(lay.dq1, coefs), kn.cmv_each(lay.dq2, coefs)]
    return tuple(_select(fam[None], [c[:, None] for c in per]) for per in orders)


def _evaluate(lay: Layout, polys: tuple, tau, orders):
    """Values (and tau-derivatives) of per-candidate polynomials (`candidate_polys`) at tau."""
    return [kn.dot(bz.basis_values(lay.m - order, tau), polys[order]) for order in orders]


def polish(lay: Layout, polys: tuple, tau, sgn, steps: int):
    """Times of the maxima of sgn * p near tau, within tau -+ the polish bracket, for the
    per-candidate polynomials p (`candidate_polys`).

    Newton's method on the derivative where the curvature is negative, a step of the bracket's
    width in the ascent direction otherwise; every iterate is clipped to the bracket, so a
    maximum at an end of the bracket (or of [0, 1]) is found as that end.
    """
    hw = lay.half_width
    lo = jnp.clip(tau - hw, 0.0, 1.0)
    hi = jnp.clip(tau + hw, 0.0, 1.0)
    # A loop, not unrolled: 29 fewer kernels in the exact solve's tile-64 programme, the same
    # bits, and no measurable cost now (one segment: 1.63 against 1.78 ms per call of the
    # tile programme, tile of 8: 9.1 against 8.8 ms; medians of 10 interleaved blocks, one
    # process, a check run). An earlier planner's trips cost ~1.5 ms more per call as a loop.
    def step(_, tau):
        d1, d2 = _evaluate(lay, polys, tau, (1, 2))
        curv = sgn * d2
        newton = -d1 / jnp.where(curv < 0, d2, 1.0)
        # Ascent direction; at a stationary point that is not a maximum (a boundary state at
        # its limit with zero slope, say) step into the interval.
        up = jnp.sign(sgn * d1)
        up = jnp.where(up == 0, jnp.where(tau < 0.5, 1.0, -1.0), up)
        return jnp.clip(tau + jnp.where(curv < 0, newton, up * hw), lo, hi)

    return jax.lax.fori_loop(0, steps, step, tau)


def _grid_estimate(lay: Layout, prob: Problem, f: int, vals, slopes, x) -> jax.Array:
    """(g, B) residuals of family f's largest |value| near each grid point, by a quadratic model.

    At grid point i, with value v, slope v' and curvature v'' of the (row-scaled) polynomial,
    the maximum nearby is estimated as |v| plus the gain of the quadratic Taylor model within
    one grid spacing, where the curvature bends back toward zero (sign(v) v'' < 0); elsewhere
    it is the grid value. An estimate, not a bound: it only chooses which grid point is
    polished, and the polished maximum's true value is what is priced. With it a maximum
    between grid points and over the limit is seen where another grid point is the most
    violated: pricing only that one per family missed such maxima (seed 7, problem 5 of
    bench/core_quality.py, tests/test_core.py: |v| 2.9 % over vmax between two grid points, the
    plan infeasible in float64).

    `slopes`: the polynomial's first and second tau-derivatives on the grid, (g, B) each
    (`_candidates` computes the three families' in one product).
    """
    dtype = x.dtype
    d1, d2 = slopes
    v = vals * prob.scale[f]
    side = jnp.where(v >= 0, 1.0, -1.0).astype(dtype)
    bends = side * d2 < 0
    h = jnp.asarray(lay.grid_step, dtype)
    step = jnp.clip(-d1 / jnp.where(bends, d2, 1.0), -h, h)
    gain = jnp.where(bends, side * (d1 * step + 0.5 * d2 * step * step), 0.0)
    return _score(f, jnp.abs(v) + jnp.maximum(gain, 0.0), x, prob, lay.d)


def _candidates(lay: Layout, prob: Problem, offsets, st: _State, steps: int):
    """Polished candidate maxima: (fam, tau, sgn, residual), each (C, B), C = 9 + k.

    The candidates are the maxima near each polynomial basis row and, per family, near three
    grid points: the most violated one, that of `_grid_estimate`'s most violated maximum, and
    that of its most violated maximum away from the family's basis rows of the same sign
    (farther than the polish bracket), each located by `polish`. The first two often lie
    next to a basis row at its limit (an active maximum, priced already by that row's
    candidate); then a maximum over the limit elsewhere went unpriced without the third: 0.7 %
    over jmax between two grid points, the plan certified infeasible where the dense LP
    solves it with a 0.5 % margin (float32, `reference.random_problems(3, 4096)` problem
    3088; README). The third in place of the most violated grid point planned a float32
    problem 0.33 % above the optimum (`bench/core_quality.py`, seed 0, problem 45).
    """
    x = st.x
    d = lay.d
    g = lay.tau.shape[0]
    vals, res = _grid_values(lay, prob, offsets, x)
    coefs = family_coefs(lay, prob, x)
    # The three families' slopes and curvatures on the grid in one product (`_grid_estimate`).
    g1g2 = kn.cmv_each(np.concatenate([lay.bg1, lay.bg2]), coefs)
    gfam, gtau, gsgn = [], [], []
    for f in range(3):
        rows = slice(f * g, (f + 1) * g)
        # Three grid candidates per family: the most violated grid point, and the grid points
        # whose neighbourhood holds the most violated maximum by a quadratic model
        # (`_grid_estimate`), among all grid points and among those away from the family's
        # basis rows of the same sign.
        est = _grid_estimate(lay, prob, f, vals[rows], (g1g2[f][:g], g1g2[f][g:]), x)
        side = jnp.where(vals[rows] >= 0, 1.0, -1.0)
        near = (
            (st.fam == f)[None] & (st.sgn[None] == side[:, None])
            & (jnp.abs(jnp.asarray(lay.tau, x.dtype)[:, None, None] - st.tau[None])
               <= lay.half_width)
        )  # (g, k, B)
        for r in (res[rows], est, jnp.where(jnp.any(near, axis=1), jnp.inf, est)):
            _, i = kn.lead_argmin(r)
            v = jnp.take_along_axis(vals[rows], i[None], axis=0)[0]
            gfam.append(jnp.full_like(i, f))
            gtau.append(jnp.asarray(lay.tau, x.dtype)[i])
            gsgn.append(jnp.where(v >= 0, 1.0, -1.0).astype(x.dtype))
    poly = st.fam < 3
    fam = jnp.concatenate([jnp.stack(gfam), jnp.where(poly, st.fam, ACC)], axis=0)
    tau = jnp.concatenate([jnp.stack(gtau), st.tau], axis=0)
    sgn = jnp.concatenate([jnp.stack(gsgn), st.sgn], axis=0)
    polys = candidate_polys(lay, coefs, fam)
    tau = polish(lay, polys, tau, sgn, steps)
    (val,) = _evaluate(lay, polys, tau, (0,))
    mag = sgn * val
    score = _select(fam, [_score(f, mag, x, prob, d) for f in range(3)])
    valid = jnp.concatenate([jnp.ones((len(gfam),) + poly.shape[1:], bool), poly], axis=0)
    resid = jnp.where(valid, score, jnp.inf)
    return fam, tau, sgn, resid


class _Priced(NamedTuple):
    """A pricing's candidate rows (`_candidates`), re-priced at a later x by `_repriced_row`."""

    g: jax.Array  # (k, C, B)
    h: jax.Array  # (C, B); +inf where the candidate is not a row (a non-polynomial slot)
    fam: jax.Array  # (C, B) int32
    tau: jax.Array  # (C, B)
    sgn: jax.Array  # (C, B)


def _no_priced(st: _State) -> _Priced:
    """Zeros shaped as the `_Priced` rows of a pricing at `st`: C = 9 + k candidates
    (`_candidates`: three grid points per family, then the basis rows)."""
    k, batch = st.x.shape
    c = 3 * 3 + k
    zero = jnp.zeros((c, batch), st.x.dtype)
    return _Priced(jnp.zeros((k, c, batch), st.x.dtype), zero, jnp.zeros((c, batch), jnp.int32),
                   zero, zero)  # fmt: skip


def _continuous_row(lay: Layout, prob: Problem, offsets, st: _State, steps: int,
                    keep: bool = False):
    """The most violated row in continuous time among the polished candidates; with `keep`,
    (that row, the candidates as `_Priced` rows)."""
    fam, tau, sgn, resid = _candidates(lay, prob, offsets, st, steps)
    row = _most_violated(lay, prob, st.x, fam, tau, sgn, resid)
    if not keep:
        return row
    g, h = _row_at(lay, prob, fam, tau, sgn)
    return row, _Priced(g, jnp.where(jnp.isfinite(resid), h, jnp.inf), fam, tau, sgn)


def _repriced_row(lay: Layout, prob: Problem, x, priced: _Priced) -> _Row:
    """The most violated at x of a past pricing's candidate rows (and the scalar rows)."""
    resid = priced.h - kn.dot(priced.g, x[:, None])
    return _most_violated(lay, prob, x, priced.fam, priced.tau, priced.sgn, resid)


def _most_violated(lay: Layout, prob: Problem, x, fam, tau, sgn, resid) -> _Row:
    """The row of least residual among candidate rows (C, B) and the scalar rows."""
    allres = jnp.concatenate([resid, _scalar_residuals(x, prob, lay.d)], axis=0)
    r, q = kn.lead_argmin(allres)
    c = resid.shape[0]
    qc = jnp.clip(q, 0, c - 1)[None]
    fam_q = jnp.where(q < c, jnp.take_along_axis(fam, qc, axis=0)[0], AMAX + q - c)
    fam_q = fam_q.astype(jnp.int32)
    tau_q = jnp.take_along_axis(tau, qc, axis=0)[0]
    sgn_q = jnp.take_along_axis(sgn, qc, axis=0)[0]
    g_row, h = _row_at(lay, prob, fam_q, tau_q, sgn_q)
    return _Row(r, g_row, h, fam_q, tau_q, sgn_q)


def continuous_violation(lay: Layout, prob: Problem, offsets, st: _State, steps: int):
    """(B,) largest row violation over the polished candidates at the state's x (>= 0)."""
    _, _, _, resid = _candidates(lay, prob, offsets, st, steps)
    worst = jnp.minimum(kn.lead_min(resid), kn.lead_min(_scalar_residuals(st.x, prob, lay.d)))
    return jnp.maximum(-worst, 0.0)


def refine(lay: Layout, prob: Problem, st: _State, steps: int = 2) -> _State:
    """Iterative refinement of x = basis^-1 hb with the basis rows recomputed from their times.

    The product-form inverse accumulates rounding over the pivots (float32 most of all); the
    residual of the basis rows, computed afresh, and a correction through the same inverse
    bring the active rows back to equality up to rounding.
    """
    gb, hb = _row_at(lay, prob, st.fam, st.tau, st.sgn)  # (k vars, k slots, B), (k slots, B)
    gb = jnp.moveaxis(gb, 1, 0)  # (k slots, k vars, B)
    x = st.x
    for _ in range(steps):
        resid = hb - kn.mv(gb, x)
        x = x + kn.mv(st.binv, resid)
    x = jnp.where(jnp.all(jnp.isfinite(x), axis=0), x, st.x)
    return st._replace(x=x, hb=hb)


def _reinverts(settings: ExchangeSettings, dtype) -> bool:
    """`settings.reinvert` in float32; never in float64, whose product-form inverse stays
    accurate (the quality sets' plans were the same with and without, and the fresh inverses
    cost 14 % of the exact mode's speed there: README, "Throughput, compilation and
    memory")."""
    return bool(settings.reinvert) and dtype == jnp.float32


def reinvert(lay: Layout, prob: Problem, st: _State) -> _State:
    """The basis inverse computed afresh from the basis rows (`_kernels.inverse_small`), and x
    from it. The product-form inverse carries the rounding of every pivot since the start;
    `refine` corrects x through that same inverse, which is not enough where it has drifted
    far (float32). A segment whose basis gives a non-finite inverse keeps its own."""
    gb, hb = _row_at(lay, prob, st.fam, st.tau, st.sgn)  # (k vars, k slots, B), (k slots, B)
    binv = kn.inverse_small(jnp.moveaxis(gb, 1, 0))  # (k vars, k slots, B)
    ok = jnp.all(jnp.isfinite(binv), axis=(0, 1))
    binv = jnp.where(ok, binv, st.binv)
    return st._replace(binv=binv, hb=jnp.where(ok, hb, st.hb),
                       x=jnp.where(ok, kn.mv(binv, hb), st.x))  # fmt: skip


# --------------------------------------------------------------------------- Newton finish


class _Points(NamedTuple):
    """Active points of the local reduction, one per basis slot (k, B) each."""

    # int32: 0 unused, 1 interior (tau free), 2 fixed (end or scalar row), 3 end slope
    kind: jax.Array
    fam: jax.Array
    tau: jax.Array
    sgn: jax.Array
    y: jax.Array


_MERGE = 1e-3  # basis rows of one family and sign whose polished maxima are this close: one point


def _merge(st: _State, tau: jax.Array) -> _Points:
    """Active points from the basis rows, with `tau` their polished maxima.

    Rows of one family and sign at the same maximum become one point carrying their summed
    multiplier. At an end of the interval such a pair is the end value and the end slope (for
    acceleration and jerk; the velocity's end values and slopes are fixed by the boundary
    states); in the interior the pair is the maximum, whose time becomes an unknown.
    """
    dtype = st.x.dtype
    k = st.fam.shape[0]
    fam, sgn = st.fam, st.sgn
    poly = fam < 3
    end = poly & ((tau <= 0.0) | (tau >= 1.0))
    kind = jnp.where(poly & ~end, 1, 2)
    iota = jnp.arange(k, dtype=jnp.int32)[:, None]

    def merge_into_first(j, carry):
        # Row j joins the first earlier row i of its family and sign at the same maximum (the
        # order of a sequential pairwise merge, vectorised over i).
        kind, tau, y = carry
        kind_j, tau_j, y_j = kind[j], tau[j], y[j]
        live = (kind != 0) & (kind != 3)
        same = (
            (iota < j) & poly & poly[j][None] & (fam == fam[j][None]) & (sgn == sgn[j][None])
            & (jnp.abs(tau - tau_j[None]) < _MERGE) & live & ((kind_j != 0) & (kind_j != 3))[None]
        )
        first = same & (jnp.cumsum(same.astype(jnp.int32), axis=0) == 1)
        hit = jnp.any(first, axis=0)
        end_i = kn.lead_max(jnp.where(first, end, False).astype(jnp.int32)) > 0
        tau_i = kn.lead_sum(jnp.where(first, tau, 0.0))
        fam_j = fam[j]
        at_end = end_i | end[j]
        slope = at_end & (fam_j != VEL)
        t_end = jnp.where(end_i, tau_i, tau_j)
        tau = jnp.where(first & at_end[None], t_end[None], tau)
        kind = jnp.where(first & at_end[None], 2, kind)
        y = jnp.where(first, y + y_j[None], y)
        tau = tau.at[j].set(jnp.where(hit & slope, t_end, tau_j))
        kind = kind.at[j].set(jnp.where(hit, jnp.where(slope, 3, 0), kind_j))
        y = y.at[j].set(jnp.where(hit, 0.0, y_j))
        return kind, tau, y

    kind, tau, y = jax.lax.fori_loop(1, k, merge_into_first, (kind, tau, st.y))
    return _Points(kind.astype(jnp.int32), fam, tau, sgn, y.astype(dtype))


def _poly_derivative_rows(lay: Layout, prob: Problem, fam, tau, sgn, order: int):
    """z-part (d, k, B) and polynomial right-hand side (k, B) of the order-th tau-derivative."""
    dm = lay.dq1 if order == 1 else lay.dq2
    basis = bz.basis_values(lay.m - order, tau)  # (m + 1 - order, k, B)
    poly = fam < 3
    scale = _select(fam, [prob.scale[0], prob.scale[1], prob.scale[2]])
    factor = jnp.where(poly, sgn * scale, 0.0)
    zparts = kn.cmv_many([(dm @ lay.qc[f]).T for f in range(3)], basis)
    offs = [kn.dot(basis, c[:, None]) for c in kn.cmv_each(dm, [prob.coef[f] for f in range(3)])]
    return _select(fam, zparts) * factor, _select(fam, offs) * factor


def _newton_step(lay: Layout, prob: Problem, x, pts: _Points, cost, linear: bool = False):
    """One Newton step on the optimality system of the local reduction (module docstring).
    `linear`: solve the KKT system with `kn.solve_small_linear`, whose derivatives are solves
    (`_exact`'s derivative), instead of `kn.solve_small` (looked up when traced, as every
    kernel, so that a bench can patch either)."""
    dtype = x.dtype
    k = x.shape[0]
    g0, h0 = _row_at(lay, prob, pts.fam, pts.tau, pts.sgn)  # (k vars, k slots, B), (k slots, B)
    g1z, h1 = _poly_derivative_rows(lay, prob, pts.fam, pts.tau, pts.sgn, 1)
    g2z, h2 = _poly_derivative_rows(lay, prob, pts.fam, pts.tau, pts.sgn, 2)
    pad = jnp.zeros((3,) + pts.tau.shape, dtype)
    g1 = jnp.concatenate([g1z, pad], axis=0)
    g2 = jnp.concatenate([g2z, pad], axis=0)
    xs = x[:, None]
    f2 = kn.lead_sum(g0 * xs) - h0  # constraint values at the points, (k slots, B)
    f3 = kn.lead_sum(g1 * xs) + h1  # their tau-slopes (h's polynomial part enters with -)
    kap = kn.lead_sum(g2 * xs) + h2  # and curvatures
    interior = (pts.kind == 1) & (kap < 0)
    slope = pts.kind == 3
    side = jnp.where(pts.tau < 0.5, 1.0, -1.0).astype(dtype)
    active = pts.kind != 0
    safe_k = jnp.where(interior, kap, -1.0)
    coeff = jnp.where(slope[None], side[None] * g1, g0)
    rowv = jnp.where(interior[None], g0 - (f3 / safe_k)[None] * g1, coeff)
    rhs2 = jnp.where(interior, -f2 + f3 * f3 / safe_k, jnp.where(slope, -side * f3, -f2))
    yw = jnp.where(interior, pts.y / safe_k, 0.0)
    hess = -kn.lead_sum(jnp.moveaxis(g1[:, None] * g1[None, :] * yw[None, None], 2, 0))
    r1 = -cost - kn.lead_sum(jnp.moveaxis(coeff * pts.y[None], 1, 0))
    r1 = r1 + kn.lead_sum(jnp.moveaxis(g1 * (yw * f3)[None], 1, 0))
    eye = jnp.broadcast_to(jnp.eye(k, dtype=dtype)[:, :, None], (k, k) + x.shape[1:])
    top = jnp.concatenate([hess, jnp.where(active[None], coeff, 0.0)], axis=1)
    rowsv = jnp.moveaxis(rowv, 0, 1)  # (k slots, k vars, B)
    bottom = jnp.concatenate(
        [jnp.where(active[:, None], rowsv, 0.0), jnp.where(active[:, None], 0.0, eye)], axis=1
    )
    kkt = jnp.concatenate([top, bottom], axis=0)
    rhs = jnp.concatenate([r1, jnp.where(active, rhs2, -pts.y)], axis=0)
    sol = (kn.solve_small_linear if linear else kn.solve_small)(kkt, rhs)
    dx, dy = sol[:k], sol[k:]
    dtau = -(f3 + kn.lead_sum(g1 * dx[:, None])) / safe_k
    dtau = jnp.clip(dtau, -lay.half_width, lay.half_width)
    tau = jnp.where(interior, jnp.clip(pts.tau + dtau, 0.0, 1.0), pts.tau)
    return x + dx, pts._replace(tau=tau, y=pts.y + dy)


def cost_vector(prob: Problem, d: int, penalty: float) -> jax.Array:
    """(k, B) objective c of x = (z, s_a, s_j, sigma): 0 on z, the weights, the penalty."""
    shape = prob.weight.shape[1:]
    dtype = prob.weight.dtype
    return jnp.concatenate(
        [jnp.zeros((d,) + shape, dtype), prob.weight, jnp.full((1,) + shape, penalty, dtype)]
    )


def active_points(lay: Layout, prob: Problem, st: _State, settings) -> _Points:
    """The basis rows' polished maxima, merged into the active points of the local reduction."""
    poly = st.fam < 3
    polys = candidate_polys(lay, family_coefs(lay, prob, st.x), jnp.where(poly, st.fam, ACC))
    tau = polish(lay, polys, st.tau, st.sgn, 2 * settings.polish_steps)
    return _merge(st, jnp.where(poly, tau, st.tau))


def newton_finish(lay: Layout, prob: Problem, st: _State, settings, pts=None) -> tuple:
    """Newton's point from the exchange's basis: (x, finite, objective, active points); where
    Newton's steps left a non-finite x (finite False), x is the exchange's."""
    d = lay.d
    if pts is None:
        pts = active_points(lay, prob, st, settings)
    cost = cost_vector(prob, d, settings.penalty)
    x, pts = jax.lax.fori_loop(
        0, settings.newton_steps,
        lambda _, c: _newton_step(lay, prob, c[0], c[1], cost), (st.x, pts),
    )
    finite = jnp.all(jnp.isfinite(x), axis=0)
    x = jnp.where(finite, x, st.x)
    return x, finite, kn.lead_sum(cost * x), pts


def _violations(lay: Layout, prob: Problem, offsets, st: _State, points: list, steps: int):
    """(n, B) continuous violations of st with each of n (x, fam, tau, sgn), by one traced copy
    of the candidates' pricing: a loop over them (two calls of `continuous_violation` compiled
    every candidate kernel twice)."""
    stacked = [jnp.stack(a) for a in zip(*points, strict=True)]

    def body(i, out):
        x, fam, tau, sgn = (a[i] for a in stacked)
        viol = continuous_violation(
            lay, prob, offsets, st._replace(x=x, fam=fam, tau=tau, sgn=sgn), steps
        )
        return out.at[i].set(viol)

    out = jnp.zeros((len(points),) + st.done.shape, st.x.dtype)
    return jax.lax.fori_loop(0, len(points), body, out)


# --------------------------------------------------------------------------- driver


class _Prepared(NamedTuple):
    """The finish before its pricing (`_finish_prepare`): the refined exchange state, its active
    points and objective, and Newton's point (x, finite, objective, active points)."""

    st: _State
    pts: _Points
    obj: jax.Array
    x_n: jax.Array
    finite: jax.Array
    obj_n: jax.Array
    pts_n: _Points


def _no_prepared(best: _State) -> _Prepared:
    """Zeros shaped as `_finish_prepare`'s output for `best` (the rounds' loop starts its carry
    with them; written out, not `jax.eval_shape`, which traced the finish once more: about
    0.3 s of a first call's tracing in a check run)."""
    st = jax.tree_util.tree_map(jnp.zeros_like, best)
    ints = jnp.zeros_like(best.fam)
    pts = _Points(ints, ints, st.tau, st.tau, st.tau)
    scalar = st.x[0]
    return _Prepared(st, pts, scalar, st.x, jnp.zeros_like(best.done), scalar, pts)


def _finish_prepare(lay, prob, best: _State, settings) -> _Prepared:
    """`_finish` up to its pricing: refinement, active points, Newton's steps."""
    st = refine(lay, prob, best)
    pts = active_points(lay, prob, st, settings)
    cost = cost_vector(prob, lay.d, settings.penalty)
    obj = kn.lead_sum(cost * st.x)
    x_n, finite, obj_n, pts_n = newton_finish(lay, prob, st, settings, pts)
    return _Prepared(st, pts, obj, x_n, finite, obj_n, pts_n)


def _finish_points(prep: _Prepared) -> list:
    """The two points the finish prices: the exchange's x at its basis rows, Newton's at its."""
    st, pts_n = prep.st, prep.pts_n
    return [(st.x, st.fam, st.tau, st.sgn), (prep.x_n, pts_n.fam, pts_n.tau, pts_n.sgn)]


def meets_rows(lay: Layout, x: jax.Array, viol: jax.Array) -> jax.Array:
    """(B,) whether x, whose continuous violation is `viol`, meets every row to within 10 x the
    tolerance (relative to s_a where s_a > 1, as the acceleration rows' residuals): `_finish`'s
    test of an optimal plan."""
    return viol <= 10 * _tolerance(x.dtype) * jnp.maximum(1.0, jnp.abs(x[lay.d]))


def _finish_select(lay, best: _State, best_v, prep: _Prepared, viol, viol_n) -> tuple:
    """`_finish` after its pricing: `viol` and `viol_n` the continuous violations of the
    exchange's refined x and of Newton's, each priced at its own points."""
    tol = _tolerance(best.x.dtype)
    st, pts, obj = prep.st, prep.pts, prep.obj
    viol_n = jnp.where(prep.finite, viol_n, jnp.inf)
    # Newton's point replaces the exchange's where it is no more violated and no worse.
    no_worse = prep.obj_n <= obj + 1e3 * tol * (1 + jnp.abs(obj))
    take = (viol_n <= jnp.maximum(viol, 10 * tol)) & no_worse
    take = take | (viol_n < 0.25 * viol)
    x = jnp.where(take, prep.x_n, st.x)
    obj_x = jnp.where(take, prep.obj_n, obj)
    viol = jnp.where(take, viol_n, viol)
    pts = jax.tree_util.tree_map(lambda a, b: jnp.where(take, a, b), prep.pts_n, pts)
    # The fallback to the best round's x, and whether the result is optimal (`_finish`).
    met = meets_rows(lay, x, viol)
    back = ~met & (best_v < 0.25 * viol)
    x = jnp.where(back, best.x, x)
    viol = jnp.where(back, best_v, viol)
    fam, tau, sgn = (jnp.where(back, b, a) for a, b in
                     ((st.fam, best.fam), (st.tau, best.tau), (st.sgn, best.sgn)))  # fmt: skip
    # Optimal: x meets every row and either its points' multipliers are nonnegative (the sign
    # condition of the KKT conditions at Newton's point, whose stationarity is what its steps
    # converge to and is not checked; the exchange's own multipliers are always nonnegative)
    # or its objective is within 100 x the tolerance of the exchange's (a lower bound).
    signs = jnp.min(jnp.where(pts.kind != 0, pts.y, 0.0), axis=0) >= -10 * tol
    resolved = met & (signs | (obj_x <= obj + 1e2 * tol * (1 + jnp.abs(obj))))
    return x, viol, pts, (fam, tau, sgn), resolved


def _finish(lay, prob, offsets, best: _State, settings, best_v) -> tuple:
    """The solution from an exchange's best state: refined, Newton-finished where that is no
    worse (`newton_finish`). Returns (x, violation, points, basis rows, resolved): `resolved`
    marks the segments whose x meets every row to within 10 x the tolerance and either has
    nonnegative multipliers at its active points or an objective no more than 100 x the
    tolerance (relative) above the exchange's. The exchange's objective is that of a
    relaxation (an LP on fewer rows), a lower bound; so such an x is optimal (to within that
    much), and further exchange rounds would not improve it (`solve`).

    `best_v`: (B,) the continuous violation of `best.x` itself (the exchange rounds price it).
    Where neither the refined x nor Newton's meets the rows and `best.x` is less than a quarter
    as violated, `best.x` is the result (not resolved): refining a basis whose rows come in
    near pairs at one maximum of |a| (a nearly singular basis) can move x far off in float32.
    Seen on one machine's float32 rounding: seed 9, problem 2, tile of 64, refined to a
    violation of 0.12 from the round's 1.4e-4, and a peak 3.8 % above the optimum. The points
    returned with it stay those of the refined basis or Newton's, so the implicit derivative
    (`_exact`) of such a segment is that of the nearby active set, not exact.

    `solve` runs the same steps inside its exchange rounds' loop (`_rounds`), where the two
    violations are priced by the rounds' own copy of the candidates' pricing; this standalone
    form prices them with `_violations` (bench/exact_profile.py times it). With
    `newton_steps=0` Newton's point is the refined x itself, at the merged active points."""
    prep = _finish_prepare(lay, prob, best, settings)
    viol, viol_n = _violations(lay, prob, offsets, prep.st, _finish_points(prep),
                               settings.polish_steps)  # fmt: skip
    return _finish_select(lay, best, best_v, prep, viol, viol_n)


def _rounds(lay, prob, offsets, carry, settings, upto, tol: float, live=None):
    """Exchange rounds of 8 pivots (`solve`) from round `carry[1]` up to round `upto`, while
    some segment of the batch found a violated candidate in the last round (`live`: (B,)
    bool, the segments that take part; default all), then `_finish` on the best states.
    Returns the rounds' (state, round, best state, least violation) and `_finish`'s outputs.

    The finish runs as one more trip of the rounds' loop, whose pricing loop (`_priced_pivots`)
    then prices its two points: one traced copy of the candidates' pricing serves the pivots
    and the finish (a separate `_finish` compiled a second copy: the exact solve's tile-64
    programme had 626 kernels, 566 with one copy). The values are those of `_finish` bit for
    bit (bench/bitwise.py)."""
    per = 8
    fresh = _reinverts(settings, prob.coef.dtype)

    def price(st):
        return _continuous_row(lay, prob, offsets, st, settings.polish_steps,
                               keep=settings.repriced_pivots > 0)  # fmt: skip

    def exchange_round(st0, r, best0, best_v0, st, v):
        # Each segment keeps the state of its round of least continuous violation: in float32
        # a pivot on a nearly singular basis can undo what the rounds before it found.
        # A segment still violated at the refined x is not done, however its last pricing
        # ended: priced at binv @ hb, a drifted basis row can look violated and be skipped as
        # already in the basis (see `_pivot_loop`); the next round prices at the refined x.
        still = v > tol * jnp.maximum(1.0, jnp.abs(st.x[lay.d]))
        better = v <= best_v0
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), st, best0)
        best_v = jnp.where(better, v, best_v0)
        # A round without a pivot leaves a segment as it was (and done): the next would be the
        # same round again. So a segment's plan does not depend on how many rounds its chunk
        # runs, that is on the other segments of the chunk.
        moved = st.pivots != st0.pivots
        st = st._replace(done=st.done & ~still)

        def keep(a, b):
            return jnp.where(moved, a, b)

        st = jax.tree_util.tree_map(keep, st, st0)._replace(done=st.done | ~moved)
        best = jax.tree_util.tree_map(keep, best, best0)
        return st, r + 1, best, keep(best_v, best_v0)

    def start(st0):
        return st0._replace(done=jnp.zeros_like(st0.done) if live is None else ~live)

    def rounds_left(st, r):
        # Another round while some segment found a violated candidate in the last, up to
        # round `upto` (0 for the first rounds at first_pivots=0: the finish's trip alone).
        return (r < upto) & ((r == 0) | jnp.any(~st.done))

    def finish_trip(best, _):
        return _finish_prepare(lay, prob, best, settings)

    def body(carry):
        st0, r, best0, best_v0, finished, prep, v_fin = carry
        fin = ~rounds_left(st0, r)  # the rounds are over: this trip is the finish
        prep = jax.lax.cond(fin, finish_trip, lambda _, p: p, best0, prep)
        # The finish prices its two points without a pivot: every segment is done, and the
        # pricing loop takes x and the basis rows from `points` (`_priced_pivots`).
        st = start(st0)
        if fresh:
            st = jax.lax.cond(~fin & (r > 0), lambda s: reinvert(lay, prob, s), lambda s: s, st)
        st = st._replace(done=st.done | fin)
        points = [jnp.stack(a) for a in zip(*_finish_points(prep), strict=True)]
        st, v = _priced_pivots(lay, prob, st, price, jnp.where(fin, 1, per), tol, (*points, fin),
                               settings.repriced_pivots)  # fmt: skip
        # On the finish's trip no segment pivots, so this leaves the states as they were but
        # for `done`, which later rounds start from (`solve`): it is put back.
        st, r_next, best, best_v = exchange_round(st0, r, best0, best_v0, st, v[0])
        st = st._replace(done=jnp.where(fin, st0.done, st.done))
        r = jnp.where(fin, r, r_next)
        return st, r, best, best_v, finished | fin, prep, jnp.where(fin, v, v_fin)

    _, _, best0, best_v0 = carry
    prep0 = _no_prepared(best0)  # replaced by the finish's trip before it is read
    v0 = jnp.zeros((2,) + best_v0.shape, best_v0.dtype)
    out = jax.lax.while_loop(lambda c: ~c[4], body, (*carry, jnp.asarray(False), prep0, v0))
    st, r, best, best_v, _, prep, v = out
    res = _finish_select(lay, best, best_v, prep, v[0], v[1])
    return (st, r, best, best_v), res


def _columns(tree, idx):
    """The batch columns `idx` (last axis) of every array of `tree`."""
    return jax.tree_util.tree_map(lambda a: jnp.take(a, idx, axis=-1), tree)


def _lanes(idx: jax.Array, batch: int) -> tuple:
    """The lanes of a job on batch columns `idx` (width,), where `batch` marks a lane with no
    column: (valid, the columns to gather, clamped into the batch, and where each lane is put
    back, `batch` for the lanes `_put_columns` drops)."""
    valid = idx < batch
    return valid, jnp.minimum(idx, batch - 1), jnp.where(valid, idx, batch)


def _put_columns(tree, put: jax.Array, sub):
    """`tree` with its batch columns `put` (last axis) set to `sub`'s lanes; a lane whose `put`
    is past the batch is dropped (`_lanes`)."""
    return jax.tree_util.tree_map(lambda a, b: a.at[..., put].set(b, mode="drop"), tree, sub)


def _chunking(batch: int) -> tuple[int, int]:
    """(width, jobs): the chunks of `width` segments the exchange's first rounds run in."""
    width = min(batch, max(8, batch // 8))
    return width, -(-batch // width)


_GRID_TRIPS = 8  # pivot trips of one grid-stage job (`_grid_jobs`)


def _grid_trips(st: _State, price, trips, count: int, per: int, tol: float) -> tuple:
    """Up to `per` trips of `_pivot_loop`'s until-done loop, each segment stopping at `count`
    trips in all (`trips`: (B,) int32, its trips so far while not finished). Returns the state
    after the pending change of the inverse (as `_pivot_loop`) and the trips.

    A segment that resumes here after an earlier call resumes as the loop it left: its x is
    binv @ hb, which is what that loop's next trip would have computed (`_apply`), and a
    segment at its cap is left as it was (its last pending change applied), where the loop
    would have stopped."""
    carry = (st, _no_update(st), trips, jnp.int32(0))

    def body(carry):
        st, upd, trips, it = carry
        applied = _apply(st, upd)
        st = applied._replace(x=jnp.where(it == 0, st.x, applied.x))  # as `_pivot_loop`
        capped = trips >= count
        new, upd = _plan(st._replace(done=st.done | capped), price(st), tol)
        new = new._replace(done=jnp.where(capped, st.done, new.done))
        upd = jax.tree_util.tree_map(lambda u: jnp.where(capped, 0.0, u), upd)
        return new, upd, trips + (~st.done & ~capped).astype(jnp.int32), it + 1

    def cond(carry):
        st, _, trips, it = carry
        return jnp.any(~st.done & (trips < count)) & (it < per)

    st, upd, trips, _ = jax.lax.while_loop(cond, body, carry)
    return _apply(st, upd), trips


def _grid_jobs(lay: Layout, prob: Problem, offsets, st: _State, count: int, tol: float):
    """`_pivot_loop` on the grid rows of every segment, as jobs of
    `_GRID_TRIPS` trips on `width` segments (`_chunking`) gathered from those not yet finished.

    A chunk's loop runs until its slowest segment is done, and a finished segment's state no
    longer changes; so the chunks' loops (an earlier form) ran about twice the trips the
    segments needed (15.8 pivots per segment on average, 41-46 in the slowest of each 64,
    `reference.random_problems(3, 512)`, float32). Here each job takes the first `width`
    unfinished segments, so a segment waits at most a job's trips for the others. Every segment
    runs the same trips, in the same order, as in one loop of its own: the same bits
    (bench/bitwise.py). A tile of no more than one chunk runs as one loop, as before."""
    batch = st.done.shape[0]
    width, jobs = _chunking(batch)
    trips = jnp.zeros((batch,), jnp.int32)
    tables = grid_tables(lay, st.x.dtype)
    if jobs == 1:
        return _grid_trips(st, lambda s: _grid_row(lay, prob, offsets, s.x, tables), trips, count,
                           count, tol)[0]  # fmt: skip

    def job(c):
        st, trips, pending = c
        (idx,) = jnp.nonzero(pending, size=width, fill_value=batch)
        valid, cols, put = _lanes(idx, batch)
        sub_prob, sub_offsets, sub_st, sub_trips = _columns((prob, offsets, st, trips), cols)
        sub_st = sub_st._replace(done=sub_st.done | ~valid)
        sub_st, sub_trips = _grid_trips(
            sub_st, lambda s: _grid_row(lay, sub_prob, sub_offsets, s.x, tables), sub_trips, count,
            _GRID_TRIPS, tol,
        )
        return _put_columns((st, trips, pending), put,
                            (sub_st, sub_trips, ~sub_st.done & (sub_trips < count)))  # fmt: skip

    st, _, _ = jax.lax.while_loop(lambda c: jnp.any(c[2]), job, (st, trips, ~st.done))
    return st


def grid_stage(lay: Layout, prob: Problem, settings: ExchangeSettings) -> tuple:
    """The first part of `solve`: the grid stage of every segment (`_grid_jobs`), then the fine
    grid's (`fine_grid`), then `refine`. Returns (offsets, state), the grid's offsets and each
    segment's state after it."""
    tol = _tolerance(prob.coef.dtype)
    offsets = grid_offsets(lay, prob)
    st = _initial_state(lay, prob, settings.penalty)
    st = _grid_jobs(lay, prob, offsets, st, settings.max_pivots, tol)
    if settings.fine_grid:
        fine = fine_layout(lay, settings.fine_grid)
        st = refine(lay, prob, st)
        st = st._replace(done=jnp.zeros_like(st.done))
        st = _grid_jobs(fine, prob, grid_offsets(fine, prob), st, settings.max_pivots, tol)
    return offsets, refine(lay, prob, st)


def solve(lay: Layout, prob: Problem, settings: ExchangeSettings) -> Solution:
    """Solve a tile of segment LPs (batch-minor `Problem`); see the module docstring."""
    return exchange(lay, prob, *grid_stage(lay, prob, settings), settings)


def exchange(lay: Layout, prob: Problem, offsets, st: _State,
             settings: ExchangeSettings) -> Solution:  # fmt: skip
    """The second part of `solve`: the exchange rounds and the finish, from the states after
    the grid stage (`grid_stage`)."""
    tol = _tolerance(prob.coef.dtype)
    rounds = max(1, -(-settings.exchange_pivots // 8))
    first = min(rounds, max(0, -(-settings.first_pivots // 8)))
    batch = st.done.shape[0]
    width, jobs = _chunking(batch)
    lane = jnp.arange(width, dtype=jnp.int32)
    dtype = st.x.dtype
    inf = jnp.full((batch,), jnp.inf, dtype)
    tree = (st, st, inf)  # each segment's exchange state, best state and least violation
    zero = jnp.zeros((batch,), bool)
    # `_finish`'s outputs, filled in by the jobs: x, violation, points, basis rows, resolved.
    int_rows = jnp.zeros_like(st.fam)
    out = (jnp.zeros_like(st.x), inf, _Points(int_rows, int_rows, st.tau, st.sgn, st.y),
           (int_rows, st.tau, st.sgn), zero)

    def job(c):
        # One chunk of `width` segments: the first rounds of segments j * width.. (j < jobs),
        # or the later rounds of the first `width` segments the first rounds left unresolved,
        # then `_finish`. One traced body for both keeps the programme (and its compilation)
        # the size of a single exchange; without the chunks a tile's rounds ran until its
        # slowest segment was done, though most are optimal after the first (README).
        j, tree, out, pending, late = c
        early = j < jobs
        (later,) = jnp.nonzero(pending, size=width, fill_value=batch)
        idx = jnp.where(early, j * width + lane, later)
        valid, cols, put = _lanes(idx, batch)
        sub_prob, sub_offsets, (sub_st, sub_best, sub_v) = _columns((prob, offsets, tree), cols)
        sub_st = sub_st._replace(done=sub_st.done | ~valid)
        sub_best = jax.tree_util.tree_map(lambda a, b: jnp.where(early, a, b), sub_st, sub_best)
        r0 = jnp.where(early, 0, first).astype(jnp.int32)
        sub, res = _rounds(lay, sub_prob, sub_offsets, (sub_st, r0, sub_best, sub_v), settings,
                           jnp.where(early, first, rounds), tol, valid)
        again = early & ~res[-1] & (first < rounds)
        tree, out, pending = _put_columns((tree, out, pending), put,
                                          ((sub[0], sub[2], sub[3]), res, again))  # fmt: skip
        late = late | pending
        return j + 1, tree, out, pending, late

    def more(c):
        j, _, _, pending, _ = c
        return (j < jobs) | jnp.any(pending)

    _, _, out, _, late = jax.lax.while_loop(more, job, (jnp.int32(0), tree, out, zero, zero))
    x, viol, pts, (fam, tau, sgn), _ = out
    return Solution(x, viol, fam, tau, sgn, pts, ~late)
