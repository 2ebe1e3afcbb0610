"""Multi-host planning on JAX's own distributed runtime: two local CPU processes joined by a
loopback coordinator plan one global batch in place, and the plans equal those of one process
bit for bit (the README recipe, end to end).

Each process holds half of the rows (`jax.make_array_from_process_local_data`) and plans the
shards on its own devices; the plans are gathered with `process_allgather` only to compare them.
The swarm alone keeps the compile short, as in tests/test_sharding.py.
"""

import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from jaxqpso import SegmentProblem, plan_segments, reference

ROWS = 32
OPTIONS = dict(num_iters=4, num_particles=8, tile=8, solver="swarm")

WORKER = textwrap.dedent(
    """
    import sys
    import jax
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    port, pid, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid)
    import numpy as np
    from jax.experimental import multihost_utils
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from jaxqpso import SegmentProblem, plan_segments, reference

    assert jax.process_count() == 2 and len(jax.devices()) == 2, jax.devices()
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sharding = NamedSharding(mesh, P("batch"))
    rows = reference.random_problems(4, ROWS)
    half = ROWS // 2
    mine = slice(pid * half, (pid + 1) * half)  # this process's rows only
    problems = SegmentProblem(*(
        jax.make_array_from_process_local_data(sharding, np.asarray(rows[f][mine], np.float32))
        for f in reference.FIELDS
    ))
    assert not problems.duration.is_fully_addressable
    plan = plan_segments(problems, key=jax.random.key(2), **OPTIONS)
    assert not plan.coeffs.is_fully_addressable  # planned in place, not gathered
    gathered = {k: np.asarray(multihost_utils.process_allgather(getattr(plan, k), tiled=True))
                for k in plan._fields}
    if pid == 0:
        np.savez(out, **gathered)
    print("OK", pid)
    """
).replace("ROWS", str(ROWS)).replace("OPTIONS", repr(OPTIONS))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_plan_a_global_batch_like_one_process(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    out = tmp_path / "plans.npz"
    port = str(_free_port())
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, port, str(pid), str(out)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        for pid in (0, 1)
    ]
    results = []
    for p in procs:
        try:
            results.append(p.communicate(timeout=240))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
    for p, (stdout, stderr) in zip(procs, results, strict=True):
        assert p.returncode == 0 and "OK" in stdout, stderr[-3000:]
    rows = reference.random_problems(4, ROWS)
    single = plan_segments(
        SegmentProblem(*(jnp.asarray(rows[f], jnp.float32) for f in reference.FIELDS)),
        key=jax.random.key(2),
        **OPTIONS,
    )
    gathered = np.load(out)
    for name in single._fields:
        np.testing.assert_array_equal(gathered[name], np.asarray(getattr(single, name)), name)
