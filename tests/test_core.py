"""The planner core: certificate, exact solver, kernels, derivatives and batching.

References never share the planner's approximations: the certificate is checked against a
dense evaluation (40,001 points), the exact solver against HiGHS on a dense-grid LP of the same
degree (1,001 points, `reference.sampled_lp`), gradients against central finite differences.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso import SegmentProblem, plan_segments, reference
from jaxqpso import _bernstein as bz
from jaxqpso import _certificate as cert
from jaxqpso import _kernels as kn

FIELDS = reference.FIELDS


# The tile of this file's float64 exact plans: that of its single-segment ones and of
# tests/test_path.py's, so that one float64 exact programme is compiled for them all.
TILE_F64 = 8


def _problem(ps, dtype, index=slice(None)):
    return SegmentProblem(*(jnp.asarray(ps[k][index], dtype) for k in FIELDS))


# --------------------------------------------------------------------------- certificate


@pytest.mark.parametrize("m", [8, 11])
def test_certificate_bounds_the_dense_maximum_and_is_tight(x64, m):
    """On random polynomials (coefficients N(0, 1), 2,000 per degree): the bound is never
    below the 40,001-point dense maximum beyond rounding, and exceeds it by <= 1e-6 at the
    median and <= 5e-3 at the 99th percentile (extrema that share a cell are bounded less
    tightly; the planner's own plans are measured in README)."""
    c = np.random.default_rng(m).normal(size=(m + 1, 2000))
    bound = np.asarray(jax.jit(cert.max_abs_bound)(jnp.asarray(c)))
    dense = np.abs(bz.basis_matrix(m, np.linspace(0, 1, 40001)) @ c).max(axis=0)
    rel = bound / dense - 1
    assert rel.min() >= -1e-12
    assert np.median(rel) <= 1e-6
    assert np.percentile(rel, 99) <= 5e-3


def test_certificate_of_a_line_and_of_a_known_peak(x64):
    # a(tau) = 1 - 4 (tau - 1/2)^2 has max |a| = 1 at tau = 1/2 (quadratic, Bernstein 0, 1, 0
    # scaled by 2: B = [0, 2, 0] gives 4 tau (1 - tau), peak 1).
    c = jnp.asarray([[0.0, 2.0, 0.0], [1.0, 1.0, -3.0]]).T
    bound = np.asarray(cert.max_abs_bound(c))
    np.testing.assert_allclose(bound, [1.0, 3.0], rtol=1e-12)


# --------------------------------------------------------------------------- kernels


def test_batch_minor_kernels_match_numpy(x64):
    """The leading-axis kernels against NumPy, batch axes trailing; argmin/argmax keep the
    first index on ties (the pricing's rule)."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=(13, 7, 5))
    x[4] = x[9] = x.min(axis=0) - 1.0  # a tie for the minimum: index 4 wins
    for name, ref in (("lead_sum", x.sum(0)), ("lead_max", x.max(0)), ("lead_min", x.min(0))):
        np.testing.assert_allclose(np.asarray(getattr(kn, name)(jnp.asarray(x))), ref, rtol=1e-13)
    value, index = kn.lead_argmin(jnp.asarray(x))
    np.testing.assert_array_equal(np.asarray(index), np.full((7, 5), 4))
    np.testing.assert_allclose(np.asarray(value), x.min(0), rtol=1e-13)
    _, index = kn.lead_argmax(jnp.asarray(-x))
    np.testing.assert_array_equal(np.asarray(index), np.full((7, 5), 4))
    a = rng.normal(size=(6, 6, 9))
    v = rng.normal(size=(6, 9))
    m = rng.normal(size=(4, 6))
    with jax.numpy_rank_promotion("allow"):  # batch-minor broadcasting
        got = [np.asarray(f) for f in (
            kn.mv(jnp.asarray(a), jnp.asarray(v)), kn.mtv(jnp.asarray(a), jnp.asarray(v)),
            kn.cmv(m, jnp.asarray(v)), kn.dot(jnp.asarray(v), jnp.asarray(v)),
            kn.solve_small(jnp.asarray(a), jnp.asarray(v)),
        )]  # fmt: skip
    want = [
        np.einsum("ijb,jb->ib", a, v), np.einsum("ijb,ib->jb", a, v), m @ v, (v * v).sum(0),
        np.stack([np.linalg.solve(a[:, :, b], v[:, b]) for b in range(9)], axis=1),
    ]  # fmt: skip
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_stacked_constant_products_are_the_products_bit_for_bit(x64, dtype):
    """`cmv_many` (matrices stacked by rows) and `cmv_each` (inputs side by side) give the bits
    of one `cmv` per product when compiled with the CPU tile programmes' options, at the exact
    solver's shapes (degree 10: 7 free coefficients, 12 Bernstein coefficients; 64 and 512
    segments, and a slot axis of 10); with XLA's default options they agree to rounding."""
    from jaxqpso._segment import _cpu_options

    rng = np.random.default_rng(11)
    mats = [rng.normal(size=(7, 12)) for _ in range(3)]
    square = rng.normal(size=(11, 12))
    rtol = 1e-12 if dtype == "float64" else 1e-5
    def stacked_products(a, b):
        return [*kn.cmv_many(mats, a), *kn.cmv_each(square, b)]

    def products(a, b):  # in a programme of their own, where no stacked product can join them
        return [*(kn.cmv(m, a) for m in mats), *(kn.cmv(square, c) for c in b)]

    for shape in ((12, 64), (12, 512), (12, 10, 64)):
        x = jnp.asarray(rng.normal(size=shape), dtype)
        xs = [jnp.asarray(rng.normal(size=shape), dtype) for _ in range(3)]
        for options in (None, _cpu_options("exact", 512), _cpu_options("exact", 8)):
            stacked = jax.jit(stacked_products, compiler_options=options)(x, xs)
            alone = jax.jit(products, compiler_options=options)(x, xs)
            for got, want in zip(stacked, alone, strict=True):
                assert got.shape == want.shape
                if options is None:
                    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=rtol,
                                               atol=rtol)  # fmt: skip
                else:
                    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_two_pass_argmin_is_the_argmin_bit_for_bit(x64, dtype):
    """`lead_argmin`'s XLA:CPU form (inside `kn.cpu_forms`, the CPU tile programmes) against its
    plain twin, `jnp.min` and `jnp.argmin`: the same value and index, compiled with each set of
    CPU options the tile programmes use, on ties, signed zeros, infinities and NaN (the first
    NaN wins, as in `jnp.argmin`), and likewise `lead_argmax`."""
    from jaxqpso._segment import _cpu_options

    rng = np.random.default_rng(3)
    x = rng.normal(size=(21, 3, 64)).astype(dtype)
    x[:, 0, 1] = x[:, 0, 1].min()  # all tied: index 0
    x[[2, 7], 0, 2] = -5.0  # a tie: index 2
    x[:, 0, 3] = 0.0
    x[5, 0, 3] = -0.0  # a signed zero ties with +0: index 0, as in jnp.argmin
    x[:, 0, 4] = np.inf
    x[9, 0, 5] = -np.inf
    x[[4, 11], 0, 6] = np.nan  # the first NaN: index 4, value NaN
    x[:, 0, 7] = np.nan
    x[[0, 20], 1, 8] = x[:, 1, 8].min() - 1.0  # the first and last rows tie: index 0
    xs = jnp.asarray(x)
    want_value, want_index = np.asarray(jnp.min(xs, axis=0)), np.asarray(jnp.argmin(xs, axis=0))
    assert want_index[0, 2] == 2 and want_index[0, 6] == 4 and np.isnan(want_value[0, 6])
    for options in (None, _cpu_options("exact", 512), _cpu_options("exact", 8)):
        for fn, sign in ((kn.lead_argmin, 1.0), (kn.lead_argmax, -1.0)):
            plain = jax.jit(lambda a, fn=fn: fn(a), compiler_options=options)(sign * xs)

            def cpu(a, fn=fn):
                with kn.cpu_forms():
                    return fn(a)

            assert "argmin" not in str(jax.make_jaxpr(cpu)(xs))
            got = jax.jit(cpu, compiler_options=options)(sign * xs)
            for a, b in zip(plain, got, strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            np.testing.assert_array_equal(np.asarray(got[1]), want_index)
            np.testing.assert_array_equal(sign * np.asarray(got[0]), want_value)
            assert got[1].dtype == jnp.int32


# --------------------------------------------------------------------------- exact solver


@pytest.fixture(scope="module")
def lp_set():
    """40 seeded random problems with HiGHS dense-grid optima at degree 10."""
    ps = reference.random_problems(11, 40)
    sols = [reference.sampled_lp({k: float(ps[k][i]) for k in FIELDS}, 10, 1001) for i in range(40)]
    return ps, sols


@pytest.mark.parametrize("newton_steps", [None, 0])
def test_exact_solver_matches_the_dense_lp(x64, lp_set, newton_steps):
    """Degree 10, float64, solver="exact": no false claim (dense excess <= 1e-9 wherever
    feasible), every problem the dense LP solves with a 0.5 % margin is certified, and the
    certified peak is within 5e-4 of the LP optimum at the median and 5e-3 at the maximum.
    With `newton_steps=0` (no Newton finish: the refined exchange's x, `_exchange._finish`)
    the same holds."""
    from jaxqpso import ExchangeSettings

    ps, sols = lp_set
    exact = ExchangeSettings() if newton_steps is None else ExchangeSettings(newton_steps=0)
    plan = plan_segments(_problem(ps, jnp.float64), key=jax.random.key(0), solver="exact",
                         tile=TILE_F64, exact=exact)
    feasible = np.asarray(plan.feasible)
    chk = reference.dense_check(ps, np.asarray(plan.coeffs), 20001)
    assert np.all(chk.max_violation[feasible] <= 1e-9)
    lp_ok = np.array([s.status == "optimal" for s in sols])
    lp_peak = np.array([s.peak_acceleration for s in sols])
    assert lp_ok.mean() > 0.9
    margin_ok = []
    for i in np.flatnonzero(lp_ok & ~feasible):
        pr = {k: float(ps[k][i]) for k in FIELDS}
        for k in ("vmax", "amax", "jmax"):
            pr[k] *= 0.995
        margin_ok.append(reference.sampled_lp(pr, 10, 1001).status == "optimal")
    assert not any(margin_ok)
    both = lp_ok & feasible
    gap = np.asarray(plan.peak_acceleration)[both] / lp_peak[both] - 1
    assert gap.min() >= -1e-6  # a dense LP of 1,001 points is a relaxation up to ~1e-6
    assert np.median(gap) <= 5e-4
    assert gap.max() <= 5e-3
    # The certified peaks are the dense maxima up to the certificate's tightness.
    np.testing.assert_allclose(np.asarray(plan.peak_acceleration), chk.peak_acceleration, rtol=1e-4)


@pytest.mark.parametrize("first_pivots", [8, 0])
def test_later_exchange_rounds_in_chunks_reach_the_dense_lp(x64, lp_set, first_pivots):
    """The exact solve's segments not optimal after the first finish continue in chunks of
    `width` columns (`_exchange.solve`). Without the fine grid stage, with 8 first pivots or
    none (the finish straight after the grid stage, as at the defaults) on the 40 problems of
    `lp_set` (chunks of 8), more than 8 continue, so at least two later chunks run, gathered
    and scattered back: every plan's peak is that of the dense LP (float64, 1,001 points) to
    within the solver's 1e-4 margin and the grid's 1e-6 relaxation, and every LP-feasible plan
    meets its rows to 1e-9 in continuous time. (At the defaults 4 of the 40 continue.)"""
    from jaxqpso import _exact
    from jaxqpso import _exchange as ex

    ps, sols = lp_set
    settings = ex.ExchangeSettings(fine_grid=0, first_pivots=first_pivots)

    @jax.jit
    def solve(p):
        prob, _, scale = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-3, _exact.MARGIN)
        with jax.numpy_rank_promotion("allow"):
            sol = ex.solve(ex.layout(10, settings.grid), prob, settings)
        return sol.x[ex.layout(10, settings.grid).d] * scale, sol.violation, sol.early

    peak, viol, early = (np.asarray(a) for a in solve(_problem(ps, jnp.float64)))
    assert np.sum(~early) > 8
    ok = np.array([s.status == "optimal" for s in sols])
    lp_peak = np.array([s.peak_acceleration for s in sols])
    assert np.all(viol[ok] <= 1e-9)
    gap = peak[ok] / lp_peak[ok] - 1
    assert gap.min() >= -1e-6
    assert gap.max() <= 1e-4 + 1e-6


def _after_the_grid_stage(p, lay, settings):
    """The exact solver's scaled problem of `p` (degree 10), its grid offsets and its state
    after the grid stage (traced inside the caller's jit)."""
    from jaxqpso import _exact
    from jaxqpso import _exchange as ex

    prob, _, _ = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-3, _exact.MARGIN)
    offsets = ex.grid_offsets(lay, prob)
    st = ex._initial_state(lay, prob, settings.penalty)
    tol = ex._tolerance(p.duration.dtype)
    return prob, offsets, ex._grid_jobs(lay, prob, offsets, st, settings.max_pivots, tol)


@pytest.mark.parametrize("count", [128, 20])
def test_grid_jobs_leave_each_segment_as_its_chunks_loop_did(count):
    """The grid stage's jobs (`_exchange._grid_jobs`: 8 trips at a time on the first `width`
    unfinished segments) leave every segment in the state that an until-done loop over its
    chunk of `width` segments (`_pivot_loop`, the earlier form) leaves it in, bit for bit, also
    where the trips' cap stops segments before they are done (count 20: a fifth of the
    segments, some of them in the middle of a job beside others that came to it with fewer
    trips). Float32, 128 random problems, chunks and jobs of 16. The reference loops run on
    the jobs' width: one loop over a whole batch of 96 rounded binv differently from chunks of
    12 in a check run (XLA:CPU compiles another width to other instructions)."""
    from jaxqpso import _exact
    from jaxqpso import _exchange as ex

    p = _problem(reference.random_problems(5, 128), jnp.float32)
    settings = ex.ExchangeSettings()
    lay = ex.layout(10, settings.grid)
    tol = ex._tolerance(jnp.float32)
    width, chunks = ex._chunking(128)
    assert (width, chunks) == (16, 8)

    @jax.jit
    def both(p):
        with jax.numpy_rank_promotion("allow"), kn.cpu_forms():
            prob, _, _ = _exact.scaled_problem(p, 10, "peak_acceleration", 1e-5, _exact.MARGIN)
            offsets = ex.grid_offsets(lay, prob)
            st = ex._initial_state(lay, prob, settings.penalty)
            jobs = ex._grid_jobs(lay, prob, offsets, st, count, tol)
            tables = ex.grid_tables(lay, jnp.float32)
            loops = []
            for c in range(chunks):
                cols = jnp.arange(c * width, (c + 1) * width)
                sub_prob, sub_offsets, sub_st = ex._columns((prob, offsets, st), cols)
                price = lambda s, q=sub_prob, o=sub_offsets: ex._grid_row(lay, q, o, s.x, tables)  # noqa: E731
                loops.append(ex._pivot_loop(sub_st, price, count, tol))
            loop = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, axis=-1), *loops)
            return jobs, loop

    jobs, loop = both(p)
    done = np.asarray(loop.done)
    assert done.all() if count == 128 else not done.all()  # the cap is what is tested
    for name, a, b in zip(loop._fields, jobs, loop, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def test_repriced_rows_are_the_rows_of_the_lp(x64, lp_set):
    """Multiple pricing (`ExchangeSettings.repriced_pivots`): the candidate rows a pricing
    keeps, re-priced at the same x, give the pricing's own residuals (to 1e-12) and choose
    the same row; after that row's pivot the entered row holds with equality at the new x (a
    basis row: residual below 1e-9 in magnitude), and the residual h - g . x of every kept row
    there is its limit less its family's polynomial at its time, evaluated from the Bernstein
    coefficients as the pricing does (to 1e-12), so a re-priced pivot enters a true row of
    the semi-infinite LP (float64, the first 8 problems of `lp_set`, after the grid stage)."""
    from jaxqpso import _exchange as ex

    ps, _ = lp_set
    settings = ex.ExchangeSettings()
    lay = ex.layout(10, settings.grid)
    tol = ex._tolerance(jnp.float64)

    @jax.jit
    def check(p):
        with jax.numpy_rank_promotion("allow"), kn.cpu_forms():
            prob, offsets, st = _after_the_grid_stage(p, lay, settings)
            st = ex.refine(lay, prob, st)._replace(done=jnp.zeros_like(st.done))
            row, priced = ex._continuous_row(lay, prob, offsets, st, settings.polish_steps,
                                             keep=True)  # fmt: skip
            again = ex._repriced_row(lay, prob, st.x, priced)
            moved = ex._apply(*ex._plan(st, row, tol))
            match = (priced.fam == row.fam) & (priced.tau == row.tau) & (priced.sgn == row.sgn)
            entered = jnp.any(match, axis=0)
            resid = priced.h - kn.dot(priced.g, moved.x[:, None])
            entered_r = jnp.min(jnp.where(match, jnp.abs(resid), jnp.inf), axis=0)
            # The same rows evaluated as a pricing evaluates them: cap - sgn * p(tau).
            fam = jnp.where(jnp.isfinite(priced.h), priced.fam, ex.ACC)
            polys = ex.candidate_polys(lay, ex.family_coefs(lay, prob, moved.x), fam)
            (val,) = ex._evaluate(lay, polys, priced.tau, (0,))
            caps = [moved.x[lay.d], 1.0 + moved.x[lay.d + 2], moved.x[lay.d + 1]]
            direct = ex._select(fam, caps) - priced.sgn * val
        return row, again, entered, entered_r, resid, direct, jnp.isfinite(priced.h)

    outs = check(_problem(ps, jnp.float64, slice(8)))
    row, again, entered, entered_r, resid, direct, real = (
        jax.tree_util.tree_map(np.asarray, out) for out in outs
    )
    violated = row.r < -tol
    assert violated.sum() >= 4  # the check is about pivots that happen
    np.testing.assert_allclose(again.r, row.r, rtol=0, atol=1e-12)
    for a, b in ((again.fam, row.fam), (again.tau, row.tau), (again.sgn, row.sgn)):
        np.testing.assert_array_equal(a, b)
    polynomial = violated & (row.fam < 3)
    assert polynomial.sum() >= 4 and np.all(entered[polynomial])
    assert np.all(entered_r[polynomial] <= 1e-9)
    np.testing.assert_allclose(resid[real], direct[real], rtol=0, atol=1e-12)


def test_a_maximum_between_grid_points_is_found(x64):
    """Problem 5 of the seed-7 tuning set (bench/core_quality.py): the dense LP solves it with a
    0.5 % margin (its optimum is the boundary acceleration a0), but the velocity of the optimal
    plans touches vmax at several times, and a maximum between two grid points, neither the
    most violated grid point nor a basis row, went unpriced: the plan came back 2.9 % over vmax
    and feasible=False. With the grid estimate (`_exchange._grid_estimate`) it is certified,
    its dense check (20,001 points) holds every limit, and its peak is a0."""
    row = dict(p0=-0.4455975759872158, v0=0.0, a0=0.1780744939307707, p1=2.0344167670733033,
               v1=0.02778425736350469, a1=0.0, duration=26.800587350543054,
               vmax=0.24907305073838087, amax=0.2501337592203911,
               jmax=0.08454504852012855)  # fmt: skip
    margin = {k: row[k] * (0.995 if k in ("vmax", "amax", "jmax") else 1.0) for k in row}
    assert reference.sampled_lp(margin, 10, 1001).status == "optimal"
    ps = {k: np.array([v]) for k, v in row.items()}
    plan = plan_segments(_problem(ps, jnp.float64), key=jax.random.key(0), solver="exact",
                         tile=TILE_F64)  # fmt: skip
    assert bool(plan.feasible[0])
    chk = reference.dense_check(ps, np.asarray(plan.coeffs), 20001)
    assert chk.max_violation[0] <= 1e-9
    np.testing.assert_allclose(float(plan.peak_acceleration[0]), row["a0"], rtol=1e-6)


def test_float32_exchange_does_not_stall_on_a_drifted_basis_row():
    """Problem 975 of the seed-7 tuning set (bench/core_quality.py), float32, exact mode. The
    dense LP solves it with a 0.5 % margin. Each exchange round used to price its first row at
    x = binv @ hb, dropping the refinement of the round before: a basis row (jerk at t = T)
    looked violated there, was skipped as already in the basis, and the exchange stopped with
    the velocity 2.3 % over vmax (feasible=False). Priced at the refined x, the plan is
    certified, its dense check (20,001 points) holds every limit to float32 rounding, and its
    certified peak is not below the dense LP's optimum."""
    row = dict(p0=15.21376913360064, v0=-2.4341416114536054, a0=-2.245882141244322,
               p1=-61.86757300419254, v1=12.746881489617248, a1=-6.591924860662314,
               duration=23.42522701649421, vmax=16.238168428179215, amax=13.98985304966832,
               jmax=12.580755716046534)  # fmt: skip
    margin = {k: row[k] * (0.995 if k in ("vmax", "amax", "jmax") else 1.0) for k in row}
    assert reference.sampled_lp(margin, 10, 1001).status == "optimal"
    plan = plan_segments(_problem({k: np.array([v]) for k, v in row.items()}, jnp.float32),
                         key=jax.random.key(0), solver="exact", tile=8)  # fmt: skip
    assert bool(plan.feasible[0])
    seen = {k: np.array([float(np.float32(v))]) for k, v in row.items()}
    chk = reference.dense_check(seen, np.asarray(plan.coeffs, np.float64), 20001)
    assert chk.max_violation[0] <= 1e-5
    lp = reference.sampled_lp({k: v[0] for k, v in seen.items()}, 10, 1001)
    assert float(plan.peak_acceleration[0]) >= lp.peak_acceleration * (1 - 1e-5)


def test_exact_plan_meets_boundary_conditions_and_reports_violation(x64):
    ps = reference.random_problems(3, 16)
    plan = plan_segments(_problem(ps, jnp.float64), key=jax.random.key(0), solver="exact",
                         tile=TILE_F64)
    chk = reference.dense_check(ps, np.asarray(plan.coeffs), 4001)
    assert chk.boundary_error.max() <= 1e-8
    # The reported violation bounds the dense one from above and is tight to 1e-4.
    dense = chk.max_violation
    mv = np.asarray(plan.max_violation)
    assert np.all(mv >= dense - 1e-9)
    assert np.all(mv <= dense + 1e-4 * (1 + dense))


def test_exact_needs_a_peak_objective():
    p = SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 5.0, 10.0, 100.0)
    with pytest.raises(ValueError, match="solver='exact' needs a peak objective"):
        plan_segments(p, key=jax.random.key(0), solver="exact", objective="jerk_squared")
    with pytest.raises(ValueError, match="solver must be one of"):
        plan_segments(p, key=jax.random.key(0), solver="simplex")


def test_peak_jerk_objective_is_minimised_exactly(x64):
    """The peak-jerk optimum of a rest-to-rest move is not above the peak jerk of the
    peak-acceleration optimum, and each objective's own peak is the smaller one. The peak-jerk
    plan is the default pipeline's (the swarm and the exact solver, float64, a tile of 8), the
    programme tests/test_segment.py plans its peak-jerk problems with."""
    p = SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 5.0, 10.0, 100.0)
    by_a = plan_segments(p, key=jax.random.key(0), solver="exact", tile=8)
    by_j = plan_segments(p, key=jax.random.key(0), objective="peak_jerk", tile=8)
    assert bool(by_a.feasible) and bool(by_j.feasible)
    assert float(by_j.peak_jerk) <= float(by_a.peak_jerk) * (1 + 1e-6)
    assert float(by_a.peak_acceleration) <= float(by_j.peak_acceleration) * (1 + 1e-6)
    # The jerk optimum of a rest-to-rest move of D in T is at least 32 D / T^3 (bang-bang jerk
    # of four equal phases); the polynomial cannot beat it.
    assert float(by_j.peak_jerk) >= 32.0 * (1 - 1e-6)


# --------------------------------------------------------------------------- derivatives


def test_gradients_match_central_differences(x64):
    """d(peak |a|)/d(p1, duration, vmax, jmax) by implicit differentiation against central
    differences (step 1e-6 relative) to 1e-6 relative, on three rest-to-rest moves: one whose
    peak is set by the acceleration alone (where peak = c D / T^2, so d/dp1 = peak / D and
    d/dT = -2 peak / T exactly) and two with active velocity and jerk limits."""
    d = jnp.asarray([0.5, 1.0, 1.0])
    t = jnp.asarray([1.0, 1.0, 1.0])
    vmax = jnp.asarray([1e3, 1.6, 1.7])
    jmax = jnp.asarray([1e6, 60.0, 80.0])

    def peak(d, t, vmax, jmax):
        p = SegmentProblem(0.0, 0.0, 0.0, d, 0.0, 0.0, t, vmax, 100.0, jmax)
        plan = plan_segments(p, key=jax.random.key(0), solver="exact", check=False, tile=8)
        return plan.peak_acceleration

    # One compiled programme gives the per-row values (for the differences) and the gradient
    # of their sum: one forward solve and its pullback (jax.vjp), not a forward solve beside
    # jax.grad's own.
    def value_and_grad(*a):
        value, pullback = jax.vjp(peak, *a)
        return value, pullback(jnp.ones_like(value))

    both = jax.jit(value_and_grad)
    args = (d, t, vmax, jmax)
    value, g = both(*args)
    value, g = np.asarray(value), [np.asarray(x) for x in g]

    def f(*a):
        return np.asarray(both(*a)[0])

    np.testing.assert_allclose(g[0][0], value[0] / 0.5, rtol=1e-6)
    np.testing.assert_allclose(g[1][0], -2 * value[0] / 1.0, rtol=1e-6)
    assert np.all(np.abs(g[2][1:]) + np.abs(g[3][1:]) > 1e-3)  # the limits are active
    h = 1e-6
    for k in range(4):
        up = [a * (1 + h) if i == k else a for i, a in enumerate(args)]
        down = [a * (1 - h) if i == k else a for i, a in enumerate(args)]
        fd = (np.asarray(f(*up)) - np.asarray(f(*down))) / (2 * h * np.asarray(args[k]))
        np.testing.assert_allclose(g[k], fd, rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------- transforms, batching


def test_no_retrace_when_only_the_data_change(exact_in_jit):
    """Inside a user's jit: new data of the same shape, and a new key, trace nothing again
    (the fixture allows one trace)."""
    ps = reference.random_problems(5, 8)
    a = exact_in_jit(_problem(ps, jnp.float32), jax.random.key(0))
    b = exact_in_jit(_problem(reference.random_problems(6, 8), jnp.float32), jax.random.key(1))
    assert not np.array_equal(np.asarray(a.coeffs), np.asarray(b.coeffs))


def test_plans_under_vmap_and_scan_match_the_batch():
    ps = reference.random_problems(8, 6)
    p = _problem(ps, jnp.float32)
    # Tile 8: the direct call is the programme of the other small float32 exact plans here.
    kw = dict(key=jax.random.key(0), solver="exact", check=False)
    direct = plan_segments(p, tile=8, **kw)
    stacked = jax.tree_util.tree_map(lambda x: x.reshape(3, 2), p)
    # Both transforms in one programme (one compile): a scan over the 3 rows of `stacked`
    # whose body vmaps the planner over a row's 2 problems, each a problem of batch shape ()
    # at its default tile, 1 (`default_tile`): what a caller who vmaps single segments gets.
    _, scanned = jax.lax.scan(
        lambda c, q: (c, jax.vmap(lambda r: plan_segments(r, **kw))(q)), 0, stacked
    )
    assert scanned.coeffs.shape == (3, 2, direct.coeffs.shape[-1])
    # Under vmap/scan the tile compiles inside the caller's programme: rounding differs, and
    # where the optimum is not unique (float32, tie-break 1e-5) so may the coefficients; the
    # certified peak and feasibility agree.
    np.testing.assert_allclose(
        np.asarray(scanned.peak_acceleration).reshape(6),
        np.asarray(direct.peak_acceleration),
        rtol=2e-4,
    )
    np.testing.assert_array_equal(
        np.asarray(scanned.feasible).reshape(6), np.asarray(direct.feasible)
    )


def test_plans_agree_across_batch_sizes_and_tiles():
    """Same tile: bitwise. Different tiles (chosen from the batch), float32: rounding changes
    the exchange's path, so the two plans are two runs of the float32 solver. What holds is
    that every feasibility claim of either tiling is true (dense check, 10,001 points, 1e-5
    relative, float32 plans), feasibility agrees except on at most one row, and where both are
    feasible the certified peaks agree to 5e-3 relative (each plan is within the float32
    solver's gap to the optimum, README). A row that changes its verdict need not be near a
    limit: on 1,000 problems (seed 9) 3 rows differ between tiles of 8 and 64, their larger
    violation up to 4.2e-4, and the peaks of jointly feasible rows agree to 1.9e-4 (before
    each segment kept its best exchange round: 5 rows, up to 0.18, and one row's peaks 12 %
    apart; README, "Guarantees"); on these 24 problems at most one differs. Coefficients may
    differ where the optimum is not unique."""
    ps = reference.random_problems(9, 24)
    p = _problem(ps, jnp.float32)
    head = _problem(ps, jnp.float32, slice(0, 5))
    kw = dict(key=jax.random.key(0), solver="exact")
    full8 = plan_segments(p, tile=8, **kw)
    head8 = plan_segments(head, tile=8, **kw)
    np.testing.assert_array_equal(np.asarray(full8.coeffs)[:5], np.asarray(head8.coeffs))
    auto = plan_segments(head, **kw)  # tile 8 from the batch of 5
    full64 = plan_segments(p, **kw)  # tile 64
    for plan, rows in ((full8, slice(None)), (full64, slice(None)), (auto, slice(0, 5))):
        chk = reference.dense_check({k: ps[k][rows] for k in FIELDS}, np.asarray(plan.coeffs))
        claimed = np.asarray(plan.feasible)
        assert np.all(chk.max_violation[claimed] <= 1e-5), chk.max_violation[claimed].max()
    for a, b in ((auto, head8), (full64, full8)):
        differ = np.asarray(a.feasible) != np.asarray(b.feasible)
        assert differ.sum() <= 1
        np.testing.assert_allclose(
            np.asarray(a.peak_acceleration)[~differ],
            np.asarray(b.peak_acceleration)[~differ],
            rtol=5e-3,
        )
    # Each tiling's claimed-feasible peaks against the true optimum of the degree (dense-grid
    # LP, 1,001 points, HiGHS): within 1e-3 relative (measured: 7.9e-5 at the worst, tile 64).
    # Refining a nearly singular exchange basis once sent row 2 at tile 64 to 3.8 % above it,
    # still certified and feasible; the finish now keeps the exchange's best round there
    # (`_exchange._finish`).
    optimum = np.array([
        reference.sampled_lp({k: float(ps[k][i]) for k in FIELDS}, 10, 1001).peak_acceleration
        for i in range(24)
    ])  # fmt: skip
    for plan in (full8, full64):
        claimed = np.asarray(plan.feasible)
        gap = np.asarray(plan.peak_acceleration, np.float64)[claimed] / optimum[claimed] - 1
        assert gap.max() <= 1e-3, gap.max()


def test_float64_plans_in_tiles_of_8_and_64_agree(x64):
    """float64, exact mode: the tile programme of 64 segments (XLA:CPU's fusion emitters, the
    grid stage and exchange in chunks of 8) plans what the tile of 8 (legacy emitters) plans,
    peaks to 1e-9 relative and the same verdicts. The two-pass argmin once read two copies of
    the grid's pricing that XLA had fused into each of its reductions and rounded differently:
    no entry equalled the minimum, the pivot's index was out of range, the grid stage ran to
    its cap of 128 pivots, and a plan came back up to 147 % above the dense LP's optimum
    (`_kernels.lead_argmin_two_pass`; rows 64-127 of this set, lane 1 of each chunk)."""
    ps = reference.random_problems(0, 128)
    p = _problem(ps, jnp.float64)
    kw = dict(key=jax.random.key(0), solver="exact")
    tile64 = plan_segments(p, tile=64, **kw)
    tile8 = plan_segments(p, tile=8, **kw)
    np.testing.assert_array_equal(np.asarray(tile64.feasible), np.asarray(tile8.feasible))
    np.testing.assert_allclose(np.asarray(tile64.peak_acceleration),
                               np.asarray(tile8.peak_acceleration), rtol=1e-9)  # fmt: skip


def test_tiles_run_in_threads_give_the_same_bits(monkeypatch, x64):
    """On the CPU the tiles of one call run in threads (`_segment._tile_workers`): the plans
    are bitwise those of running the tiles one after another in the calling thread. float64,
    several tiles in flight, as when a batched LAPACK LU once deadlocked two tiles (1,000
    segments, tiles of 512)."""
    from jaxqpso import _segment

    ps = reference.random_problems(9, 200)
    p = _problem(ps, jnp.float64)
    kw = dict(key=jax.random.key(0), solver="exact", tile=TILE_F64)
    threaded = plan_segments(p, **kw)
    assert _segment._tile_workers(3) == min(3, len(os.sched_getaffinity(0)))
    monkeypatch.setattr(_segment, "_tile_workers", lambda count: 1)
    serial = plan_segments(p, **kw)
    for a, b in zip(jax.tree_util.tree_leaves(threaded), jax.tree_util.tree_leaves(serial),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_boundary_correction_meets_the_conditions_of_float32_coefficients():
    """`_exact.meet_boundary_conditions` on float32 coefficients of +-300 amax in the middle
    (alternating, as in a nearly equioscillating plan) and of size amax next to the ends, with
    boundary data exact for them in float64 and then rounded to float32: as stored they miss
    v(T) = v1 or p(T) = p1 by up to > 1e-6 of amax T^2; corrected, by <= 5e-8 on every row
    (double-float residuals), with only c_k and c_(n-k) changed."""
    from jaxqpso import _exact

    rng = np.random.default_rng(4)
    rows, n = 500, 10
    c = 300 * rng.uniform(0.5, 1.0, (rows, n + 1)) * (-1.0) ** np.arange(n + 1)
    c[:, [0, 1, 2, -3, -2, -1]] /= 300  # the coefficients next to the ends are of size amax
    t = rng.uniform(0.5, 3.0, rows)
    p0, v0 = rng.normal(size=rows), rng.normal(size=rows)
    c32 = c.astype(np.float32).astype(np.float64)  # the boundary data of the float32 values
    t32, p032, v032 = (x.astype(np.float32).astype(np.float64) for x in (t, p0, v0))
    weights = (n + 1 - np.arange(n + 1)) / ((n + 1) * (n + 2))
    v1 = v032 + t32 / (n + 1) * c32.sum(1)
    p1 = p032 + v032 * t32 + t32**2 * (c32 * weights).sum(1)
    # v1 and p1 rounded to float32 then miss the float32 coefficients' exact values.
    f = {k: x.astype(np.float32) for k, x in dict(p0=p0, v0=v0, p1=p1, v1=v1, duration=t).items()}
    zeros = np.zeros(rows, np.float32)
    prob = SegmentProblem(f["p0"], f["v0"], zeros, f["p1"], f["v1"], zeros, f["duration"],
                          zeros + 1, zeros + 1, zeros + 1)  # fmt: skip

    g = {k: x.astype(np.float64) for k, x in f.items()}  # what the planner sees

    def errors(coeffs):
        """max(|v(T) - v1| T, |p(T) - p1|) / (amax T^2), amax = 1, in float64."""
        k = np.asarray(coeffs, np.float64)
        tt = g["duration"]
        v_end = g["v0"] + tt / (n + 1) * k.sum(1)
        p_end = g["p0"] + g["v0"] * tt + tt**2 * (k * weights).sum(1)
        return np.maximum(np.abs(v_end - g["v1"]) * tt, np.abs(p_end - g["p1"])) / tt**2

    stored = jnp.asarray(c, jnp.float32)
    before = errors(stored)
    assert before.max() > 1e-6 and np.median(before) > 2e-7
    for k in (1, 2):
        fixed = jax.jit(_exact.meet_boundary_conditions, static_argnums=2)(stored, prob, k)
        assert np.all(errors(fixed) <= 5e-8)
        changed = np.flatnonzero(np.any(np.asarray(fixed) != np.asarray(stored), axis=0))
        assert set(changed) <= {k, n - k}


def test_small_solve_against_numpy(x64):
    """`_kernels.solve_small` (batch-minor LU with partial pivoting) against NumPy's LAPACK
    solve, on systems whose rows span six orders of magnitude and on ones that need pivoting
    (a zero leading entry); float64 to 1e-9 relative, and an exactly singular system (a zero
    column) is not finite."""
    rng = np.random.default_rng(3)
    n, batch = 12, 40
    a = rng.standard_normal((batch, n, n)) * np.logspace(-3, 3, n)[None, :, None]
    a[:, 0, 0] = 0.0
    b = rng.standard_normal((batch, n))
    a[-1, :, 4] = 0.0  # a zero column: exactly singular
    x = np.asarray(kn.solve_small(jnp.asarray(np.moveaxis(a, 0, -1)), jnp.asarray(b.T))).T
    ref = np.linalg.solve(a[:-1], b[:-1, :, None])[..., 0]
    err = np.abs(x[:-1] - ref).max(axis=1) / np.abs(ref).max(axis=1)
    assert err.max() < 1e-9
    assert not np.all(np.isfinite(x[-1]))


def test_small_linear_solve_has_the_values_and_derivatives_of_the_solve(x64):
    """`_kernels.solve_small_linear` (the KKT solve of the exact solve's derivative) gives
    `solve_small`'s values bit for bit, and its derivatives, which are solves with a and a',
    agree with those of `solve_small` differentiated through its elimination loops, in forward
    and reverse mode, to 1e-10 relative (float64, well-conditioned systems that need
    pivoting)."""
    rng = np.random.default_rng(5)
    n, batch = 8, 16
    a0 = jnp.asarray(rng.standard_normal((n, n, batch)) + 4 * np.eye(n)[:, :, None])
    a0 = a0.at[0, 0].set(0.0)
    da = jnp.asarray(rng.standard_normal((n, n, batch)))
    b0 = jnp.asarray(rng.standard_normal((n, batch)))
    db = jnp.asarray(rng.standard_normal((n, batch)))
    w = jnp.asarray(rng.standard_normal((n, batch)))
    np.testing.assert_array_equal(np.asarray(kn.solve_small_linear(a0, b0)),
                                  np.asarray(kn.solve_small(a0, b0)))  # fmt: skip

    def along(solve):
        return lambda t: solve(a0 + t * da, b0 + t * db)

    for solve_fwd in (kn.solve_small, kn.solve_small_linear):
        assert np.all(np.isfinite(np.asarray(along(solve_fwd)(0.0))))
    tangent = [np.asarray(jax.jvp(along(f), (0.0,), (1.0,))[1])
               for f in (kn.solve_small, kn.solve_small_linear)]  # fmt: skip
    np.testing.assert_allclose(tangent[1], tangent[0], rtol=1e-10, atol=1e-12)

    def loss(solve):
        return lambda a, b: jnp.sum(w * solve(a, b))

    grads = [jax.jit(jax.grad(loss(f), argnums=(0, 1)))(a0, b0)
             for f in (kn.solve_small, kn.solve_small_linear)]  # fmt: skip
    for mine, ref in zip(grads[1], grads[0], strict=True):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(ref), rtol=1e-10, atol=1e-12)


def test_small_inverse_against_numpy(x64):
    """`_kernels.inverse_small` (batch-minor Gauss-Jordan with partial pivoting) against
    NumPy's LAPACK inverse, on matrices whose rows span six orders of magnitude and need
    pivoting (a zero leading entry): float64 to 1e-9 relative; an exactly singular matrix (a
    zero column) gives a non-finite inverse."""
    rng = np.random.default_rng(4)
    n, batch = 13, 40
    a = rng.standard_normal((batch, n, n)) * np.logspace(-3, 3, n)[None, :, None]
    a[:, 0, 0] = 0.0
    a[-1, :, 4] = 0.0
    inv = np.moveaxis(np.asarray(kn.inverse_small(jnp.asarray(np.moveaxis(a, 0, -1)))), -1, 0)
    ref = np.linalg.inv(a[:-1])
    err = np.abs(inv[:-1] - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
    assert err.max() < 1e-9
    assert not np.all(np.isfinite(inv[-1]))


def test_reinverted_basis_inverts_the_basis_rows(lp_set):
    """`_exchange.reinvert` after the grid stage in float32 (the 40 problems of `lp_set`,
    9-28 product-form pivots each): binv G = I for the basis rows G to 1e-2 in
    every segment (the rounding of a float32 inverse times the basis's condition), and x =
    binv hb meets the basis rows to 1e-4 of their scale; the product form had drifted at
    least 10 times further in some segment, so the check sees the drift it removes."""
    from jaxqpso import _exchange as ex

    ps, _ = lp_set
    settings = ex.ExchangeSettings()
    lay = ex.layout(10, settings.grid)

    @jax.jit
    def check(p):
        with jax.numpy_rank_promotion("allow"), kn.cpu_forms():
            prob, _, st = _after_the_grid_stage(p, lay, settings)
            fresh = ex.reinvert(lay, prob, st)
            g, h = ex._row_at(lay, prob, st.fam, st.tau, st.sgn)  # (vars, slots, B), (slots, B)
        return st.binv, fresh.binv, fresh.x, g, h, st.pivots

    old, new, x, g, h, pivots = (np.asarray(a, np.float64)
                                 for a in check(_problem(ps, jnp.float32)))  # fmt: skip
    assert pivots.mean() >= 10  # the product form has carried many pivots

    def drift(binv):  # max |binv G - I| per segment; G[slot, var] = g[var, slot]
        prod = np.einsum("vsb,swb->vwb", binv, np.moveaxis(g, 0, 1))
        return np.abs(prod - np.eye(g.shape[0])[:, :, None]).max(axis=(0, 1))

    assert drift(new).max() <= 1e-2  # 4.4e-3 measured: float32 rounding times the condition
    assert drift(old).max() >= 10 * drift(new).max()  # 0.65 measured
    resid = h - np.einsum("vsb,vb->sb", g, x)
    assert np.abs(resid).max() <= 1e-4 * max(1.0, np.abs(h).max())


# float32 problems on which the exchange with a product-form inverse only
# (`ExchangeSettings(reinvert=False)`) stalled: problems 1949, 6202 and 4465 of
# `reference.random_problems(1, 10000)` and 975 of the seed-7 tuning set
# (bench/core_quality.py); its plans were 1.3 %, 1.4 % and 2.3 % above the dense LP's optimum,
# and 4465's (15 % above) was not certified.
STALLED_FLOAT32 = [
    dict(p0=0.4498181768330854, v0=0.4133240408549577, a0=6.234552796736653,
         p1=21.890334228183807, v1=8.310285218994698, a1=-16.73484104141581,
         duration=3.5113326353172396, vmax=11.297481087819364, amax=76.12651891690062,
         jmax=294.6573227375936),
    dict(p0=-0.9504262320250383, v0=-0.17358357806760258, a0=-0.021981918439079554,
         p1=-3.7047319868524786, v1=0.0, a1=0.0, duration=50.829758725071756,
         vmax=0.22135386804906848, amax=0.04276228428504986, jmax=0.010125654825012835),
    dict(p0=73.84384970151434, v0=-10.939550757982532, a0=0.0, p1=347.0656254412674,
         v1=21.258521015233054, a1=-13.107795432262954, duration=21.740604724089614,
         vmax=33.02783902596297, amax=16.513414823232406, jmax=11.598608093682687),
    dict(p0=15.21376913360064, v0=-2.4341416114536054, a0=-2.245882141244322,
         p1=-61.86757300419254, v1=12.746881489617248, a1=-6.591924860662314,
         duration=23.42522701649421, vmax=16.238168428179215, amax=13.98985304966832,
         jmax=12.580755716046534),
]  # fmt: skip


def test_float32_exchange_that_stalled_reaches_the_dense_lp():
    """With the basis inverse computed afresh at each exchange round after the first
    (`ExchangeSettings.reinvert`, the default), the float32 exact plans of
    `STALLED_FLOAT32` are certified and within 1e-4 of the optimum of the dense LP (HiGHS,
    1,001 points, on the problems as float32 stores them)."""
    rows = {k: np.asarray([r[k] for r in STALLED_FLOAT32]) for k in FIELDS}
    plan = plan_segments(_problem(rows, jnp.float32), key=jax.random.key(0), solver="exact",
                         tile=8)  # fmt: skip
    assert np.all(np.asarray(plan.feasible))
    for i in range(len(STALLED_FLOAT32)):
        seen = {k: float(np.float32(rows[k][i])) for k in FIELDS}
        lp = reference.sampled_lp(seen, 10, 1001)
        assert lp.status == "optimal"
        assert abs(float(plan.peak_acceleration[i]) / lp.peak_acceleration - 1) <= 1e-4


def test_single_segment_and_float32_float64_agree(request):
    # float32 before float64 is enabled: the float32 tile programme of the other small exact
    # plans here (with x64 enabled a float32 plan traces and compiles anew; that float32
    # inputs keep their dtype then is tests/test_validate.py's). Both in a tile of 8, the
    # programmes the suite's other small exact plans share; a single segment's default tile
    # (1) is planned by tests/test_segment.py::test_table1_reaches_the_boundary_acceleration.
    p = SegmentProblem(0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 1.2, 2.0, 6.0, 60.0)
    f32 = plan_segments(
        SegmentProblem(*(jnp.float32(x) for x in p)), key=jax.random.key(0), solver="exact",
        tile=8,
    )
    request.getfixturevalue("x64")
    f64 = plan_segments(p, key=jax.random.key(0), solver="exact", tile=8)
    assert f64.coeffs.dtype == jnp.float64 and f32.coeffs.dtype == jnp.float32
    assert bool(f64.feasible) and bool(f32.feasible)
    np.testing.assert_allclose(
        float(f32.peak_acceleration), float(f64.peak_acceleration), rtol=1e-4
    )
