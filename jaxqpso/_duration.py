"""Time-optimal and synchronised planning: the shortest duration the planner certifies.

The paper plans each segment in a given time T_k (Eq. 36-44). A user who plans a motion first
asks how fast it can be; `minimum_duration` answers with the shortest T at which the exact
solver (`solver="exact"` of `plan_segments`) returns a plan whose limits the continuous-time
certificate proves, and that plan.

The search is a host-side driver around `plan_segments`, so each step is one batched call of
the compiled tile programme (no new compilation for new data, batch sizes or step counts):

1. Walk. From a lower bound T_lo that no profile can beat (`duration_bounds`), the duration is
   multiplied by `grid_ratio` until the plan is certified feasible, up to `max_duration`. Only
   the rows still walking are planned at each step.
2. Bisect. Between the last infeasible and the first feasible duration of the walk, in log
   space, until the two are within a factor 1 + rtol; the feasible end and its plan are kept.

Feasibility in T is not monotone in general: a start state moving fast may be feasible only in
a window of durations, and a polynomial of fixed degree can lose feasibility at long durations.
The walk returns the lower edge of the first feasible window it meets on its geometric grid; a
window narrower than one grid step (a factor `grid_ratio`) can be stepped over. What is
promised for a finite result: the plan at `duration` is certified feasible, the duration
`duration / (1 + rtol)` or one above it was found infeasible (or `duration` is the lower bound
itself), and every grid point of the walk below it was found infeasible.

Synchronisation (`axis=k`): the segments along batch axis k (the joints of one motion) get one
duration. Each is first searched alone; the common duration starts at the largest of them and,
where some segment is not feasible there (a window that has closed), the same walk and
bisection run on the whole group, feasible when every member is. So the common duration is
never below any member's own shortest duration, and equals the largest where that one serves
all. Each member's plan at the common duration is its own minimum-peak plan.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxqpso._exact import MARGIN
from jaxqpso._problem import FIELDS, SegmentProblem
from jaxqpso._segment import (
    DEFAULT_DEGREE,
    DEFAULT_EXACT,
    SegmentPlan,
    default_tile,
    plan_segments,
)

# The walk does not start below this fraction of `max_duration` where the lower bound is 0
# (a move with no change of position, velocity or acceleration can take any short time).
FLOOR_FRACTION = 2.0**-10


class DurationResult(NamedTuple):
    """Shortest certified durations and the plans at them.

    Attributes:
      duration: (*batch,) the shortest duration found (module docstring); `inf` where no
        duration up to `max_duration` was certified. Equal along `axis` when synchronised.
      plan: `SegmentPlan` with batch shape (*batch,) at `duration`; where `duration` is `inf`,
        the plan at `max_duration`, with `feasible=False`.
      steps: number of planner calls the search made (walk and bisection; for reports).
    """

    duration: np.ndarray
    plan: SegmentPlan
    steps: int


def duration_bounds(problems: SegmentProblem) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) durations per segment, as float64 NumPy arrays of the batch shape.

    `lower` is a bound no profile can beat: |p1 - p0| <= vmax T, |v1 - v0| <= amax T and
    |a1 - a0| <= jmax T must all hold. `upper` is the default `max_duration` of
    `minimum_duration`: four times a time in which a jerk-limited bang-bang profile can always
    do the move (brake each boundary state to rest, with the distance that costs, and a
    rest-to-rest move of D at most D / vmax + vmax / amax + amax / jmax), and at least twice
    `lower`. It is a heuristic for where to stop searching, not a proof that the polynomial model
    is feasible there.
    """
    p = {
        f: np.asarray(x, np.float64)
        for f, x in zip(FIELDS, SegmentProblem(*problems).broadcast(), strict=True)
    }
    vmax, amax, jmax = p["vmax"], p["amax"], p["jmax"]
    dp = np.abs(p["p1"] - p["p0"])
    lower = np.maximum.reduce(
        [dp / vmax, np.abs(p["v1"] - p["v0"]) / amax, np.abs(p["a1"] - p["a0"]) / jmax]
    )

    def stop_time(v, a):
        v, a = np.abs(v), np.abs(a)
        return a / jmax + v / amax + 2.0 * np.sqrt(v / jmax)

    t0, t1 = stop_time(p["v0"], p["a0"]), stop_time(p["v1"], p["a1"])
    dist = dp + np.abs(p["v0"]) * t0 + np.abs(p["v1"]) * t1
    move = dist / vmax + vmax / amax + amax / jmax
    upper = np.maximum(4.0 * (t0 + t1 + move), 2.0 * lower)
    return lower, upper


def _plan_at(flat: SegmentProblem, rows: np.ndarray, durations: np.ndarray, dtype, kw):
    """Plans of the flat rows `rows` at `durations` (host arrays), feasibility and the plan.

    With `kw["sharding"]` (the input's batch sharding) the rows are padded to a whole number of
    shards and placed with it, so `plan_segments` plans each shard on its device."""
    kw = dict(kw)
    sharding = kw.pop("sharding", None)
    sub = SegmentProblem(*(np.asarray(f)[rows] for f in flat))._replace(
        duration=durations.astype(dtype)
    )
    count = len(rows)
    if sharding is not None:
        shards = len(sharding.device_set)
        size = -(-count // shards) * shards
        sub = SegmentProblem(*(
            jax.device_put(np.concatenate([f, np.repeat(f[-1:], size - count)]), sharding)
            for f in sub
        ))  # fmt: skip
    plan = plan_segments(sub, check=False, **kw)
    plan = jax.tree_util.tree_map(lambda x: np.asarray(x)[:count], jax.device_get(plan))
    return plan.feasible, plan


def _store(store: list | None, plan: SegmentPlan, rows: np.ndarray, take: np.ndarray, size: int):
    """Write the rows of `plan` selected by `take` into `store` (host arrays of `size` rows)."""
    if store is None:
        store = [np.zeros((size,) + x.shape[1:], x.dtype) for x in plan]
    for dst, src in zip(store, plan, strict=True):
        dst[rows[take]] = src[take]
    return store


def _search(flat, units, start, upper, dtype, kw, *, grid_ratio, rtol, store):
    """Walk and bisect per unit (a row of `units`: the flat rows that must all be feasible).

    Returns the durations (U,), the plan store (flat rows) and the number of planner calls.
    A unit feasible at its start keeps the start (a bound no duration beats, or the floor).
    """
    n_units, members = units.shape
    size = flat.duration.shape[0]
    good = np.full(n_units, np.inf)
    bad = np.full(n_units, np.nan)  # largest duration found infeasible below `good`
    # Durations as the planner sees them (rounded to the dtype), so the walk reaches `upper`.
    upper = upper.astype(dtype).astype(np.float64)
    t = np.minimum(start.astype(dtype).astype(np.float64), upper)
    active = np.arange(n_units)
    steps = 0

    def plan_units(idx, durations):
        rows = units[idx].reshape(-1)
        feas, plan = _plan_at(flat, rows, np.repeat(durations, members), dtype, kw)
        return rows, feas.reshape(-1, members).all(axis=1), plan

    while active.size:
        rows, ok, plan = plan_units(active, t[active])
        steps += 1
        took = np.repeat(ok, members)
        store = _store(store, plan, rows, took, size)
        good[active[ok]] = t[active[ok]]
        at_top = t[active] >= upper[active]
        give_up = ~ok & at_top
        # The plan at max_duration stays where nothing was certified.
        store = _store(store, plan, rows, np.repeat(give_up, members), size)
        going = ~ok & ~at_top
        bad[active[going]] = t[active[going]]
        nxt = active[going]
        t[nxt] = np.minimum(t[nxt] * grid_ratio, upper[nxt]).astype(dtype)
        active = nxt
    # Units feasible at their first point have no infeasible end and keep the start.
    found = np.isfinite(good) & np.isfinite(bad)
    lo, hi = np.log(np.where(found, bad, 1.0)), np.log(np.where(found, good, 1.0))
    width = np.log1p(rtol)
    idx = np.flatnonzero(found)
    while idx.size:
        mid = np.exp(0.5 * (lo[idx] + hi[idx])).astype(dtype).astype(np.float64)
        # In low precision the midpoint can round onto an end: the bracket is as narrow as the
        # dtype allows.
        fresh = (mid > np.exp(lo[idx])) & (mid < np.exp(hi[idx]))
        idx, mid = idx[fresh], mid[fresh]
        if not idx.size:
            break
        rows, ok, plan = plan_units(idx, mid)
        steps += 1
        store = _store(store, plan, rows, np.repeat(ok, members), size)
        good[idx[ok]] = mid[ok]
        hi[idx[ok]] = np.log(mid[ok])
        lo[idx[~ok]] = np.log(mid[~ok])
        idx = idx[hi[idx] - lo[idx] > width]
    return good, store, steps


def minimum_duration(
    problems: SegmentProblem,
    *,
    key: jax.Array,
    axis: int | None = None,
    max_duration: Any = None,
    rtol: float = 1e-3,
    grid_ratio: float = 1.25,
    degree: int = DEFAULT_DEGREE,
    objective: str = "peak_acceleration",
    tie_break: float = 1e-5,
    margin: float = MARGIN,
    exact=DEFAULT_EXACT,
    tile: int | None = None,
    check: bool = True,
) -> DurationResult:
    """The shortest duration at which each segment (or each group along `axis`) is certified.

    See the module docstring for the search and what it promises. `problems.duration` is
    ignored. The plans come from the exact solver (`plan_segments(..., solver="exact")`), which
    uses no randomness: `key` is accepted for the planner's signature and passed on.

    It is a host-side driver (each step is a compiled `plan_segments` call on the rows still
    searching): call it with concrete arrays, not inside `jax.jit`. Rows (or groups along
    `axis`) are independent, so a batch too large for memory can be searched chunk by chunk
    with the same `tile` (no chunked driver or test of that exists yet). A (B,) batch sharded
    over devices stays so: at each step the rows still searching are placed with the same
    sharding (padded to whole shards) and each device plans its shard; the results equal one
    device's bit for bit (tests/test_sharding.py).

    Args:
      problems: SegmentProblem with any batch shape (*batch,); `duration` is ignored.
      key: a PRNG key (unused by the exact solver).
      axis: None, or a batch axis whose segments share one duration (synchronised joints).
      max_duration: scalar or (*batch,) array: the longest duration searched; None picks the
        upper value of `duration_bounds`. Where nothing up to it is certified, the result is
        `inf`.
      rtol: relative width of the final bracket (the returned duration is within a factor
        1 + rtol of a duration found infeasible).
      grid_ratio: factor between the walk's durations (> 1). Smaller steps see narrower
        feasible windows and cost more calls.
      degree, objective, tie_break, margin, exact, tile: as in `plan_segments` (objective
        "peak_acceleration" or "peak_jerk": the peak minimised at the returned duration). The
        tile defaults to `default_tile` of the whole batch and is kept for every step, so a
        row's plan does not depend on which other rows are still searching.
      check: validate the inputs (`ValueError` naming field and index).

    Returns:
      `DurationResult` (duration, plan, steps), with NumPy arrays.

    >>> import jax
    >>> from jaxqpso import SegmentProblem, minimum_duration
    >>> table1 = SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 1.0, 800.0, 400.0, 200.0)
    >>> res = minimum_duration(table1, key=jax.random.key(0))
    >>> bool(res.plan.feasible), 5.238 <= float(res.duration) < 5.238 * 1.1
    (True, True)
    """
    if not (math.isfinite(rtol) and 0.0 < rtol < 1.0):
        raise ValueError(f"rtol must lie in (0, 1), got {rtol}")
    if not (math.isfinite(grid_ratio) and grid_ratio > 1.0):
        raise ValueError(f"grid_ratio must be > 1, got {grid_ratio}")
    problems = SegmentProblem(*problems)
    from jaxqpso._chunked import batch_sharding

    sharding = batch_sharding(problems)
    if check:
        from jaxqpso._validate import check_segment_problem

        # The duration is replaced, so a missing or invalid one is not the user's error.
        problems = check_segment_problem(problems._replace(duration=1.0))
    problems = problems.broadcast()
    dtype = np.dtype(problems.duration.dtype)
    batch = problems.batch_shape
    if axis is not None:
        if not isinstance(axis, int | np.integer) or not -len(batch) <= axis < len(batch):
            raise ValueError(f"axis must be None or a batch axis of {batch}, got {axis!r}")
        axis = int(axis) % len(batch)
    lower, upper = duration_bounds(problems)
    if max_duration is not None:
        md = np.broadcast_to(np.asarray(max_duration, np.float64), batch)
        if not np.all(md > 0.0) or np.isnan(md).any():
            bad = tuple(int(i) for i in np.argwhere(~(md > 0.0))[0])
            raise ValueError(f"max_duration{list(bad)}: must be > 0, got {md[bad]}")
        upper = md.copy()
    floor = upper * FLOOR_FRACTION
    start = np.minimum(np.maximum(lower, floor), upper)

    count = int(np.prod(batch, dtype=np.int64))
    flat = SegmentProblem(*(np.asarray(f).reshape(-1) for f in problems))
    kw = dict(
        key=key,
        degree=degree,
        objective=objective,
        solver="exact",
        tie_break=tie_break,
        margin=margin,
        exact=exact,
        tile=default_tile(count) if tile is None else tile,
        sharding=sharding,
    )
    units = np.arange(count).reshape(count, 1)
    good, store, steps = _search(
        flat,
        units,
        start.reshape(-1),
        upper.reshape(-1),
        dtype,
        kw,
        grid_ratio=grid_ratio,
        rtol=rtol,
        store=None,
    )
    duration = good.reshape(batch)
    if axis is not None:
        # Groups: the rows along `axis`, one group per position on the other axes.
        order = np.arange(count).reshape(batch)
        groups = np.moveaxis(order, axis, -1).reshape(-1, batch[axis])
        own = good[groups]
        common = own.max(axis=1)
        top = upper.reshape(-1)[groups].max(axis=1)
        finite = np.isfinite(common)
        common_start = np.where(finite, common, top)
        g_good, store, g_steps = _search(
            flat,
            groups,
            common_start,
            np.maximum(top, common_start),
            dtype,
            kw,
            grid_ratio=grid_ratio,
            rtol=rtol,
            store=store,
        )
        g_good = np.where(finite, g_good, np.inf)
        steps += g_steps
        flat_duration = np.empty(count)
        flat_duration[groups] = g_good[:, None]
        duration = flat_duration.reshape(batch)
    plan = jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), SegmentPlan(*store))
    return DurationResult(duration.astype(dtype), plan, steps)
