"""What the in-process benches (exact_settings, products_ab) share: their interleaved calls,
and the command, commit and machine they write beside their rows (not a bench itself:
`jaxqpso bench` lists the files without a leading underscore)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def interleaved(calls: int, fns: dict) -> dict:
    """{name: (best, median) seconds} of `calls` calls of each of `fns` (name: a function of no
    arguments that blocks until its result is ready), called in turn, after one warm-up call
    each that the caller has made."""
    import numpy as np

    times = {name: [] for name in fns}
    for _ in range(calls):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: (min(t), float(np.median(t))) for name, t in times.items()}


def record(script: str, results: Path, out: str, **fields) -> tuple[dict, str]:
    """The result record of `bench/<script>` run with this process's arguments (`fields` added:
    batch, calls, rows, ...), written to results/<out>.json, and its table's first line."""
    import jax
    import jaxlib

    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()  # fmt: skip
    command = " ".join([f"python bench/{script}", *sys.argv[1:]])
    res = {"command": command, "commit": commit, "device": str(jax.devices()[0]),
           "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine(),
           "jax": jax.__version__, "jaxlib": jaxlib.__version__, "dtype": "float32",
           **fields}  # fmt: skip
    results.mkdir(parents=True, exist_ok=True)
    (results / f"{out}.json").write_text(json.dumps(res, indent=2) + "\n")
    head = (f"`{command}` on {commit[:7]}: {res['device']} ({res['cpu_count']} cores, "
            f"{res['machine']}), jax {res['jax']}, float32, degree 10, batch {fields['batch']}.")
    return res, head
