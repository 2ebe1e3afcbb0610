"""The tile `default_tile` picks against the others: one call of `plan_segments` per batch size
and tile, at the defaults (float32), on this machine.

For each batch size every tile's programme is compiled first; then the calls are timed in
interleaved blocks (5 rounds, each round every (batch, tile) pair 10 calls, median per block)
in one process, so that the machine's drift falls on all of them alike. The figure is the median
of the block medians. `default_tile` chooses by a cost per call measured this way
(`_segment._TILE_COST`); this bench shows that choice and what the others cost.

Usage: python bench/tile_choice.py
Writes bench/results/tile_choice.json and .md.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")
CASES = {10: (8, 64), 16: (8, 64), 32: (8, 64), 48: (8, 64), 64: (8, 64), 100: (64, 512),
         256: (64, 512), 512: (64, 512), 1024: (64, 512)}  # fmt: skip


def main() -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxqpso import SegmentProblem, default_tile, plan_segments, reference

    key = jax.random.key(0)
    probs = {}
    for n in CASES:
        ps = reference.random_problems(6, n)
        probs[n] = SegmentProblem(*(jnp.asarray(ps[k], jnp.float32) for k in reference.FIELDS))
    for n, tiles in CASES.items():
        for t in tiles:
            jax.block_until_ready(plan_segments(probs[n], key=key, tile=t))
    blocks: dict = {}
    for _ in range(5):
        for n, tiles in CASES.items():
            for t in tiles:
                times = []
                for _ in range(10):
                    start = time.perf_counter()
                    jax.block_until_ready(plan_segments(probs[n], key=key, tile=t))
                    times.append(time.perf_counter() - start)
                blocks.setdefault((n, t), []).append(float(np.median(times)))
    rows = [{"batch": n, "default_tile": default_tile(n),
             "ms": {str(t): 1e3 * float(np.median(blocks[(n, t)])) for t in tiles}}
            for n, tiles in CASES.items()]  # fmt: skip
    res = {
        "command": "python bench/tile_choice.py",
        "device": f"{jax.devices()[0]} ({os.cpu_count()} cores, {platform.machine()})",
        "jax": jax.__version__,
        "dtype": "float32",
        "rows": rows,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "tile_choice.json").write_text(json.dumps(res, indent=2) + "\n")
    lines = [f"`{res['command']}`: {res['device']}, jax {res['jax']}, float32, defaults.", "",
             "Milliseconds per call (median of 5 interleaved blocks of 10 calls).", "",
             "| segments | default tile | tile of 8 | tile of 64 | tile of 512 |",
             "|---:|---:|---:|---:|---:|"]  # fmt: skip
    for row in rows:
        cells = [f"{row['ms'][t]:.1f}" if t in row["ms"] else "" for t in ("8", "64", "512")]
        lines.append(f"| {row['batch']} | {row['default_tile']} | " + " | ".join(cells) + " |")
    (RESULTS / "tile_choice.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
