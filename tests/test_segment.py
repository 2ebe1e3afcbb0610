"""The segment planner's surface: objectives, solvers, shapes and transforms, checked densely.

The exact solver against the dense-grid LP is in tests/test_core.py; here every claim is
checked by dense NumPy evaluation, independent of the planner.
"""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso import SegmentProblem, evaluate, plan_segments, reference

DEGREE = 10  # the planner's default
COUNT = 300


@functools.cache
def _problem_set():
    return reference.random_problems(0, COUNT), None


def _as_problem(ps, dtype):
    return SegmentProblem(*(jnp.asarray(ps[f], dtype) for f in reference.FIELDS))


def _dense_violation(ps, coeffs):
    """Largest relative limit violation by dense NumPy evaluation (independent of the planner)."""
    t = np.linspace(0, 1, 2001)[None, :] * ps["duration"][:, None]
    _, v, a, j = reference.evaluate(ps, np.asarray(coeffs, np.float64), t)
    ratio = np.max(
        np.stack(
            [
                np.abs(v).max(-1) / ps["vmax"],
                np.abs(a).max(-1) / ps["amax"],
                np.abs(j).max(-1) / ps["jmax"],
            ]
        ),
        axis=0,
    )
    return ratio - 1.0, np.abs(a).max(-1)


@pytest.mark.parametrize("dtype,tol", [("float32", 1e-5), ("float64", 1e-9)])
def test_swarm_plans_are_certified_and_never_falsely_feasible(dtype, tol, request):
    """solver="swarm" (no LP): 60 seeded problems; no plan claimed feasible breaks a limit by
    more than `tol` under dense NumPy evaluation, the certified peak is the dense one to 1e-4,
    and most problems (> 80 %) are planned feasibly."""
    if dtype == "float64":
        request.getfixturevalue("x64")
    ps, _ = _problem_set()
    sub = {f: ps[f][:60] for f in reference.FIELDS}
    plan = plan_segments(_as_problem(sub, dtype), key=jax.random.key(0), solver="swarm",
                         num_iters=20)
    feasible = np.asarray(plan.feasible)
    violation, dense_peak = _dense_violation(sub, plan.coeffs)
    assert np.all(violation[feasible] <= tol)
    assert feasible.mean() > 0.8
    peak = np.asarray(plan.peak_acceleration, np.float64)
    assert np.all(peak >= dense_peak * (1 - 100 * np.finfo(dtype).eps))
    assert np.all(peak <= dense_peak * (1 + 1e-4))
    for field in plan:
        assert np.all(np.isfinite(np.asarray(field, np.float64)))


def test_boundary_conditions_hold_by_construction(x64):
    ps, _ = _problem_set()
    plan = plan_segments(_as_problem(ps, jnp.float64), key=jax.random.key(1))
    end = np.stack([np.zeros(COUNT), ps["duration"]], axis=-1)
    p, v, a, _ = (np.asarray(x) for x in evaluate(_as_problem(ps, jnp.float64), plan.coeffs, end))
    for got, field, lim in [(p, "p", None), (v, "v", "vmax"), (a, "a", "amax")]:
        scale = np.abs(np.stack([ps[field + "0"], ps[field + "1"]])).max(0)
        if lim is not None:
            scale = np.maximum(scale, ps[lim])
        else:
            scale = np.maximum(scale, ps["vmax"] * ps["duration"])
        assert np.all(np.abs(got[:, 0] - ps[field + "0"]) <= 1e-9 * scale)
        assert np.all(np.abs(got[:, 1] - ps[field + "1"]) <= 1e-9 * scale)


def test_table1_reaches_the_boundary_acceleration():
    # T = 6: the optimum of max|a| is |a0| = 350 (PAPER-NOTES); the tie-break keeps it. A
    # single segment at the defaults: the tile of 1 (`default_tile`), as in the docstring of
    # `plan_segments`.
    table1 = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 6.0, 800.0, 400.0, 200.0)
    plan = plan_segments(table1, key=jax.random.key(0))
    assert bool(plan.feasible)
    assert abs(float(plan.peak_acceleration) - 350.0) <= 350.0 * 1e-4


def test_tie_break_lowers_the_peak_jerk_among_equal_peaks(x64):
    """At T = 8 many plans share the least peak |a| = |a0| = 350; the tie-break picks the one
    of least peak jerk. Reference: the lexicographic optimum by two dense-grid LPs (HiGHS,
    `reference.sampled_lp`, then `reference.least_jerk_lp` within that peak, 2,001 samples, a
    relaxation). The plan's peak jerk (dense, 8,001 points) is no lower than that bound and
    within 1e-6 relative above it (the finish accepts an objective 100 x 1e-11 relative above
    the exchange's, which over the weight 1e-5 allows about 1e-4; observed: 8e-8)."""
    table1 = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 8.0, 800.0, 400.0, 200.0)
    # A tile of 8: the float64 exact programme of the suite's other small plans.
    plan = plan_segments(table1, key=jax.random.key(0), solver="exact", tile=8)
    assert bool(plan.feasible)
    assert abs(float(plan.peak_acceleration) - 350) < 0.05
    row = {k: float(v) for k, v in zip(SegmentProblem._fields, table1, strict=True)}
    peak = reference.sampled_lp(row, 10, 2001).peak_acceleration
    assert abs(peak - 350) < 1e-6  # the peak is tied: |a(0)| = 350 whatever the plan
    least = reference.least_jerk_lp(row, 10, float(plan.peak_acceleration), 2001)
    assert least < 0.6 * row["jmax"]  # the tie-break has room: jerk is not at its limit
    jerk = float(jnp.abs(evaluate(table1, plan.coeffs, jnp.linspace(0, 8.0, 8001))[3]).max())
    assert least * (1 - 1e-9) <= jerk <= least * (1 + 1e-6)


@pytest.mark.parametrize("objective", ["peak_jerk", "acceleration_squared", "jerk_squared"])
def test_other_objectives_improve_on_the_minimum_norm_start(x64, objective):
    # The swarm starts from the minimum-norm trajectory (particle 0), so wherever that start is
    # feasible the plan is feasible and at least as good, measured independently here.
    from scipy.integrate import simpson

    from jaxqpso import _bernstein as bz

    ps, _ = _problem_set()
    sub = {f: ps[f][:20] for f in reference.FIELDS}
    prob = _as_problem(sub, jnp.float64)
    # Tiles of 8 (the batch of 20 would take one of 64): these objectives' programmes are
    # compiled for this test only, and a tile of 8 compiles faster.
    plan = plan_segments(prob, key=jax.random.key(2), objective=objective, tile=8)
    start = np.asarray(bz.particular_coeffs(prob, DEGREE))

    def measured(coeffs):
        t = np.linspace(0, 1, 4001)[None, :] * sub["duration"][:, None]
        _, v, a, j = reference.evaluate(sub, coeffs, t)
        value = {
            "peak_jerk": np.abs(j).max(-1),
            "acceleration_squared": simpson(a**2, x=t, axis=-1),
            "jerk_squared": simpson(j**2, x=t, axis=-1),
        }[objective]
        ratio = np.max(
            [
                np.abs(v).max(-1) / sub["vmax"],
                np.abs(a).max(-1) / sub["amax"],
                np.abs(j).max(-1) / sub["jmax"],
            ],
            axis=0,
        )
        return value, ratio

    start_value, start_ratio = measured(start)
    plan_value, _ = measured(np.asarray(plan.coeffs))
    clear = start_ratio < 0.7  # feasible with a margin that no hull bound at S = 4 can eat
    assert clear.sum() >= 5
    assert np.all(np.asarray(plan.feasible)[clear])
    assert np.all(plan_value[clear] <= start_value[clear] * (1 + 1e-6))
    # The reported objective is the measured one (exact for the squared ones).
    if objective != "peak_jerk":
        np.testing.assert_allclose(np.asarray(plan.objective), plan_value, rtol=1e-8)


def test_callable_objective_with_per_segment_data():
    # Minimise the squared distance of a(T/2) from a per-segment target value.
    prob = SegmentProblem(0.0, 0.0, 0.0, jnp.array([1.0, 2.0]), 0.0, 0.0, 2.0, 10.0, 10.0, 100.0)
    target = jnp.array([0.5, -0.5])

    def objective(coeffs, problem, data):
        _, _, a, _ = evaluate(problem, coeffs, problem.duration[None] / 2)
        return (a[0] - data) ** 2

    plan = plan_segments(
        prob, key=jax.random.key(3), objective=objective, objective_data=target, num_iters=100
    )
    _, _, a, _ = evaluate(prob, plan.coeffs, jnp.array([1.0]))
    np.testing.assert_allclose(np.asarray(a[:, 0]), np.asarray(target), atol=1e-3)


def test_batch_shapes_jit_and_no_retrace():
    prob = SegmentProblem(
        0.0, 0.0, 0.0, jnp.arange(1.0, 7.0).reshape(2, 3), 0.0, 0.0, 2.0, 10.0, 10.0, 100.0
    )
    # The small swarm of tests/test_sharding.py and tests/test_cli_more.py: one programme for
    # the three. (Exact-solver transforms: test_core.py.)
    kw = dict(num_iters=4, num_particles=8, solver="swarm", tile=8)
    plan = plan_segments(prob, key=jax.random.key(0), **kw)
    assert plan.coeffs.shape == (2, 3, 11) and plan.history.shape == (2, 3, 4)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def planned(p1, key):
        p = prob._replace(p1=p1)
        return plan_segments(p, key=key, **kw).peak_acceleration

    first = planned(prob.p1, jax.random.key(0))
    second = planned(prob.p1 * 0.5, jax.random.key(1))  # new data, same shape: no retrace
    assert first.shape == second.shape == (2, 3)
    # Inside a caller's jit the tile compiles without the CPU options: equal to rounding.
    # (vmap and lax.scan of the planner: tests/test_core.py, with the exact solver; the tile
    # programme they trace is the same whatever the solver inside it.)
    np.testing.assert_allclose(np.asarray(first), np.asarray(plan.peak_acceleration), rtol=1e-5)


def test_a_tile_programme_compiles_each_stage_once():
    """A tile programme's first call compiles each of its stages once (lowered in turn and
    compiled in threads, `_segment._StagedTile.compile`), and a call on new data compiles
    none again: the stages' jits keep what the threads compiled. (A configuration no other
    test plans: the swarm alone at degree 6, in a tile of 1.)"""
    from jax import monitoring

    compiled = []

    def listen(name, duration, **kw):
        if name == "/jax/core/compile/backend_compile_duration":
            compiled.append(kw.get("fun_name", ""))

    prob = SegmentProblem(*(jnp.float32(v) for v in (0, 0, 0, 1, 0, 0, 2, 10, 10, 100)))
    kw = dict(degree=6, solver="swarm", num_particles=3, num_iters=2, tile=1)
    monitoring.register_event_duration_secs_listener(listen)
    try:
        plan_segments(prob, key=jax.random.key(0), **kw)
        first = [name for name in compiled if "_tile_" in name]
        compiled.clear()
        plan = plan_segments(prob._replace(p1=jnp.float32(0.5)), key=jax.random.key(1), **kw)
    finally:
        monitoring.unregister_event_duration_listener(listen)
    assert sorted(first) == ["jit(_tile_choose)", "jit(_tile_prepare)"], first
    assert not [name for name in compiled if "_tile_" in name], compiled
    assert plan.coeffs.shape == (7,) and bool(jnp.all(jnp.isfinite(plan.coeffs)))


def test_the_exact_mode_and_the_default_pipeline_share_the_exact_stages():
    """The exact solve's stages take their own statics only, so after the exact mode has
    planned a tile shape, the default pipeline (swarm+exact) of that shape compiles its swarm
    and choice stages and not the exact solve again. (Degree 6 in a tile of 1: a shape no
    other test plans.)"""
    from jax import monitoring

    compiled = []

    def listen(name, duration, **kw):
        if name == "/jax/core/compile/backend_compile_duration":
            compiled.append(kw.get("fun_name", ""))

    prob = SegmentProblem(*(jnp.float32(v) for v in (0, 0, 0, 1, 0, 0, 2, 10, 10, 100)))
    kw = dict(degree=6, tile=1, num_particles=3, num_iters=2)
    monitoring.register_event_duration_secs_listener(listen)
    try:
        exact = plan_segments(prob, key=jax.random.key(0), solver="exact", **kw)
        first = [name for name in compiled if "_tile_" in name]
        compiled.clear()
        both = plan_segments(prob, key=jax.random.key(0), solver="swarm+exact", **kw)
    finally:
        monitoring.unregister_event_duration_listener(listen)
    exact_stages = ("jit(_tile_exact_grid)", "jit(_tile_exact_rounds)",
                    "jit(_tile_exact_coefficients)")  # fmt: skip
    assert all(name in first for name in exact_stages), first
    later = [name for name in compiled if "_tile_" in name]
    assert sorted(later) == ["jit(_tile_choose)", "jit(_tile_prepare)"], later
    # Deb's rules never prefer a plan of larger certified violation.
    assert float(both.max_violation) <= float(exact.max_violation)


def test_a_callers_jit_on_the_cpu_traces_the_cpu_forms_and_takes_the_options():
    """Inside a caller's jit on the CPU the planner traces the kernels' CPU forms (no variadic
    argmin left in the programme), and `cpu_compiler_options` are the tile programmes' YNNPACK
    setting; a jit compiled with them plans what a direct call plans, to the rounding of
    another programme (certified peaks 1e-4, float32, the same verdicts)."""
    from jaxqpso import _segment, cpu_compiler_options, reference

    assert cpu_compiler_options() == _segment._ynn_off()
    ps = reference.random_problems(4, 8)
    prob = SegmentProblem(*(jnp.asarray(ps[f], jnp.float32) for f in reference.FIELDS))
    kw = dict(solver="exact", tile=8, check=False)

    def plan(p, key):
        return plan_segments(p, key=key, **kw)

    assert "argmin" not in str(jax.make_jaxpr(plan)(prob, jax.random.key(0)))
    inside = jax.jit(plan, compiler_options=cpu_compiler_options())(prob, jax.random.key(0))
    direct = plan(prob, jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(inside.feasible), np.asarray(direct.feasible))
    np.testing.assert_allclose(np.asarray(inside.peak_acceleration),
                               np.asarray(direct.peak_acceleration), rtol=1e-4)  # fmt: skip


def test_same_key_same_plan_and_batch_independence():
    ps, _ = _problem_set()
    prob = _as_problem({f: ps[f][:40] for f in reference.FIELDS}, jnp.float32)
    a = plan_segments(prob, key=jax.random.key(5), tile=8)
    b = plan_segments(prob, key=jax.random.key(5), tile=8)
    chex.assert_trees_all_equal(a, b)
    one = plan_segments(
        SegmentProblem(*(f[7:8] for f in prob)), key=jax.random.key(5), index_offset=7, tile=8
    )
    np.testing.assert_array_equal(np.asarray(one.coeffs[0]), np.asarray(a.coeffs[7]))


def test_ten_thousand_segments_in_one_call():
    ps, _ = _problem_set()
    idx = np.arange(10_000) % COUNT
    prob = SegmentProblem(*(jnp.asarray(ps[f][idx], jnp.float32) for f in reference.FIELDS))
    # The defaults: the tile programme test_reliability's random verification compiles too, so
    # the suite's shared compilation cache can serve one from the other.
    plan = plan_segments(prob, key=jax.random.key(0))
    assert plan.coeffs.shape == (10_000, DEGREE + 1)
    assert np.all(np.isfinite(np.asarray(plan.coeffs)))
    assert np.asarray(plan.feasible).mean() > 0.9


def test_degree_three_is_the_quintic(x64):
    # n = 3 leaves no free coefficient: the plan is the unique quintic, certified like any other.
    from jaxqpso import quintic_coeffs

    prob = SegmentProblem(0.0, 0.0, 0.0, jnp.array([1.0, 50.0]), 0.0, 0.0, 2.0, 10.0, 10.0, 100.0)
    plan = plan_segments(prob, key=jax.random.key(0), degree=3, num_iters=4, tile=8,
                         solver="swarm")
    np.testing.assert_allclose(
        np.asarray(plan.coeffs),
        np.asarray(quintic_coeffs(prob.broadcast())),
        rtol=1e-12,
        atol=1e-12,
    )
    # 1 unit in 2 s is easy; 50 units needs v = 46.9 > vmax = 10.
    assert np.asarray(plan.feasible).tolist() == [True, False]
    assert plan.history.shape == (2, 4)


def test_a_single_segment_plans_in_a_tile_of_one_like_a_tile_of_eight():
    """One segment per call plans in a tile of 1 (`default_tile`), another programme than the
    tile of 8 that plans the same rows in a batch: two float32 runs of the same solver. Each
    plan the tile of 1 claims feasible is (dense check, 10,001 points, 1e-5 relative), the
    verdicts agree except on at most one of 8 rows, and where both are feasible the certified
    peaks agree to 5e-3 relative, the bound tests/test_core.py states across tile sizes."""
    ps, _ = _problem_set()
    rows = {f: ps[f][:8] for f in reference.FIELDS}
    prob = _as_problem(rows, jnp.float32)
    # The tile of 8 at the defaults: test_same_key_same_plan_and_batch_independence's programme.
    eight = plan_segments(prob, key=jax.random.key(5), tile=8)
    one = [plan_segments(SegmentProblem(*(f[i] for f in prob)), key=jax.random.key(5),
                         index_offset=i) for i in range(8)]  # fmt: skip
    coeffs = np.stack([np.asarray(p.coeffs) for p in one])
    feasible = np.array([bool(p.feasible) for p in one])
    peak = np.array([float(p.peak_acceleration) for p in one])
    chk = reference.dense_check(rows, coeffs.astype(np.float64))
    assert np.all(chk.max_violation[feasible] <= 1e-5), chk.max_violation[feasible].max()
    assert np.sum(feasible != np.asarray(eight.feasible)) <= 1
    both = feasible & np.asarray(eight.feasible)
    assert both.sum() >= 6  # the checks above are not vacuous
    np.testing.assert_allclose(peak[both], np.asarray(eight.peak_acceleration)[both], rtol=5e-3)


def test_many_tiles_join_into_the_rows_of_one_concatenation():
    """A batch of many tiles joins its plans in groups (`_segment._join_rows`): 150 parts (more
    than two groups of 64, the last one short) give the rows of one NumPy concatenation, in
    order, for every field of the pytree."""
    from jaxqpso._segment import _JOIN_GROUP, _join_rows

    rng = np.random.default_rng(0)
    parts = [(jnp.asarray(rng.normal(size=(2, 3)), jnp.float32),
              {"f": jnp.asarray(rng.integers(0, 9, size=(2,)), jnp.int32)})
             for _ in range(150)]  # fmt: skip
    assert len(parts) > 2 * _JOIN_GROUP
    joined = _join_rows(parts)
    np.testing.assert_array_equal(
        np.asarray(joined[0]), np.concatenate([np.asarray(p[0]) for p in parts])
    )
    np.testing.assert_array_equal(
        np.asarray(joined[1]["f"]), np.concatenate([np.asarray(p[1]["f"]) for p in parts])
    )
    assert _join_rows(parts[:1]) is parts[0]


def test_quick_compile_tile_picks_the_emitters_per_tile():
    """The CPU compiler options of each tile programme (no compilation here; the plans of the
    CPU programmes and the plain one are compared under jit, vmap and scan in
    tests/test_core.py, whose traced programmes compile without the CPU options)."""
    from jaxqpso import _segment, set_quick_compile_tile

    assert _segment._LEGACY_CPU_OPTIONS == {"xla_cpu_use_fusion_emitters": False,
                                            "xla_backend_optimization_level": 1}  # fmt: skip
    ynn = _segment._ynn_off()
    assert ynn in ({}, {"xla_cpu_experimental_ynn_fusion_type": ""})
    quick = {**ynn, **_segment._LEGACY_CPU_OPTIONS}  # the legacy emitters at LLVM -O1
    assert [_segment._cpu_options("swarm+exact", t) for t in (1, 8, 64, 512)] == [
        quick, quick, ynn, ynn]  # fmt: skip
    assert _segment._cpu_options("exact", 8) == quick
    assert _segment._cpu_options("swarm", 8) == quick
    assert _segment._cpu_options("swarm", 512) == quick  # the swarm alone: legacy and -O1
    previous = set_quick_compile_tile(0)
    try:
        assert previous == 8
        assert _segment._cpu_options("swarm+exact", 1) == ynn
        assert _segment._cpu_options("exact", 8) == ynn
        assert _segment._cpu_options("swarm", 8) == quick  # the swarm alone: legacy everywhere
        assert set_quick_compile_tile(64) == 0
        assert _segment._cpu_options("exact", 64) == quick
    finally:
        set_quick_compile_tile(previous)
    for bad in (-1, 2.5, True, "8"):
        with pytest.raises(ValueError, match="max_tile"):
            set_quick_compile_tile(bad)
    assert set_quick_compile_tile(previous) == previous
