"""minimum_duration: the shortest certified duration, checked against references that share none
of the planner's approximations (ruckig's time-optimal duration, a dense-grid LP of the same
degree, the independent float64 evaluator).

Every call uses the exact solver at tile 8, the programme tests/test_core.py compiles.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso import (
    SegmentProblem,
    cubic_spline,
    duration_bounds,
    minimum_duration,
    plan_path,
    plan_segments,
    reference,
    retime_path,
)

KEY = jax.random.key(0)

# A start state with a feasible window (found on a scan of random problems): the degree-10
# model is feasible from ~1.01 T* to ~1.4 T*, not from ~1.45 T* to ~2 T*, and again after
# (the dense LP below confirms the gap).
WINDOW = dict(
    p0=0.1174,
    v0=0.0,
    a0=0.0906,
    p1=0.1377,
    v1=0.0,
    a1=-0.0512,
    vmax=0.0875,
    amax=0.1343,
    jmax=0.1762,
)


def _problem(rows, dtype, duration=1.0):
    return SegmentProblem(
        *(
            jnp.asarray(
                rows[f] if f != "duration" else np.full(np.shape(rows["p0"]), duration), dtype
            )
            for f in reference.FIELDS
        )
    )


def _row(rows, i, duration):
    return {**{f: float(np.ravel(rows[f])[i]) for f in reference.FIELDS}, "duration": duration}


def test_shortest_duration_against_ruckig_and_the_dense_lp(x64):
    """24 random problems, float64, degree 10: every plan is certified and passes the dense
    check; no duration is below ruckig's time-optimal T* (that would be a false claim); and the
    dense LP of the same degree (1,001 points, a relaxation, so "infeasible" is a proof) finds
    no feasible duration at 1 / 1.01 of the returned one nor at three durations further down
    to the lower bound, for at least 23 of the 24 problems."""
    ps = reference.random_problems(21, 24)
    res = minimum_duration(_problem(ps, jnp.float64), key=KEY, tile=8)
    t = res.duration
    assert np.all(np.isfinite(t)) and np.all(res.plan.feasible)
    for i in range(24):
        check = reference.dense_check(_row(ps, i, t[i]), res.plan.coeffs[i], 2001)
        assert check.max_violation <= 1e-9 and check.boundary_error <= 1e-9, (i, check)
    assert np.all(t >= ps.t_opt * (1 - 1e-9)), np.min(t / ps.t_opt)
    lower, _ = duration_bounds(_problem(ps, jnp.float64))
    shorter = 0
    for i in range(24):
        trials = np.geomspace(max(lower[i], 1e-12), t[i] / 1.01, 4)
        lp = [reference.sampled_lp(_row(ps, i, d), 10, 1001).status for d in trials]
        shorter += any(s == "optimal" for s in lp)
    assert shorter <= 1, shorter
    ratio = t / ps.t_opt
    assert np.median(ratio) <= 1.05 and np.percentile(ratio, 95) <= 1.10, ratio


def test_float32_durations_are_certified_and_not_below_time_optimal():
    ps = reference.random_problems(22, 8)
    res = minimum_duration(_problem(ps, jnp.float32), key=KEY)
    assert res.duration.dtype == np.float32 and np.all(res.plan.feasible)
    assert np.all(res.duration >= ps.t_opt * (1 - 1e-5))
    for i in range(8):
        check = reference.dense_check(_row(ps, i, float(res.duration[i])), res.plan.coeffs[i], 2001)
        assert check.max_violation <= 1e-5, (i, check)


def test_window_lower_edge_and_synchronisation_past_a_closed_window(x64):
    """The window problem's shortest duration is its first window's lower edge. Synchronised
    with a rest-to-rest move whose own shortest duration falls in the gap, the common duration
    cannot be that one (the window problem is infeasible there, by the planner and by the
    dense LP): it is the start of the second window, above both members' own durations."""
    tstar = reference.time_optimal_duration(WINDOW)
    alone = minimum_duration(_problem(WINDOW, jnp.float64), key=KEY, tile=8)
    assert tstar <= alone.duration < 1.1 * tstar and alone.plan.feasible
    slower = dict(p0=0.0, v0=0.0, a0=0.0, p1=0.75, v1=0.0, a1=0.0, vmax=1.0, amax=1.0, jmax=10.0)
    pair = {f: np.array([WINDOW[f], slower[f]]) for f in WINDOW}
    own = minimum_duration(_problem(pair, jnp.float64), key=KEY, tile=8)
    t_b = float(own.duration[1])
    assert 1.5 * tstar < t_b < 1.9 * tstar, t_b / tstar  # inside the gap
    at_b = plan_segments(_problem(WINDOW, jnp.float64, t_b), key=KEY, solver="exact", tile=8)
    assert not at_b.feasible
    assert reference.sampled_lp({**WINDOW, "duration": t_b}, 10, 1001).status != "optimal"
    sync = minimum_duration(_problem(pair, jnp.float64), key=KEY, axis=0, tile=8)
    assert sync.duration[0] == sync.duration[1]
    assert sync.duration[0] > 1.01 * t_b and np.all(sync.plan.feasible)
    # Each member's plan at the common duration is its own minimum-peak plan.
    again = plan_segments(
        _problem(pair, jnp.float64, sync.duration[0]), key=KEY, solver="exact", tile=8
    )
    np.testing.assert_array_equal(again.coeffs, sync.plan.coeffs)


def test_synchronised_joints_share_the_largest_own_duration(x64):
    """4 motions x 6 joints with zero boundary accelerations, axis=1: equal along the axis,
    never below any joint's own shortest duration, and equal to the largest of them (the median
    case) for at least 3 of the 4 motions; every plan certified. (With non-zero boundary
    accelerations a joint may not stretch to a much longer duration at all: README.)"""
    ps = reference.random_problems(23, 24, zero_fraction=0.6)
    ps["a0"][:] = 0.0
    ps["a1"][:] = 0.0
    rows = {f: ps[f].reshape(4, 6) for f in reference.FIELDS}
    own = minimum_duration(_problem(rows, jnp.float64), key=KEY, tile=8)
    sync = minimum_duration(_problem(rows, jnp.float64), key=KEY, axis=1, tile=8)
    assert sync.duration.shape == (4, 6) and np.all(sync.plan.feasible)
    assert np.all(sync.duration == sync.duration[:, :1])
    largest = own.duration.max(axis=1)
    assert np.all(sync.duration[:, 0] >= largest)
    assert np.sum(sync.duration[:, 0] == largest) >= 3


def test_infeasible_start_state_and_short_bound_give_inf():
    """A start at the velocity limit accelerating outwards is infeasible at every duration:
    inf, its plan not feasible; the row beside it is unaffected. A max_duration below the
    shortest duration also gives inf."""
    rows = dict(
        p0=[0.0, 0.0],
        v0=[1.0, 0.0],
        a0=[0.5, 0.0],
        p1=[1.0, 1.0],
        v1=[0.0, 0.0],
        a1=[0.0, 0.0],
        vmax=[1.0, 1.0],
        amax=[1.0, 1.0],
        jmax=[10.0, 10.0],
    )
    res = minimum_duration(_problem(rows, jnp.float32), key=KEY, tile=8)
    assert np.isinf(res.duration[0]) and not res.plan.feasible[0]
    assert np.isfinite(res.duration[1]) and res.plan.feasible[1]
    alone = minimum_duration(
        _problem({k: v[1] for k, v in rows.items()}, jnp.float32), key=KEY, tile=8
    )
    assert alone.duration == res.duration[1]
    short = minimum_duration(
        _problem(rows, jnp.float32), key=KEY, tile=8, max_duration=0.5 * res.duration[1]
    )
    assert np.all(np.isinf(short.duration)) and not np.any(short.plan.feasible)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(rtol=0.0), "rtol"),
        (dict(grid_ratio=1.0), "grid_ratio"),
        (dict(axis=2), "axis"),
        (dict(max_duration=[1.0, -1.0]), r"max_duration\[1\]"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, message):
    rows = dict(
        p0=[0.0, 0.0], v0=0.0, a0=0.0, p1=1.0, v1=0.0, a1=0.0, vmax=1.0, amax=1.0, jmax=10.0
    )
    with pytest.raises(ValueError, match=message):
        minimum_duration(_problem(rows, jnp.float32), key=KEY, **kwargs)


def test_bad_problem_names_field_and_row_and_duration_is_not_needed():
    p = SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 1.0, jnp.asarray([1.0, -2.0]), 10.0)
    with pytest.raises(ValueError, match=r"amax\[1\]"):
        minimum_duration(p, key=KEY)


# --------------------------------------------------------------------------- retimed paths


def _uniform_scale_total(q, limits, key):
    """Shortest total time of the path with equal durations that plan_path certifies
    (bisection on the common duration, 10 steps), the baseline a retiming must beat."""
    lo, hi = 0.05, 20.0
    for _ in range(10):
        mid = np.sqrt(lo * hi)
        times = jnp.asarray(np.arange(q.shape[0]) * mid, jnp.float32)
        try:
            plan = plan_path(times, jnp.asarray(q, jnp.float32), vmax=limits[0], amax=limits[1],
                             jmax=limits[2], key=key, bc="clamped", end_velocities=(0.0, 0.0),
                             solver="exact", tile=8)
            ok = bool(np.all(plan.feasible))
        except ValueError:  # a spline via state beyond a limit: too fast
            ok = False
        lo, hi = (lo, mid) if ok else (mid, hi)
    return hi * (q.shape[0] - 1)


def test_retimed_path_is_certified_consistent_and_faster_than_uniform_timing():
    """A 2-joint path of 7 samples from rest to rest: increasing times from t0, every segment
    certified (and within 1e-5 of the limits by the independent dense check), via states equal
    to the clamped spline at the returned times, rest at both ends, and a total time no longer
    than the best equal-duration timing of the same samples and no shorter than the distance
    bound sum_k max_j |dp| / vmax."""
    s = np.linspace(0.0, 1.0, 7)
    q = np.stack([np.sin(3 * s), s**2 - 0.5 * s], axis=1)
    limits = (1.0, 2.0, 10.0)
    res = retime_path(q, vmax=limits[0], amax=limits[1], jmax=limits[2], key=KEY, t0=1.0, tile=8)
    t = res.times
    assert t[0] == 1.0 and np.all(np.diff(t) > 0)
    plan = res.plan
    assert np.all(plan.feasible) and res.candidates >= 1
    probs = jax.tree_util.tree_map(np.asarray, plan.problems)
    for k in range(6):
        for j in range(2):
            row = {f: float(getattr(probs, f)[k, j]) for f in reference.FIELDS}
            check = reference.dense_check(row, np.asarray(plan.coeffs[k, j]), 2001)
            assert check.max_violation <= 1e-5 and check.boundary_error <= 1e-4, (k, j, check)
    spline = cubic_spline(jnp.asarray(t), jnp.asarray(q), bc="clamped", end_velocities=(0.0, 0.0))
    np.testing.assert_allclose(probs.v0[1:], np.asarray(spline.velocities)[1:-1], atol=1e-5)
    np.testing.assert_allclose(probs.a0[1:], np.asarray(spline.accelerations)[1:-1], atol=1e-4)
    assert np.all(probs.v0[0] == 0) and np.all(probs.a0[0] == 0)
    assert np.all(probs.v1[-1] == 0) and np.all(probs.a1[-1] == 0)
    total = t[-1] - t[0]
    assert total >= np.sum(np.max(np.abs(np.diff(q, axis=0)) / limits[0], axis=1))
    assert total <= _uniform_scale_total(q, limits, KEY), total


def test_retime_path_rejects_bad_input_by_name():
    q = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"amax\[1\]"):
        retime_path(q, vmax=1.0, amax=[1.0, 0.0], jmax=1.0, key=KEY)
    with pytest.raises(ValueError, match=r"positions\[2, 0\]"):
        retime_path(np.where(np.arange(4)[:, None] == 2, np.nan, q), vmax=1.0, amax=1.0,
                    jmax=1.0, key=KEY)
    with pytest.raises(ValueError, match=r"start_state velocity\[0\]"):
        retime_path(q, vmax=1.0, amax=1.0, jmax=1.0, key=KEY, start_state=(2.0, 0.0))
