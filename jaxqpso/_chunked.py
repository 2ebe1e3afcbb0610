"""Planning at scale: batches larger than memory in chunks, and batches sharded over devices.

Both rest on one property of `plan_segments`: segment i is planned from its problem, the key and
its index `index_offset + i` alone, by the same compiled tile programme whatever the batch (see
`_segment._plan_flat`). So a chunk planned with `index_offset = start`, or a device's shard
planned with the index of its first row, gives bit for bit the plans of one call on everything.

Several hosts: start every process with `jax.distributed.initialize()` (coordinator address,
number of processes and process id from the launcher or the arguments), build a
`jax.sharding.Mesh` over `jax.devices()` (all hosts' devices), place each field with
`jax.make_array_from_process_local_data(NamedSharding(mesh, P("batch")), local_rows)` and call
`plan_segments` in every process with the same key: each device plans its own rows and the
result stays distributed the same way.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from jaxqpso._problem import SegmentProblem
from jaxqpso._segment import SegmentPlan


def batch_sharding(problems: SegmentProblem) -> NamedSharding | None:
    """The NamedSharding over the batch axis that some field of (B,) problems carries.

    None when no field is a concrete array split over more than one device along axis 0 (for
    instance inside a user's `jax.jit`, where placement is XLA's business).
    """
    for f in problems:
        sharding = getattr(f, "sharding", None)
        if isinstance(f, jax.core.Tracer) or not isinstance(sharding, NamedSharding):
            continue
        if jnp.ndim(f) != 1:
            continue
        spec = tuple(sharding.spec) + (None,)
        if spec[0] is not None and len(sharding.device_set) > 1:
            return NamedSharding(sharding.mesh, P(spec[0]))
    return None


def spans_processes(problems: SegmentProblem) -> bool:
    """Whether some field is a global array with rows on devices of other processes."""
    return any(
        isinstance(f, jax.Array) and not isinstance(f, jax.core.Tracer)
        and not f.is_fully_addressable
        for f in problems
    )  # fmt: skip


def check_local_shards(problems: SegmentProblem) -> None:
    """Validates a (B,) batch that spans processes (`jax.distributed`), each process its own rows.

    Rows on other processes cannot be read here, so every process checks the rows its devices
    hold (`check_segment_problem` on each distinct shard), and an error names the row's global
    index. Every field must be a (B,) array with the batch's sharding, as
    `jax.make_array_from_process_local_data` builds them.
    """
    from jaxqpso._validate import InvalidInputError, check_segment_problem

    first = problems.duration
    for name, f in zip(SegmentProblem._fields, problems, strict=True):
        if not (isinstance(f, jax.Array) and f.shape == first.shape and f.ndim == 1
                and f.sharding == first.sharding):  # fmt: skip
            raise InvalidInputError(
                name, None,
                "a batch that spans processes needs every field as a (B,) jax.Array with one "
                "sharding (build each with jax.make_array_from_process_local_data)",
            )  # fmt: skip
    seen: set[int] = set()
    for i, shard in enumerate(first.addressable_shards):
        start = shard.index[0].start or 0
        if start in seen:
            continue  # a replica of rows already checked
        seen.add(start)
        local = SegmentProblem(*(np.asarray(f.addressable_shards[i].data) for f in problems))
        try:
            check_segment_problem(local)
        except InvalidInputError as err:
            index = None if err.index is None else (err.index[0] + start, *err.index[1:])
            raise InvalidInputError(err.field, index, err.reason) from None


def plan_sharded(problems: SegmentProblem, key, index_offset, data, sharding, *, tile, **static):
    """Plan flat (B,) problems where they lie, shard by shard, into arrays of the same sharding.

    Each addressable shard is planned on its own device by the single-device programme (padded
    to whole tiles, with the index of its first row), so the plans equal those of one device bit
    for bit; the calls are dispatched asynchronously, so the devices work at the same time. In a
    multi-process run every process plans its own devices' shards. (A `shard_map` of the same
    programme gives the same plans to rounding but not bit for bit: XLA compiles a partitioned
    module differently.)
    """
    from jaxqpso._segment import plan_flat

    batch = problems.duration.shape[0]
    problems = SegmentProblem(*(jax.device_put(f, sharding) for f in problems))
    leaves, tree = jax.tree_util.tree_flatten(jax.device_put(data, sharding))
    plans = []
    for i, shard in enumerate(problems.duration.addressable_shards):
        # Replicated blocks (mesh axes the batch is not split over) are planned on each device.
        prob = SegmentProblem(*(f.addressable_shards[i].data for f in problems))
        local = jax.tree_util.tree_unflatten(tree, [x.addressable_shards[i].data for x in leaves])
        start = shard.index[0].start or 0
        key_i = jax.device_put(key, shard.device)
        plans.append(plan_flat(prob, key_i, index_offset + start, local, tile=tile, **static))
    return SegmentPlan(
        *(
            jax.make_array_from_single_device_arrays(
                (batch,) + parts[0].shape[1:], sharding, list(parts)
            )
            for parts in zip(*plans, strict=True)
        )
    )


def plan_segments_chunked(
    problems: SegmentProblem,
    *,
    key: jax.Array,
    chunk_size: int,
    index_offset: int = 0,
    objective_data: Any = None,
    check: bool = True,
    tile: int | None = None,
    **kwargs: Any,
):
    """`plan_segments` on a batch too large for one call, chunk by chunk, bitwise the same.

    Chunk c holds segments [c * chunk, (c + 1) * chunk) of the flattened batch (C order) and is
    planned with `index_offset + c * chunk`; each chunk's plan is moved to host memory before the
    next starts, so device memory holds one chunk at a time. `chunk_size` is rounded up to whole
    tiles, so chunks align with the tiles of a single call.

    Args:
      problems: SegmentProblem with any batch shape (*batch,).
      key: PRNG key, as in `plan_segments`.
      chunk_size: segments per call, >= 1 (rounded up to a multiple of `tile`).
      index_offset: index of the first segment.
      objective_data: optional pytree with leading axes (*batch,), chunked alongside.
      check: validate the whole batch first (`ValueError` naming field and index).
      tile: as in `plan_segments`; None picks `default_tile(chunk_size)`, the tile one call of
        `chunk_size` segments would use.
      **kwargs: any other `plan_segments` argument (degree, num_particles, ...).

    Returns:
      SegmentPlan of NumPy arrays with batch shape (*batch,), equal bit for bit to
      `plan_segments(problems, key=key, tile=tile, ...)`.

    >>> import jax, numpy as np
    >>> from jaxqpso import SegmentProblem, plan_segments, plan_segments_chunked
    >>> prob = SegmentProblem(0.0, 0.0, 0.0, np.linspace(0.5, 1.0, 6), 0.0, 0.0, 1.0,
    ...                       10.0, 10.0, 100.0)
    >>> kw = dict(key=jax.random.key(0), num_iters=4, num_particles=8, tile=8, solver="swarm")
    >>> chunks = plan_segments_chunked(prob, chunk_size=4, **kw)
    >>> bool(np.array_equal(chunks.coeffs, plan_segments(prob, **kw).coeffs))
    True
    """
    from jaxqpso._segment import plan_segments

    if not (isinstance(chunk_size, int | np.integer) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    if tile is None:
        from jaxqpso._segment import default_tile

        tile = default_tile(int(chunk_size))
    if not (isinstance(tile, int) and tile >= 1):
        raise ValueError(f"tile must be an integer >= 1, got {tile!r}")
    if check:
        from jaxqpso._validate import check_segment_problem

        problems = check_segment_problem(problems)
    problems = SegmentProblem(*problems).broadcast()
    batch = problems.batch_shape
    count = int(np.prod(batch, dtype=np.int64))
    flat = SegmentProblem(*(f.reshape(-1) for f in problems))
    data = jax.tree_util.tree_map(
        lambda x: jnp.reshape(x, (-1,) + jnp.shape(x)[len(batch) :]), objective_data
    )
    chunk = -(-int(chunk_size) // tile) * tile
    parts = []
    for start in range(0, count, chunk):
        rows = slice(start, min(start + chunk, count))
        plan = plan_segments(
            SegmentProblem(*(f[rows] for f in flat)),
            key=key,
            index_offset=index_offset + start,
            objective_data=jax.tree_util.tree_map(lambda x, r=rows: x[r], data),
            check=False,
            tile=tile,
            **kwargs,
        )
        parts.append(jax.tree_util.tree_map(np.asarray, jax.device_get(plan)))
    plan = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *parts)
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), plan)
