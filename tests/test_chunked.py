"""Chunked planning equals one call bit for bit, and plans do not depend on the batch they are in.

The plans are the default planner's in tiles of 8: the programme the suite's other small float32
plans use (tests/test_segment.py), compiled once; the property under test (a segment's plan
depends only on its problem, the key and its index) does not depend on the settings.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso import SegmentProblem, plan_segments, plan_segments_chunked, reference

KW = dict(tile=8)


def _problems(count):
    ps = reference.random_problems(3, count)
    return SegmentProblem(*(jnp.asarray(ps[f], jnp.float32) for f in reference.FIELDS))


def _assert_same(a, b, rows=slice(None)):
    for name, x, y in zip(a._fields, a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x)[rows], np.asarray(y), err_msg=name)


def test_chunked_equals_one_call_bitwise():
    prob = _problems(21)
    one = plan_segments(prob, key=jax.random.key(5), **KW)
    # 21 rows in chunks of 8 (the last one partial, so padded): three calls.
    chunked = plan_segments_chunked(prob, key=jax.random.key(5), chunk_size=8, **KW)
    assert chunked.coeffs.shape == (21, 11)
    _assert_same(one, chunked)
    # Not vacuous: a changed problem changes its own plan, and only its own.
    moved = prob._replace(p1=prob.p1.at[3].multiply(1.5))
    other = plan_segments(moved, key=jax.random.key(5), **KW)
    differs = np.any(np.asarray(other.coeffs) != np.asarray(one.coeffs), axis=-1)
    assert differs.tolist() == [i == 3 for i in range(21)]


def test_plan_of_a_segment_is_independent_of_batch_and_offset():
    prob = _problems(21)
    one = plan_segments(prob, key=jax.random.key(5), **KW)
    # Batches of 1 and 7 at offsets that do not align with the tiles of the one call.
    for lo, hi in [(0, 1), (13, 14), (3, 10)]:
        sub = SegmentProblem(*(f[lo:hi] for f in prob))
        part = plan_segments(sub, key=jax.random.key(5), index_offset=lo, **KW)
        _assert_same(one, part, slice(lo, hi))


def test_chunked_keeps_batch_shape_and_rejects_bad_chunk_size():
    prob = SegmentProblem(*(f.reshape(3, 4) for f in _problems(12)))
    plan = plan_segments_chunked(prob, key=jax.random.key(1), chunk_size=3, **KW)
    assert plan.coeffs.shape == (3, 4, 11) and plan.feasible.shape == (3, 4)
    _assert_same(plan_segments(prob, key=jax.random.key(1), **KW), plan)
    with pytest.raises(ValueError, match="chunk_size"):
        plan_segments_chunked(prob, key=jax.random.key(1), chunk_size=0, **KW)
