"""Reliability of the public planner: bad input, infeasible and extreme problems, verification at
scale, determinism.

Every check of a plan here is independent of the planner's own arithmetic: limits, boundary
conditions and peaks are measured by the float64 NumPy evaluator `reference.check_plans` (grid
plus golden-section search, written from the model's definition), and least violations are
compared with the dense-grid linear programme `jaxqpso.reference.sampled_lp` (HiGHS).

Tolerances (the guarantee stated in README, "Guarantees"): a plan with feasible=True meets every
limit up to a relative 1e-5 in float32 and 1e-9 in float64, and its boundary conditions hold to
1e-5 (float32) and 1e-11 (float64) relative to the segment's scale (`reference.BOUNDARY_TOL`).
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxqpso
from jaxqpso import SegmentProblem, plan_path, plan_segments, reference
from jaxqpso._validate import InvalidInputError

FIELDS = reference.FIELDS
# Table 1 of the paper (split of the row as in PAPER-NOTES.md), T = 6.
TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0,
    duration=6.0, vmax=800.0, amax=400.0, jmax=200.0,
)  # fmt: skip
# Number of random problems of the CI verification (the issue asks for >= 100,000).
CI_COUNT = 100_000
CI_CHUNK = 25_000
# The tile of this file's default plans: the one the verification's chunks plan in, and in
# float64 that of the suite's other default float64 plans (tests/test_segment.py,
# tests/test_path.py), so that each dtype's default planner is compiled once.
TILE = 512


def problem_of(rows, dtype=jnp.float32):
    """SegmentProblem of a list of dicts (or one dict of arrays), fields as `dtype` arrays."""
    if isinstance(rows, dict):
        return SegmentProblem(*(jnp.asarray(rows[k], dtype) for k in FIELDS))
    return SegmentProblem(*(jnp.asarray([r[k] for r in rows], dtype) for k in FIELDS))


def host(plan):
    return jax.tree_util.tree_map(np.asarray, plan)


def measured(rows, plan, dtype):
    """Independent float64 measurements of the plans, on the problems as the planner saw them."""
    if not isinstance(rows, dict):
        rows = {k: np.array([r[k] for r in rows]) for k in FIELDS}
    seen = {k: np.asarray(np.asarray(rows[k], dtype), np.float64) for k in FIELDS}
    return reference.check_plans(seen, np.asarray(plan.coeffs))


def assert_all_outputs_finite(plan):
    for name, x in plan._asdict().items():
        assert np.all(np.isfinite(np.asarray(x, np.float64))), name


# --------------------------------------------------------------------------------------------
# Bad input: a clear error naming field and first index, raised before compilation
# --------------------------------------------------------------------------------------------


@pytest.fixture
def no_compile(monkeypatch):
    """Fail the test if the planner's compiled function is reached (validation must come first)."""

    def boom(*args, **kwargs):
        raise AssertionError("the compiled planner was called on invalid input")

    monkeypatch.setattr(jaxqpso._segment, "_plan_flat", boom)
    monkeypatch.setattr(jaxqpso._path, "plan_segments", boom)


def table1_batch(n=5, **overrides):
    fields = {k: np.full(n, v) for k, v in TABLE1.items()}
    fields.update({k: np.asarray(v) for k, v in overrides.items()})
    return SegmentProblem(**fields)


def with_value(field, index, value, n=5):
    x = np.full(n, TABLE1[field])
    x[index] = value
    return table1_batch(n, **{field: x})


BAD_VALUES = [
    *[(f, np.nan) for f in FIELDS],
    *[(f, np.inf) for f in ("p0", "v1", "duration", "jmax")],
    *[(f, -np.inf) for f in ("a0", "p1")],
    *[(f, v) for f in ("duration", "vmax", "amax", "jmax") for v in (0.0, -1.0)],
    ("v0", 800.5), ("v1", -801.0), ("a0", 401.0), ("a1", -400.5), ("p0", 1e39),
]  # fmt: skip


@pytest.mark.parametrize(("field", "value"), BAD_VALUES)
def test_bad_values_name_field_and_first_index_before_compiling(no_compile, field, value):
    problem = with_value(field, [2, 4], value)
    with pytest.raises(ValueError, match=rf"SegmentProblem\.{field}\[2\]") as err:
        plan_segments(problem, key=jax.random.key(0))
    assert isinstance(err.value, InvalidInputError)
    assert (err.value.field, err.value.index) == (field, (2,))


def test_first_index_in_a_2d_batch_is_named(no_compile):
    jmax = np.full((3, 4), 200.0)
    jmax[1, 2] = jmax[2, 0] = -5.0
    with pytest.raises(InvalidInputError, match=r"jmax\[1, 2\]: jmax = -5 must be > 0"):
        plan_segments(table1_batch(1, jmax=jmax), key=jax.random.key(0))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        (dict(amax=np.full(4, 400.0)), r"\(3,\) \(p0\) and \(4,\) \(amax\) do not broadcast"),
        (dict(vmax=np.array([1 + 0j, 1, 1])), r"vmax: dtype complex"),
        (dict(p1=np.array([True, False, True])), r"p1: dtype boolean"),
        (dict(duration=np.array(["6", "6", "6"])), r"duration: dtype <U1"),
        (dict(a0=np.zeros(0)), r"p0, a0: shapes \(3,\) \(p0\) and \(0,\) \(a0\) do not"),
        (dict(n=0), r"SegmentProblem\.p0: the batch is empty"),
        (dict(n=0, v0=np.zeros((2, 0))), r"the batch is empty"),
    ],
)
def test_shapes_dtypes_and_empty_batches_are_rejected(no_compile, overrides, match):
    overrides = dict(overrides)
    with pytest.raises(InvalidInputError, match=match):
        plan_segments(table1_batch(overrides.pop("n", 3), **overrides), key=jax.random.key(0))


PATH_T = np.array([0.0, 1.0, 2.0, 3.0])
PATH_Q = np.stack([np.sin(PATH_T), 0.5 * PATH_T], axis=1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(times=np.array([0.0, 1.0, 1.0, 3.0])), r"times\[2\]: times must be strictly incr"),
        (dict(times=np.array([0.0, 2.0, 1.0, 3.0])), r"times\[2\]: times must be strictly incr"),
        (dict(times=np.array([0.0, 1.0, np.nan, 3.0])), r"times\[2\]: value is nan"),
        (dict(positions=np.where(PATH_Q == PATH_Q[3, 1], np.inf, PATH_Q)), r"positions\[3, 1\]"),
        (dict(positions=PATH_Q[:3]), r"positions: has 3 rows but times has 4"),
        (dict(vmax=np.array([5.0, 0.0])), r"vmax\[1\]: vmax = 0 must be > 0"),
        (dict(jmax=np.array([5.0, 5.0, 5.0])), r"jmax: must be a scalar or have shape \(2,\)"),
        (dict(velocities=np.full((4, 2), 6.0)), r"velocities\[0, 0\]: \|v\| = 6 exceeds vmax"),
    ],
)
def test_plan_path_bad_input_names_field_and_index(no_compile, kwargs, match):
    args = dict(times=PATH_T, positions=PATH_Q, vmax=5.0, amax=5.0, jmax=20.0)
    args.update(kwargs)
    times, positions = args.pop("times"), args.pop("positions")
    with pytest.raises(InvalidInputError, match=match):
        plan_path(times, positions, key=jax.random.key(0), **args)


def test_inside_jit_invalid_rows_are_flagged_and_outputs_nan_free(exact_in_jit):
    """Under jax.jit values cannot be checked: invalid rows give feasible=False, zero coeffs and
    an infinite violation; no output is NaN; the valid rows are bit for bit those of the same
    programme without the invalid neighbours, and their certified peaks those of a direct call
    (the CPU tile programme, whose rounding differs: the float32 coefficients of Table 1's
    optimum moved by 6e-5 relative in one of them) to 1e-5."""
    rows = [dict(TABLE1) for _ in range(8)]
    rows[1]["v0"] = np.nan
    rows[2]["duration"] = -6.0
    rows[3]["jmax"] = 0.0
    rows[4]["a1"] = 1e3  # |a1| > amax
    rows[5]["p1"] = np.inf
    rows[6]["vmax"] = -800.0
    problem = problem_of(rows)
    # The exact solver alone: the handling of invalid rows is common to every solver
    # (_segment._plan_tile and the stages it is made of), and it compiles in half the time of
    # the default pipeline.
    kw = dict(solver="exact", tile=8)
    plan = host(exact_in_jit(problem, jax.random.key(0)))
    for name, x in plan._asdict().items():
        assert not np.isnan(np.asarray(x, np.float64)).any(), name
    assert plan.feasible.tolist() == [True] + [False] * 6 + [True]
    assert np.all(plan.coeffs[1:7] == 0) and np.all(np.isinf(plan.max_violation[1:7]))
    assert np.all(np.isfinite(plan.coeffs))
    # Row independence: an invalid neighbour changes nothing in a valid row (same index, key).
    clean = host(exact_in_jit(problem_of([TABLE1] * 8), jax.random.key(0)))
    np.testing.assert_array_equal(plan.coeffs[[0, 7]], clean.coeffs[[0, 7]])
    direct = host(plan_segments(problem_of([TABLE1] * 8), key=jax.random.key(0), **kw))
    np.testing.assert_allclose(plan.peak_acceleration[[0, 7]], direct.peak_acceleration[[0, 7]],
                               rtol=1e-5)  # fmt: skip
    valid = plan._replace(coeffs=plan.coeffs[[0, 7]])
    meas = measured([rows[0], rows[7]], valid, np.float32)
    assert np.all(meas["violation"] <= reference.VIOLATION_TOL["float32"])


# --------------------------------------------------------------------------------------------
# Valid but infeasible problems: feasible=False, the least violation, finite outputs
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_too_short_durations_give_the_least_violation(dtype, request):
    """Durations 0.5 x ruckig's time-optimal one have no trajectory meeting the limits. The
    planner's max_violation must not be below the exact least violation of its own model
    (the dense-grid LP at the default degree 10, a relaxation, so a lower bound) by more than
    rounding (1e-6 relative, 1e-5 in float32), and must be within 1e-3 relative above it."""
    if dtype == "float64":
        request.getfixturevalue("x64")
    ps = reference.random_problems(3, 8)
    rows = {k: np.asarray(ps[k]) for k in FIELDS}
    rows["duration"] = 0.5 * ps.t_opt
    plan = host(plan_segments(problem_of(rows, dtype), key=jax.random.key(0), tile=TILE))
    assert_all_outputs_finite(plan)
    assert not plan.feasible.any()
    seen = {k: np.asarray(np.asarray(rows[k], dtype), np.float64) for k in FIELDS}
    least = np.array(
        [reference.sampled_lp({k: seen[k][i] for k in FIELDS}, 10).max_violation
         for i in range(8)]
    )
    assert np.all(least > 0.5)  # the case is what it claims: far from feasible
    rtol = 1e-5 if dtype == "float32" else 1e-6
    assert np.all(plan.max_violation >= least * (1 - rtol))
    assert np.all(plan.max_violation <= least * (1 + 1e-3))
    # The reported violation is an upper bound on the continuous-time one (dense check).
    meas = measured(rows, plan, dtype)
    assert np.all(1 + meas["violation"] <= (1 + plan.max_violation) * (1 + rtol))
    assert np.all(meas["boundary_error"] <= reference.BOUNDARY_TOL[dtype])


# --------------------------------------------------------------------------------------------
# Extreme but valid values
# --------------------------------------------------------------------------------------------


def scaled(problem, length, time):
    """The same motion in other units: positions x length, times x time."""
    power = dict(p0=0, p1=0, v0=1, v1=1, vmax=1, a0=2, a1=2, amax=2, jmax=3)
    out = {k: v * length / time ** power[k] for k, v in problem.items() if k != "duration"}
    return dict(out, duration=problem["duration"] * time)


_UNIT = dict(p0=0.0, v0=0.0, a0=0.0, p1=0.0, v1=0.0, a1=0.0, duration=2.0, vmax=1.0, amax=1.0,
             jmax=1.0)  # fmt: skip
# (name, problem, feasible in the model); checked against the dense-grid LP in the test.
EXTREME = [
    *[
        (f"table1 L={length:g} T={time:g}", scaled(TABLE1, length, time), True)
        for length in (1e-6, 1e6)
        for time in (1e-3, 1.0, 1e3)
    ],
    ("zero move at rest", dict(_UNIT), True),
    ("zero move out and back", dict(_UNIT, v0=0.5, v1=-0.5, duration=4.0), True),
    ("v0 = vmax", dict(_UNIT, v0=1.0, p1=2.5, duration=4.0), True),
    ("a0 = amax", dict(_UNIT, a0=1.0, p1=1.0, duration=4.0), True),
    ("v0 = -vmax, a0 = amax", dict(_UNIT, v0=-1.0, a0=1.0, p1=-1.0, duration=4.0), True),
    ("cruise at vmax", dict(_UNIT, v0=1.0, v1=1.0, p1=2.0), True),
    # v(t) > vmax right after t = 0 for every trajectory: valid input, never feasible.
    ("v0 = vmax, a0 = amax", dict(_UNIT, v0=1.0, a0=1.0, p1=3.0, duration=4.0), False),
    # Slows down from vmax and speeds back up to it: no degree-8 plan exists (the previous
    # default), a degree-10 one does (the hull LP at degree 10 proves it).
    (
        "v = vmax, a = -amax, +amax",
        dict(_UNIT, v0=1.0, v1=1.0, a0=-1.0, a1=1.0, p1=6.0, duration=8.0),
        True,
    ),  # fmt: skip
]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_extreme_but_valid_values(dtype, request):
    if dtype == "float64":
        request.getfixturevalue("x64")
    rows = [p for _, p, _ in EXTREME]
    expect = np.array([f for _, _, f in EXTREME])
    # Labels by the hull LP (degree 10, 8 pieces: conservative, so "optimal" proves a plan
    # exists); least violations by the dense-grid LP (a relaxation: a lower bound).
    hull = [reference.hull_lp(p, 10, 8) for p in rows]
    assert [s.status == "optimal" for s in hull] == expect.tolist()  # the cases are as labelled
    lp = [reference.sampled_lp(p, 10) for p in rows]
    plan = host(plan_segments(problem_of(rows, dtype), key=jax.random.key(0), tile=TILE))
    assert_all_outputs_finite(plan)
    # A boundary state exactly at its limit leaves the exact solver no margin there: its plan
    # may be certified a rounding error (1e-6, float32 1e-5) above the limit and come back
    # infeasible (a known limitation, README "Guarantees"); every other case is as labelled.
    at_limit = np.array([
        abs(p["v0"]) == p["vmax"] or abs(p["v1"]) == p["vmax"]
        or abs(p["a0"]) == p["amax"] or abs(p["a1"]) == p["amax"] for p in rows
    ])
    free = ~at_limit | ~expect
    assert plan.feasible[free].tolist() == expect[free].tolist(), [n for n, *_ in EXTREME]
    assert np.all(plan.max_violation[at_limit & expect] <= (1e-6 if dtype == "float64" else 1e-5))
    meas = measured(rows, plan, dtype)
    assert np.all(meas["boundary_error"] <= reference.BOUNDARY_TOL[dtype])
    assert np.all(meas["violation"][plan.feasible] <= reference.VIOLATION_TOL[dtype])
    # Infeasible cases: within 1 % above the least violation of the dense-grid LP.
    least = np.array([s.max_violation for s in lp])[~expect]
    assert np.all(plan.max_violation[~expect] >= least * (1 - 1e-5))
    assert np.all(plan.max_violation[~expect] <= least * (1 + 1e-2))
    # The scaled Table 1 cases are one motion in six unit systems: the same peak relative to
    # amax (the planner normalises every segment; 1e-3 covers differences of the swarm's path).
    ratio = plan.peak_acceleration[:6] / np.array([p["amax"] for p in rows[:6]])
    np.testing.assert_allclose(ratio, 350.0 / 400.0, rtol=1e-3)
    assert plan.peak_acceleration[6] <= 1e-6  # zero move at rest: a = 0


def test_boundary_state_within_the_validation_tolerance_is_planned(x64):
    """|v0| = vmax (1 + 5e-7) passes validation (BOUNDARY_RTOL = 1e-6), so it is a valid problem
    with no feasible trajectory: a least-violation plan that keeps the boundary states, with
    max_violation 5e-7 (v(0) itself), not zeroed coefficients with an infinite violation."""
    row = dict(p0=0.0, v0=1.0 + 5e-7, a0=0.0, p1=1.0, v1=0.0, a1=0.0, duration=2.0, vmax=1.0,
               amax=2.0, jmax=10.0)  # fmt: skip
    plan = host(plan_segments(problem_of([row], "float64"), key=jax.random.key(0),
                              tile=TILE))
    assert_all_outputs_finite(plan)
    assert not plan.feasible[0]
    assert 4e-7 <= plan.max_violation[0] <= 1e-6
    meas = measured([row], plan, "float64")
    assert np.all(meas["boundary_error"] <= reference.BOUNDARY_TOL["float64"])


# --------------------------------------------------------------------------------------------
# Verification at scale
# --------------------------------------------------------------------------------------------


# The three plans of the 10^7 float32 verification at the new defaults whose boundary errors
# exceeded 1e-5 before `_exact.meet_boundary_conditions` (1.09e-5, 1.15e-5, 1.23e-5; all
# infeasible, least-violation plans with coefficients ~300 amax): problem inputs as generated.
VERIFY_BOUNDARY_CASES = [
    dict(p0=10.861895561218262, v0=-11.789331436157227, a0=0.0, p1=-41.597747802734375,
         v1=16.963306427001953, a1=-7.756626605987549, duration=17.509313583374023,
         vmax=16.963306427001953, amax=7.756626605987549, jmax=21.691560745239258),
    dict(p0=0.018479421734809875, v0=0.29985907673835754, a0=-1.7137715816497803,
         p1=-0.051589999347925186, v1=-0.32649630308151245, a1=1.3862804174423218,
         duration=1.1225978136062622, vmax=0.3267374634742737, amax=3.304961919784546,
         jmax=201.49652099609375),
    dict(p0=222.62161254882812, v0=0.0, a0=0.0, p1=3322.52490234375, v1=167.8196258544922,
         a1=-30.02777671813965, duration=65.99762725830078, vmax=172.4569549560547,
         amax=44.78136444091797, jmax=31.5584659576416),
]  # fmt: skip


def test_float32_boundary_conditions_hold_for_large_coefficients():
    """Plans whose Bernstein coefficients are hundreds of times amax (least-violation plans
    that nearly equioscillate, found by the 10^7 verification) meet their boundary conditions
    to 1e-6 of the scale in float32, measured in float64 by `reference.check_plans` (before
    the compensated correction, in this file's tile: 1.09e-5, 1.15e-5 and 1.23e-5)."""
    plan = host(plan_segments(problem_of(VERIFY_BOUNDARY_CASES), key=jax.random.key(5),
                              tile=TILE))  # fmt: skip
    assert not plan.feasible.any()
    amax = np.array([r["amax"] for r in VERIFY_BOUNDARY_CASES])
    assert np.all(np.abs(plan.coeffs).max(axis=1) > 100 * amax)
    seen = {k: np.asarray(np.asarray([r[k] for r in VERIFY_BOUNDARY_CASES], np.float32),
                          np.float64) for k in FIELDS}  # fmt: skip
    assert np.all(reference.check_plans(seen, plan.coeffs)["boundary_error"] <= 1e-6)


def test_a_maximum_away_from_the_active_ones_is_priced():
    """Problem 3088 of `reference.random_problems(3, 4096)`, planned (float32, default
    pipeline) in its tile of 512 (problems 3072-3583). The dense LP solves it with a 0.5 %
    margin. Its jerk had a maximum 0.7 % over jmax between two grid points while the exchange
    priced, per family, the most violated grid point and the grid point of the quadratic
    estimate's most violated maximum: both lay next to a jerk row at its limit, whose own
    candidate was priced already. The exchange stopped with the plan certified infeasible,
    in both solvers. With the estimate's most violated maximum away from the basis rows
    priced too, the plan is certified, its dense check (20,001 points) holds every limit
    to float32 rounding and its certified peak is not below the dense LP's optimum."""
    ps = reference.random_problems(3, 4096)
    rows = {k: ps[k][3072:3584] for k in FIELDS}
    i = 3088 - 3072
    row = {k: float(rows[k][i]) for k in FIELDS}
    margin = {k: row[k] * (0.995 if k in ("vmax", "amax", "jmax") else 1.0) for k in row}
    assert reference.sampled_lp(margin, 10, 1001).status == "optimal"
    plan = host(plan_segments(problem_of(rows), key=jax.random.key(0), tile=TILE))
    assert bool(plan.feasible[i])
    seen = {k: np.array([float(np.float32(v))]) for k, v in row.items()}
    chk = reference.dense_check(seen, np.asarray(plan.coeffs[i : i + 1], np.float64), 20001)
    assert chk.max_violation[0] <= 1e-5
    lp = reference.sampled_lp({k: v[0] for k, v in seen.items()}, 10, 1001)
    assert float(plan.peak_acceleration[i]) >= lp.peak_acceleration * (1 - 1e-5)


def test_independent_checker_finds_violations_and_boundary_errors():
    """The checker used below is not vacuous: it measures a known continuous maximum between
    grid points to 1e-12, and flags a plan claimed feasible that exceeds amax by 1e-4 and a plan
    whose end position is off by 1e-4 of the scale."""
    # a(tau) = 1 - 4 (tau - 0.3001)^2 on [0, 1]: max |a| is exactly 1, at tau = 0.3001 (off-grid).
    poly = np.polynomial.Polynomial([1 - 4 * 0.3001**2, 8 * 0.3001, -4.0])
    # Bernstein coefficients of a quadratic c0 + c1 x + c2 x^2: c0, c0 + c1/2, c0 + c1 + c2.
    c0, c1, c2 = poly.coef
    bern = np.array([[c0, c0 + c1 / 2, c0 + c1 + c2]])
    assert abs(reference.continuous_max_abs(bern)[0] - 1.0) <= 1e-12
    rows = {k: np.array([TABLE1[k]] * 3) for k in FIELDS}
    lp = reference.hull_lp(TABLE1, 10, 4)  # feasible in continuous time (convex hulls)
    coeffs = np.stack([lp.coeffs] * 3)
    peak = reference.continuous_max_abs(coeffs[:1])[0]
    coeffs[1] *= (1 + 1e-4) * TABLE1["amax"] / peak  # max |a| now 1e-4 above amax
    plan = jaxqpso.SegmentPlan(
        coeffs=coeffs,
        peak_acceleration=np.full(3, peak),
        peak_velocity=np.zeros(3),
        peak_jerk=np.zeros(3),
        velocity_violation=np.zeros(3),
        acceleration_violation=np.zeros(3),
        jerk_violation=np.zeros(3),
        max_violation=np.zeros(3),
        feasible=np.ones(3, bool),
        objective=np.full(3, peak),
        history=np.zeros((3, 1)),
        history_violation=np.zeros((3, 1)),
    )
    v = reference.verdict(rows, plan, "float64")
    assert v["feasible_violating"] == 1 and v["failures"][0]["index"] == 1
    scale = max(abs(TABLE1["p0"]), abs(TABLE1["p1"]), TABLE1["amax"] * TABLE1["duration"] ** 2)
    rows["p1"][2] += 1e-4 * scale
    v = reference.verdict(rows, plan._replace(coeffs=np.stack([lp.coeffs] * 3)), "float64")
    assert v["boundary_failures"] == 1 and v["feasible_violating"] == 0


def test_random_verification_at_scale():
    """CI_COUNT random problems (half feasible by construction, half stress cases), planned at
    the default settings in chunks of CI_CHUNK (one compiled shape, index_offset), every plan
    checked by the independent float64 evaluator: no NaN or infinity, no feasible=True plan
    beyond 1e-5 relative violation, boundary conditions within 1e-5, max_violation an upper
    bound of the measured violation. Also: at least 90 % of the problems that have a
    jerk-limited trajectory (durations 1.0-3.0 x the time-optimal one) are feasible in the
    model, so that most claims are exercised."""
    key = jax.random.key(20240607)
    total = None
    feasible_long, count_long = 0, 0
    for c, offset in enumerate(range(0, CI_COUNT, CI_CHUNK)):
        fields = reference.mixed_problems(1000 + c, CI_CHUNK)
        plan = host(plan_segments(problem_of(fields), key=key, index_offset=offset))
        total = reference.merge_verdicts(total, reference.verdict(fields, plan, "float32", offset))
        from_ruckig = np.arange(CI_CHUNK) < CI_CHUNK // 2
        feasible_long += int(plan.feasible[from_ruckig].sum())
        count_long += int(from_ruckig.sum())
    report = {k: v for k, v in total.items() if k != "failures"}
    assert total["count"] == CI_COUNT
    assert total["non_finite"] == 0, total["failures"]
    assert total["feasible_violating"] == 0, total["failures"]
    assert total["boundary_failures"] == 0, total["failures"]
    assert total["bound_failures"] == 0, total["failures"]
    assert total["feasible"] >= 0.5 * CI_COUNT, report  # the check has many claims to test
    assert feasible_long >= 0.9 * count_long, report


# --------------------------------------------------------------------------------------------
# Determinism
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", ["float32"])
def test_same_key_same_plan_across_calls_batch_sizes_and_chunks(dtype, request):
    """With one tile size, segment i's plan is bit for bit the same in a batch of 1, 37 or
    300, in a chunk planned with index_offset, and in a second call; the batch of 283 sits in
    the range (255-300 rows) where XLA:CPU once miscompiled a reduction. (Across tile sizes
    plans agree to rounding: tests/test_core.py.)"""
    if dtype == "float64":
        request.getfixturevalue("x64")
    fields = reference.mixed_problems(7, 300)
    problem = problem_of(fields, dtype)
    key = jax.random.key(11)

    def rows(a, b):
        return SegmentProblem(*(f[a:b] for f in problem))

    full = host(plan_segments(problem, key=key, tile=TILE))
    again = host(plan_segments(problem, key=key, tile=TILE))
    for x, y in zip(full, again, strict=True):
        np.testing.assert_array_equal(x, y)
    for start, size in ((0, 1), (200, 1), (0, 37), (250, 37), (10, 283)):
        part = host(plan_segments(rows(start, start + size), key=key, index_offset=start,
                                  tile=TILE))
        for name, x in part._asdict().items():
            np.testing.assert_array_equal(x, getattr(full, name)[start : start + size], name)
    other = host(plan_segments(problem, key=jax.random.key(12), tile=TILE))
    # The key matters (to the swarm; the exact solver uses none). At the default budget beside
    # the exact solver (8 x 1) the swarm's best is mostly its particle at z = 0, which no key
    # moves, so the key shows in the swarm's history of a few rows (8 of these 300 when
    # measured; none of the first 37), and in none of these plans.
    assert not np.array_equal(other.history, full.history)


def test_random_problems_does_not_raise_on_a_ruckig_error():
    ps = reference.random_problems(7, 300)
    assert ps["duration"].shape == (300,)


def test_max_abs_finds_the_larger_of_two_near_equal_peaks(x64):
    """A planned (infeasible) segment's acceleration from the float64 verification: peaks at
    tau = 0.146 (91.09727) and tau = 0.844 (91.0869), whose grid samples rank them the other way.
    The reference maximum is from 200,001 dense points and the golden-section search."""
    c = np.array([0.0, 165.2474096183488, 164.88447736266278, -121.42626787088187,
                  -123.79035928311328, 320.37731489579147, -268.47498019242835,
                  -146.95762007499798, 18.44207410945258])  # fmt: skip
    dense = np.abs(reference._basis(8, np.linspace(0.0, 1.0, 200_001)) @ c).max()
    golden = reference.continuous_max_abs(c[None, :])[0]
    assert golden >= dense and abs(golden - 91.0972656) <= 1e-6
    got = float(jaxqpso._bernstein.max_abs(jnp.asarray(c[None, :]))[0])
    assert abs(got - golden) <= 1e-6 * golden


def test_verification_reference_polishes_several_grid_maxima():
    """A planned segment's acceleration (float64 verification, seed 1) with two near-equal
    peaks that the 257-point grid ranks the wrong way round: refining only the largest grid
    value reports 28.8195, 3.5e-5 low; the reference must agree with 200,001 dense points."""
    c = np.array([0.695996954761368, 29.632114687802773, 54.93896114488164, 19.598843604239875,
                  -4.668980609665821, -13.38864094629037, -57.87217677347152, -28.93611806225805,
                  0.0])  # fmt: skip
    dense = np.abs(reference._basis(8, np.linspace(0.0, 1.0, 200_001)) @ c).max()
    golden = reference.continuous_max_abs(c[None, :])[0]
    assert golden >= dense and golden - dense <= 1e-9 * dense
    assert reference.continuous_max_abs(c[None, :], candidates=1)[0] < dense * (1 - 1e-5)
