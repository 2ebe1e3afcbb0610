"""minimize: jit, vmap over 1000 problems, scan, dtypes, no retrace, determinism, bad input."""

import os
import subprocess
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxqpso


def shifted_sphere(x, o):
    # Written as explicit adds, not jnp.sum: XLA on CPU may order a reduction differently for
    # different batch shapes, and this test compares batched and per-problem runs bit for bit.
    d = x - o
    return d[0] * d[0] + d[1] * d[1] + d[2] * d[2]


def _solve(key, lower, upper, o, method="iqpso"):
    return jaxqpso.minimize(shifted_sphere, lower, upper, key=key, method=method,
                            num_particles=16, num_iters=40, args=o)


def _problems(n, dtype=jnp.float32):
    keys = jax.random.split(jax.random.key(0), n)
    o = jax.random.uniform(jax.random.key(1), (n, 3), dtype, -1.0, 1.0)
    lower = jnp.broadcast_to(jnp.array([-2.0, -3.0, -2.0], dtype), (n, 3)) + o
    upper = jnp.broadcast_to(jnp.array([2.0, 2.0, 3.0], dtype), (n, 3)) + 0.5 * o
    return keys, lower, upper, o


def test_vmap_over_1000_problems():
    keys, lower, upper, o = _problems(1000)
    batched = jax.jit(jax.vmap(_solve))(keys, lower, upper, o)
    assert batched.x.shape == (1000, 3) and batched.history.shape == (1000, 40)
    # Every problem solved (loose threshold: 40 iterations of 16 particles in 3-D).
    assert np.all(np.asarray(batched.fun) < 1e-3), np.max(batched.fun)
    one = jax.jit(_solve)(keys[537], lower[537], upper[537], o[537])
    np.testing.assert_allclose(one.x, batched.x[537], atol=1e-3)


BITWISE_SCRIPT = """
import jax, numpy as np, jaxqpso, sys
sys.path.insert(0, {tests!r})
from test_minimize import _problems, _solve
keys, lower, upper, o = _problems(1000)
for method in ("iqpso",):
    run = lambda k, lo, hi, o: _solve(k, lo, hi, o, method)
    batched = jax.jit(jax.vmap(run))(keys, lower, upper, o)
    single = jax.jit(run)
    for i in (0, 537, 999):
        one = single(keys[i], lower[i], upper[i], o[i])
        for name in jaxqpso.OptimizeResult._fields:
            np.testing.assert_array_equal(getattr(one, name), getattr(batched, name)[i])
print("bitwise ok")
"""


def test_vmapped_equals_per_problem_bit_for_bit_without_fma():
    # XLA on CPU contracts a*b+c to a fused multiply-add inside vectorised loop bodies but not
    # in their remainders, so on FMA hardware the last bits of an element depend on where it
    # falls in the batch. The swarm itself avoids batch-dependent reductions (particle_mean);
    # with FMA off (--xla_cpu_max_isa=AVX) a batched run equals the per-problem runs exactly.
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_max_isa=AVX", JAX_PLATFORMS="cpu")
    script = BITWISE_SCRIPT.format(tests=str(Path(__file__).parent))
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0 and "bitwise ok" in out.stdout, out.stderr[-3000:]


def test_minimize_equals_python_loop_of_jitted_steps():
    # minimize is a lax.scan over step; the same keys through a Python loop give the same bits.
    keys, lower, upper, o = _problems(1)
    lo, hi, o = lower[0], upper[0], o[0]
    res = jax.jit(lambda k: _solve(k, lo, hi, o))(keys[0])
    init, step = jaxqpso.iqpso(shifted_sphere, 16, 40)
    init_key, run_key = jax.random.split(keys[0])
    state = jax.jit(init)(init_key, lo, hi, o)
    step = jax.jit(step)
    for k in jax.random.split(run_key, 40):
        state = step(k, state, lo, hi, o)
    np.testing.assert_array_equal(state.gbest_position, res.x)
    np.testing.assert_array_equal(state.gbest_fitness, res.fun)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_dtype_is_preserved(dtype, request):
    if dtype == "float64":
        request.getfixturevalue("x64")
    dtype = jnp.dtype(dtype)
    keys, lower, upper, o = _problems(2, dtype)
    res = _solve(keys[0], lower[0], upper[0], o[0])
    for name in ("x", "fun", "violation", "history", "history_violation"):
        assert getattr(res, name).dtype == dtype, name
    assert res.feasible.dtype == jnp.bool_ and res.num_evaluations.dtype == jnp.int32
    for make in (jaxqpso.pso, jaxqpso.qpso, jaxqpso.iqpso):
        init, step = make(shifted_sphere, 8, 5)
        state = jax.jit(init)(keys[0], lower[0], upper[0], o[0])
        state = jax.jit(step)(keys[1], state, lower[0], upper[0], o[0])
        for name, value in state._asdict().items():
            want = jnp.int32 if name == "iteration" else dtype
            assert value.dtype == want and not value.weak_type, (make, name)


def test_no_recompilation_with_new_data():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def solve(key, lower, upper, o):
        return _solve(key, lower, upper, o)

    keys, lower, upper, o = _problems(2)
    a = solve(keys[0], lower[0], upper[0], o[0])
    b = solve(keys[1], lower[1], upper[1], o[1])
    assert not np.array_equal(a.x, b.x)


def test_deterministic_for_a_key_and_different_for_another():
    keys, lower, upper, o = _problems(2)
    a = _solve(keys[0], lower[0], upper[0], o[0])
    b = _solve(keys[0], lower[0], upper[0], o[0])
    c = _solve(keys[1], lower[0], upper[0], o[0])
    for name in jaxqpso.OptimizeResult._fields:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.history, c.history)


def test_history_monotone_and_evaluation_count():
    keys, lower, upper, o = _problems(1)
    res = _solve(keys[0], lower[0], upper[0], o[0])
    assert np.all(np.diff(np.asarray(res.history)) <= 0)
    assert res.fun == res.history[-1] and int(res.num_evaluations) == 16 * 41


def test_fun_without_args_and_warm_start():
    # x0 at the optimum of an unshifted Sphere: after one iteration the result is exactly x0.
    fun = lambda x: jnp.sum((x - 0.25) ** 2)  # noqa: E731
    x0 = jnp.full(4, 0.25)
    for method in ("pso", "qpso", "iqpso"):
        res = jaxqpso.minimize(fun, -jnp.ones(4), jnp.ones(4), key=jax.random.key(0),
                               method=method, num_iters=1, x0=x0)
        np.testing.assert_array_equal(res.x, x0)
        assert res.fun == 0.0


def test_bad_input_raises_value_error_naming_the_field():
    fun = lambda x: jnp.sum(x**2)  # noqa: E731
    key = jax.random.key(0)
    lo, hi = -jnp.ones(3), jnp.ones(3)
    with pytest.raises(ValueError, match=r"bounds row 1"):
        jaxqpso.minimize(fun, lo, hi.at[1].set(-2.0), key=key)
    with pytest.raises(ValueError, match=r"bounds row 2"):
        jaxqpso.minimize(fun, lo.at[2].set(jnp.nan), hi, key=key)
    with pytest.raises(ValueError, match="shape"):
        jaxqpso.minimize(fun, lo, jnp.ones(4), key=key)
    with pytest.raises(ValueError, match="method"):
        jaxqpso.minimize(fun, lo, hi, key=key, method="de")
    with pytest.raises(ValueError, match="num_particles"):
        jaxqpso.minimize(fun, lo, hi, key=key, num_particles=1)
    with pytest.raises(ValueError, match="num_iters"):
        jaxqpso.minimize(fun, lo, hi, key=key, num_iters=0)
    with pytest.raises(ValueError, match="x0"):
        jaxqpso.minimize(fun, lo, hi, key=key, x0=jnp.zeros(2))
    with pytest.raises(ValueError, match="scalars"):
        jaxqpso.minimize(lambda x: x, lo, hi, key=key)
