"""Input validation: every rejected input names its field and first offending index."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso._problem import FIELDS, SegmentProblem
from jaxqpso._validate import (
    BOUNDARY_RTOL,
    InvalidInputError,
    check_key,
    check_path,
    check_segment_problem,
)

# Table 1 of the paper (see PAPER-NOTES.md for the split of the row), duration 6.
TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0,
    duration=6.0, vmax=800.0, amax=400.0, jmax=200.0,
)  # fmt: skip


def batch(n=5, **overrides):
    """A batch of n copies of the Table 1 problem with some fields replaced."""
    fields = {k: np.full(n, v) for k, v in TABLE1.items()}
    fields.update({k: np.asarray(v) for k, v in overrides.items()})
    return SegmentProblem(**fields)


def with_value(field, index, value, n=5):
    x = np.full(n, TABLE1[field])
    x[index] = value
    return batch(n, **{field: x})


def test_valid_problem_is_broadcast_to_one_shape_and_dtype():
    problem = SegmentProblem(**{**TABLE1, "v0": np.array([300.0, -200.0, 0.0]), "p1": -800})
    out = check_segment_problem(problem)
    assert isinstance(out, SegmentProblem)
    for name, x in zip(FIELDS, out, strict=True):
        assert x.shape == (3,), name
        assert x.dtype == np.float32, name
    np.testing.assert_array_equal(out.v0, [300.0, -200.0, 0.0])
    np.testing.assert_array_equal(out.p1, [-800.0] * 3)


def test_float64_kept_with_x64_and_float32_inputs_kept(x64):
    out = check_segment_problem(batch())
    assert out.v0.dtype == np.float64
    f32 = SegmentProblem(*(np.asarray(x, np.float32) for x in batch()))
    assert check_segment_problem(f32).v0.dtype == np.float32
    assert check_segment_problem(batch(), dtype=np.float32).v0.dtype == np.float32


def test_python_scalars_are_weak_and_follow_the_arrays(x64):
    # As in jnp.result_type: Python floats do not promote a float32 array to float64 ...
    mixed = SegmentProblem(**{**TABLE1, "v0": np.array([1.0, 2.0], np.float32)})
    assert check_segment_problem(mixed).p0.dtype == np.float32
    # ... and alone they give the default float (float64 here, with x64 enabled).
    assert check_segment_problem(SegmentProblem(**TABLE1)).p0.dtype == np.float64


def test_integer_and_jax_array_inputs_are_accepted():
    problem = SegmentProblem(*(np.asarray(int(v)) for v in TABLE1.values()))
    out = check_segment_problem(problem)
    assert out.a0.dtype == np.float32 and float(out.a0) == -350.0
    jax_problem = SegmentProblem(*(jnp.asarray(v) for v in TABLE1.values()))
    assert float(check_segment_problem(jax_problem).v0) == 300.0


@pytest.mark.parametrize(
    "value, why",
    [
        (np.array([1 + 2j]), "complex"),
        (np.array([True]), "boolean"),
        (np.array(["1.0"]), "<U3"),
        (None, "None"),
        (np.array([1.0, None], dtype=object), "object"),
    ],
)
def test_wrong_dtypes_are_rejected(value, why):
    with pytest.raises(InvalidInputError, match=r"SegmentProblem\.vmax: dtype .*" + why) as err:
        check_segment_problem(SegmentProblem(**{**TABLE1, "vmax": value}))
    assert err.value.field == "vmax" and err.value.index is None


def test_ragged_input_is_rejected():
    with pytest.raises(InvalidInputError, match=r"SegmentProblem\.p0: cannot be read"):
        check_segment_problem(SegmentProblem(**{**TABLE1, "p0": [[1.0], [1.0, 2.0]]}))


def test_shapes_that_do_not_broadcast_name_both_fields():
    problem = batch(3, amax=np.full(4, 400.0))
    with pytest.raises(InvalidInputError, match=r"\(3,\) \(p0\) and \(4,\) \(amax\)") as err:
        check_segment_problem(problem)
    assert err.value.field == "p0, amax"


def test_empty_batch_is_rejected():
    with pytest.raises(InvalidInputError, match=r"SegmentProblem\.p0: the batch is empty"):
        check_segment_problem(batch(0))


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values_name_field_and_index(field, value):
    with pytest.raises(InvalidInputError) as err:
        check_segment_problem(with_value(field, 3, value))
    assert err.value.field == field
    assert err.value.index == (3,)
    assert str(err.value).startswith(f"SegmentProblem.{field}[3]: value is {value}")


def test_first_offending_index_is_reported_in_a_2d_batch():
    v1 = np.full((2, 3), -50.0)
    v1[1, 0] = np.nan
    v1[1, 2] = np.nan
    with pytest.raises(InvalidInputError, match=r"SegmentProblem\.v1\[1, 0\]") as err:
        check_segment_problem(SegmentProblem(**{**TABLE1, "v1": v1}))
    assert err.value.index == (1, 0)


def test_float64_overflowing_float32_is_rejected():
    with pytest.raises(InvalidInputError, match=r"p1\[2\]: value 1e\+300 overflows float32"):
        check_segment_problem(with_value("p1", 2, 1e300))


@pytest.mark.parametrize("field", ["duration", "vmax", "amax", "jmax"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_duration_and_limits(field, value):
    with pytest.raises(InvalidInputError) as err:
        check_segment_problem(with_value(field, 1, value))
    assert err.value.field == field and err.value.index == (1,)
    assert f"{field} = {value:g} must be > 0" in str(err.value)


@pytest.mark.parametrize(
    "field, limit, value",
    [("v0", "vmax", 900.0), ("v1", "vmax", -801.0), ("a0", "amax", -450.0), ("a1", "amax", 401.0)],
)
def test_boundary_states_outside_the_limits(field, limit, value):
    with pytest.raises(InvalidInputError) as err:
        check_segment_problem(with_value(field, 4, value))
    lim = TABLE1[limit]
    assert str(err.value) == (
        f"SegmentProblem.{field}[4]: |{field}| = {abs(value):g} exceeds {limit} = {lim:g}"
    )


def test_boundary_states_on_the_limits_are_valid():
    problem = batch(
        4,
        v0=np.array([800.0, -800.0, 0.0, 0.0]),
        v1=np.array([0.0, 0.0, 800.0, -800.0]),
        a0=np.array([400.0, -400.0, 0.0, 0.0]),
        a1=np.array([0.0, 0.0, 400.0, -400.0]),
    )
    check_segment_problem(problem)
    # Within the documented relative tolerance: accepted; twice beyond it: rejected.
    check_segment_problem(with_value("v0", 0, 800.0 * (1 + 0.5 * BOUNDARY_RTOL)))
    with pytest.raises(InvalidInputError, match=r"v0\[0\]"):
        check_segment_problem(with_value("v0", 0, 800.0 * (1 + 2 * BOUNDARY_RTOL)))


def test_extreme_but_valid_scales_are_accepted():
    for scale in (1e-6, 1e6):
        problem = SegmentProblem(*(np.asarray(v * scale) for v in TABLE1.values()))
        out = check_segment_problem(problem)
        np.testing.assert_allclose(out.vmax, 800.0 * scale, rtol=1e-6)


def test_device_screen_agrees_with_the_numpy_checks():
    """When every field is a JAX array, check_segment_problem screens the values on the device
    first; where the screen clears them the result stays there (JAX arrays) with the values,
    dtype and shape the NumPy checks give for the same fields on the host. Where a value
    fails, or passes only by the tolerance, the NumPy checks decide: the same errors for JAX
    and NumPy fields (through plan_segments), and NumPy arrays for the tolerance case."""
    from jaxqpso import plan_segments

    fields = {k: jnp.full(5, v, jnp.float32) for k, v in TABLE1.items()}
    fields["p0"] = jnp.float32(100.0)  # a scalar, broadcast to the batch
    fields["jmax"] = jnp.full(5, 200, jnp.int32)  # integers are converted
    problem = SegmentProblem(**fields)
    screened = check_segment_problem(problem)
    on_host = check_segment_problem(SegmentProblem(*(np.asarray(x) for x in problem)))
    for name, a, b in zip(FIELDS, screened, on_host, strict=True):
        assert isinstance(a, jax.Array) and isinstance(b, np.ndarray), name
        assert (a.dtype, a.shape) == (b.dtype, b.shape), name
        np.testing.assert_array_equal(np.asarray(a), b, name)
    # Not all JAX arrays: the NumPy checks.
    assert isinstance(check_segment_problem(problem._replace(p0=100.0)).v0, np.ndarray)
    cases = [("v0", np.nan), ("p1", np.inf), ("duration", -6.0), ("amax", 0.0),
             ("a1", 401.0), ("v1", -801.0)]  # fmt: skip
    for field, value in cases:
        bad = with_value(field, 3, value)
        on_device = SegmentProblem(*(jnp.asarray(x, jnp.float32) for x in bad))
        with pytest.raises(InvalidInputError) as from_numpy:
            plan_segments(SegmentProblem(*(np.float32(x) for x in bad)), key=jax.random.key(0))
        with pytest.raises(InvalidInputError) as from_jax:
            plan_segments(on_device, key=jax.random.key(0))
        assert str(from_jax.value) == str(from_numpy.value), field
    # Above the limit by less than the tolerance: valid, but only the NumPy checks accept it.
    near = with_value("v0", 0, 800.0 * (1 + 0.5 * BOUNDARY_RTOL))
    near = SegmentProblem(*(jnp.asarray(x, jnp.float32) for x in near))
    assert isinstance(check_segment_problem(near).v0, np.ndarray)


def test_inside_jit_values_are_not_checked_and_problem_is_unchanged():
    problem = batch(3)

    @jax.jit
    def f(v0):
        checked = check_segment_problem(problem._replace(v0=v0))
        return checked.v0

    v0 = jnp.array([np.nan, 900.0, 1e30], jnp.float32)
    out = f(v0)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(v0))


def test_inside_jit_static_checks_still_raise():
    problem = batch(3)
    with pytest.raises(InvalidInputError, match=r"SegmentProblem\.v0: dtype boolean"):
        jax.jit(lambda v0: check_segment_problem(problem._replace(v0=v0)).p0)(
            jnp.array([True, False, True])
        )
    with pytest.raises(InvalidInputError, match=r"do not broadcast"):
        jax.jit(lambda v0: check_segment_problem(problem._replace(v0=v0)).p0)(jnp.zeros(4))


def test_not_a_segment_problem_is_a_type_error():
    with pytest.raises(TypeError, match="expected a SegmentProblem"):
        check_segment_problem(tuple(TABLE1.values()))


# -- paths --------------------------------------------------------------------------------------


def test_check_path_accepts_and_broadcasts_limits():
    t = [0.0, 0.5, 1.5]
    q = np.array([[0.0, 1.0], [1.0, 2.0], [3.0, 2.0]])
    out = check_path(t, q, np.zeros((3, 2)), vmax=[10.0, 20.0], amax=5.0, jmax=np.float32(3))
    assert out.positions.shape == (3, 2) and out.accelerations is None
    np.testing.assert_array_equal(out.vmax, [10.0, 20.0])
    np.testing.assert_array_equal(out.amax, [5.0, 5.0])
    assert out.times.dtype == np.float32


@pytest.mark.parametrize(
    "times, index",
    [([0.0, 1.0, 1.0, 2.0], 2), ([0.0, 1.0, 0.5, 2.0], 2), ([1.0, 0.0, 2.0, 3.0], 1)],
)
def test_non_increasing_times_name_the_first_index(times, index):
    with pytest.raises(InvalidInputError, match=rf"^times\[{index}\]: .*strictly increasing"):
        check_path(times, np.zeros((4, 1)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(times=[0.0], positions=np.zeros((1, 1))), r"times: must have shape \(K\+1,\)"),
        (dict(times=[0.0, 1.0], positions=np.zeros(2)), r"positions: must have shape"),
        (dict(times=[0.0, 1.0], positions=np.zeros((3, 1))), r"positions: has 3 rows"),
        (
            dict(times=[0.0, 1.0], positions=np.zeros((2, 2)), velocities=np.zeros((2, 1))),
            r"velocities: must have the shape of positions",
        ),
        (dict(times=[0.0, 1.0], positions=np.zeros((2, 2)), vmax=[1.0, 2.0, 3.0]), r"vmax: must"),
        (dict(times=[0.0, 1.0], positions=np.zeros((2, 2)), jmax=[1.0, -2.0]), r"jmax\[1\]: jmax"),
        (dict(times=[0.0, np.nan], positions=np.zeros((2, 1))), r"times\[1\]: value is nan"),
        (
            dict(times=[0.0, 1.0], positions=[[0.0, 0.0], [0.0, np.inf]]),
            r"positions\[1, 1\]: value is inf",
        ),
        (
            dict(
                times=[0.0, 1.0], positions=np.zeros((2, 2)),
                accelerations=[[0.0, 0.0], [0.0, -6.0]], amax=[10.0, 5.0],
            ),
            r"accelerations\[1, 1\]: \|a\| = 6 exceeds amax = 5 of joint 1",
        ),
    ],
)  # fmt: skip
def test_check_path_errors(kwargs, match):
    with pytest.raises(InvalidInputError, match=match):
        check_path(**kwargs)


def test_check_path_inside_jit_skips_value_checks():
    out = jax.jit(lambda t: check_path(t, jnp.zeros((3, 1))).times)(jnp.array([0.0, 0.0, -1.0]))
    np.testing.assert_array_equal(np.asarray(out), [0.0, 0.0, -1.0])


# -- keys ---------------------------------------------------------------------------------------


def test_check_key_accepts_typed_and_raw_keys():
    key = jax.random.key(3)
    assert check_key(key) is key
    wrapped = check_key(jax.random.PRNGKey(3))
    assert jax.dtypes.issubdtype(wrapped.dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(jax.random.key_data(wrapped), jax.random.key_data(key))
    batch_keys = check_key(jax.random.split(jax.random.PRNGKey(0), 4))
    assert batch_keys.shape == (4,)


@pytest.mark.parametrize(
    "key, match",
    [
        (0, r"got int \(use jax.random.key\(0\)"),
        (np.zeros(2, np.float32), "dtype float32"),
        (np.zeros(3, np.uint32), r"shape \(\*batch, 2\)"),
        ("seed", "got str"),
    ],
)
def test_check_key_rejects_other_values(key, match):
    with pytest.raises(InvalidInputError, match=match):
        check_key(key)
