"""Sharded planning: a batch placed over 2 CPU devices is planned where it lies, the outputs keep
the NamedSharding, and the plans equal those of one device bit for bit.

The swarm alone keeps the compile short (tests/test_chunked.py covers it); the device
count is fixed when JAX starts, so the sharded run is a subprocess with
XLA_FLAGS=--xla_force_host_platform_device_count=2. The one-device plans it is compared with
are planned here, in the suite's own process, where the small float32 exact programme of
`minimum_duration` is shared with tests/test_duration.py: the subprocess compiles only the
programmes of its two devices.
"""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import SegmentProblem, minimum_duration, plan_segments, reference

# The problems (reference.random_problems(seed, count)) and the swarm both processes plan.
PROBLEMS = (4, 32)
SWARM = dict(num_iters=4, num_particles=8, tile=8, solver="swarm")

SCRIPT = textwrap.dedent(
    """
    import sys
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from jaxqpso import SegmentProblem, plan_segments, reference

    assert len(jax.devices()) == 2, jax.devices()
    ps = reference.random_problems(*__PROBLEMS__)
    prob = SegmentProblem(*(jnp.asarray(ps[f], jnp.float32) for f in reference.FIELDS))
    kw = dict(key=jax.random.key(2), **__SWARM__)
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sharding = NamedSharding(mesh, P("batch"))
    placed = SegmentProblem(*(jax.device_put(f, sharding) for f in prob))
    sharded = plan_segments(placed, **kw)
    for name, a in zip(sharded._fields, sharded):
        assert a.sharding.is_equivalent_to(sharding, a.ndim), (name, a.sharding)
        assert len(a.sharding.device_set) == 2, name
    # Each device holds its own half of the plans.
    shards = sharded.coeffs.addressable_shards
    assert sorted(s.index[0].start for s in shards) == [0, 16]
    # minimum_duration on the placed batch plans every step sharded.
    from jaxqpso import _chunked, minimum_duration
    calls = []
    planned = _chunked.plan_sharded
    _chunked.plan_sharded = lambda *a, **k: calls.append(1) or planned(*a, **k)
    md_sharded = minimum_duration(placed, key=jax.random.key(2), tile=8)
    assert len(calls) == md_sharded.steps, (len(calls), md_sharded.steps)
    _chunked.plan_sharded = planned
    # A batch that spans processes is checked shard by shard (tests/test_multihost.py); an
    # error names the row's global index.
    from jaxqpso._chunked import check_local_shards
    from jaxqpso._validate import InvalidInputError
    check_local_shards(placed)
    bad = placed._replace(v0=jax.device_put(placed.v0.at[21].set(1e6), sharding))
    try:
        check_local_shards(bad)
        raise AssertionError("a row beyond vmax was not refused")
    except InvalidInputError as err:
        assert str(err).startswith("SegmentProblem.v0[21]: |v0|"), err
    # Sharded fields, and fields committed to different devices, are left by the device
    # screen to the NumPy checks (a compiled call would refuse the second); fields on one
    # device are screened there and stay there.
    from jaxqpso._validate import check_segment_problem
    d0, d1 = jax.devices()
    mixed = prob._replace(p0=jax.device_put(prob.p0, d0), p1=jax.device_put(prob.p1, d1))
    assert isinstance(check_segment_problem(placed).p1, np.ndarray)
    checked = check_segment_problem(mixed)
    assert isinstance(checked.p1, np.ndarray)
    np.testing.assert_array_equal(checked.p1, np.asarray(prob.p1))
    on_d1 = check_segment_problem(SegmentProblem(*(jax.device_put(f, d1) for f in prob)))
    assert isinstance(on_d1.p1, jax.Array) and on_d1.p1.devices() == {d1}
    out = {f"plan_{k}": np.asarray(v) for k, v in sharded._asdict().items()}
    out["md_duration"] = np.asarray(md_sharded.duration)
    out["md_coeffs"] = np.asarray(md_sharded.plan.coeffs)
    np.savez(sys.argv[1], **out)
    print("OK")
    """
).replace("__PROBLEMS__", repr(PROBLEMS)).replace("__SWARM__", repr(SWARM))


def test_sharded_plans_equal_single_device_and_keep_sharding(tmp_path):
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu"
    )
    result = tmp_path / "sharded.npz"
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(result)], env=env, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-4000:]
    assert out.stdout.strip().endswith("OK")
    sharded = np.load(result)
    # The same problems on one device, in this process: the same plans and shortest durations,
    # bit for bit.
    ps = reference.random_problems(*PROBLEMS)
    prob = SegmentProblem(*(jnp.asarray(ps[f], jnp.float32) for f in reference.FIELDS))
    kw = dict(key=jax.random.key(2), **SWARM)
    single = plan_segments(prob, **kw)
    for name, value in single._asdict().items():
        np.testing.assert_array_equal(sharded[f"plan_{name}"], np.asarray(value), err_msg=name)
    md_single = minimum_duration(prob, key=jax.random.key(2), tile=8)
    np.testing.assert_array_equal(sharded["md_duration"], np.asarray(md_single.duration))
    np.testing.assert_array_equal(sharded["md_coeffs"], np.asarray(md_single.plan.coeffs))
