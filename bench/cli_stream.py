"""Bulk files with bounded memory: peak resident memory of `jaxqpso plan` against the file's size.

Each measurement is a fresh process, `python -m jaxqpso plan FILE -o OUT.csv -q` with a fixed
`--chunk-size`, and its peak RSS (`getrusage` of the finished child, in a wrapper process of its
own). Files are CSV rows of random valid problems (a block of 1,000 rows repeated).

- `--check` (read and validate every row, plan nothing) at 10^5, 10^6 and 10^7 rows: the reader's
  memory, which must not grow with the file.
- Planning at 10^4, 10^5 and 10^6 rows (the default pipeline, float32): the planner's memory,
  which grows with the chunk, not the file. Planning 10^7 rows takes about 80 minutes on a
  2-core CPU at the planner's present speed, so the largest planned file here is 10^6 rows.

Usage: python bench/cli_stream.py [--quick]
Writes bench/results/cli_stream.json and cli_stream.md (or $JAXQPSO_BENCH_RESULTS).
"""

from __future__ import annotations

import argparse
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
CHUNK = 4096

WRAPPER = (
    "import resource, subprocess, sys, time\n"
    "t = time.perf_counter()\n"
    "rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL).returncode\n"
    "t = time.perf_counter() - t\n"
    "print(rc, t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def write_rows(path: Path, rows: int) -> int:
    """A CSV of `rows` valid problems; returns its size in bytes."""
    from jaxqpso import reference

    ps = reference.random_problems(11, 1000)
    block = "".join(
        ",".join(f"{float(ps[f][i]):.9g}" for f in reference.FIELDS) + "\n" for i in range(1000)
    )
    with open(path, "w") as out:
        out.write(",".join(reference.FIELDS) + "\n")
        for _ in range(rows // 1000):
            out.write(block)
    return path.stat().st_size


def measure(src: Path, out: Path, *extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["JAX_PLATFORMS"] = "cpu"
    cmd = [sys.executable, "-m", "jaxqpso", "--no-cache", "plan", str(src), "-o", str(out),
           "-q", "--chunk-size", str(CHUNK), *extra]  # fmt: skip
    result = subprocess.run(
        [sys.executable, "-c", WRAPPER, *cmd], env=env, capture_output=True, text=True
    )
    rc, seconds, rss_kib = result.stdout.split()
    if int(rc) != 0:
        raise SystemExit(f"{' '.join(cmd)} exited with {rc}: {result.stderr}")
    return {"seconds": float(seconds), "peak_rss_mib": int(rss_kib) / 1024}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10x smaller files")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    check_sizes = [10**5 // scale, 10**6 // scale, 10**7 // scale]
    plan_sizes = [10**4 // scale, 10**5 // scale, 10**6 // scale]
    rows_out = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n in sorted(set(check_sizes + plan_sizes)):
            src = tmp / f"rows{n}.csv"
            size = write_rows(src, n)
            if n in check_sizes:
                m = measure(src, tmp / "out.csv", "--check")
                rows_out.append({"mode": "check", "rows": n, "file_mib": size / 2**20, **m})
                print(rows_out[-1], flush=True)
            if n in plan_sizes:
                m = measure(src, tmp / "out.csv")
                out_size = (tmp / "out.csv").stat().st_size
                rows_out.append({"mode": "plan", "rows": n, "file_mib": size / 2**20,
                                 "output_mib": out_size / 2**20, **m})  # fmt: skip
                print(rows_out[-1], flush=True)
            src.unlink()
    import jax

    result = {
        "command": "python bench/cli_stream.py" + (" --quick" if args.quick else ""),
        "device": f"{platform.processor() or platform.machine()}, cpu, {os.cpu_count()} cores",
        "versions": {"jax": jax.__version__, "python": platform.python_version()},
        "dtype": "float32",
        "chunk_size": CHUNK,
        "date": time.strftime("%Y-%m-%d"),
        "runs": rows_out,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "cli_stream_quick" if args.quick else "cli_stream"
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Bulk files: peak memory against file size",
        "",
        f"`{result['command']}`; {result['device']}; jax {jax.__version__}; float32; "
        f"`--chunk-size {CHUNK}`; {result['date']}. Peak RSS of the whole process (Python, "
        "JAX, the compiled planner).",
        "",
        "| mode | rows | input (MiB) | time (s) | peak RSS (MiB) |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows_out:
        lines.append(f"| {r['mode']} | {r['rows']:,} | {r['file_mib']:.1f} | {r['seconds']:.1f} | "
                     f"{r['peak_rss_mib']:.0f} |")  # fmt: skip
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
