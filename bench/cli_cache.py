"""The CLI's compilation cache: a first and a second `jaxqpso plan` of 20 rows in a fresh home.

Each run is a fresh process (`python -m jaxqpso plan ... -q`) with XDG_CACHE_HOME in a new
temporary folder and no JAX_COMPILATION_CACHE_DIR, at the default planner settings (float32).
The first run compiles and fills the cache (compiled and traced planners); runs 2-6 read the
compiled planner and the exported (traced) tile programme from it, and their median is reported.
`--no-cache` is timed too (it compiles every time).

Usage: python bench/cli_cache.py
Writes bench/results/cli_cache.json and cli_cache.md.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def main():
    from jaxqpso import reference

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ps = reference.random_problems(3, 20)
        lines = [",".join(reference.FIELDS)]
        lines += [",".join(repr(float(ps[f][i])) for f in reference.FIELDS) for i in range(20)]
        (tmp / "rows.csv").write_text("\n".join(lines) + "\n")
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
        env["XDG_CACHE_HOME"] = str(tmp / "xdg")
        env["JAX_PLATFORMS"] = "cpu"

        def timed(*extra):
            start = time.perf_counter()
            out = subprocess.run(
                [sys.executable, "-m", "jaxqpso", *extra, "plan", str(tmp / "rows.csv"), "-o",
                 str(tmp / "out.json"), "-q"], env=env, capture_output=True, text=True,
            )  # fmt: skip
            if out.returncode != 0:
                raise SystemExit(out.stderr)
            return time.perf_counter() - start

        first = timed()
        again = sorted(timed() for _ in range(5))  # runs 2-6, all from the cache
        second = again[2]
        no_cache = timed("--no-cache")
    import jax

    out = {
        "command": "python bench/cli_cache.py",
        "device": f"{platform.processor() or platform.machine()}, cpu",
        "versions": {"jax": jax.__version__, "python": platform.python_version()},
        "rows": 20,
        "dtype": "float32",
        "first_run_s": first,
        "second_run_s": second,
        "second_run_note": "median of runs 2-6",
        "runs_2_to_6_s": again,
        "no_cache_run_s": no_cache,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "cli_cache.json").write_text(json.dumps(out, indent=2) + "\n")
    text = (
        f"# CLI compilation cache\n\n`{out['command']}`; {out['device']}; jax "
        f"{out['versions']['jax']}; float32, 20 rows, default settings, fresh XDG_CACHE_HOME.\n\n"
        f"| run | wall s |\n|---|---|\n| first (compiles, fills the cache) | {first:.1f} |\n"
        f"| second (cache; median of runs 2-6, range {again[0]:.2f}-{again[-1]:.2f}) | "
        f"{second:.2f} |\n| --no-cache | {no_cache:.1f} |\n"
    )
    (RESULTS / "cli_cache.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
