"""`jaxqpso bench`: the scripts of a source checkout's bench/ folder, listed or run, with the
results in an output folder."""

from __future__ import annotations

import argparse
import os
import sys

from jaxqpso.cli._common import EXIT_OK, UserError


def bench_folder() -> str | None:
    """The bench/ folder of a source checkout (beside the jaxqpso package), or None."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    folder = os.path.join(os.path.dirname(package), "bench")
    return folder if os.path.isdir(folder) else None


# What each benchmark measures, roughly how long it takes on a 2-core CPU, and the modules it
# needs beyond the runtime dependencies (the `bench` extra: pip install "jaxqpso[bench]").
BENCHES = {
    "bitwise": ("whether two revisions plan the same bits (default: against HEAD)", "10 min",
                ()),
    "c3_paths": ("what jerk continuity costs: C2 against C3 paths", "2 min", ()),
    "cli_stream": ("bulk files: peak memory of plan and plan --check against the file's size",
                   "10 min", ()),
    "cli_cache": ("the CLI's compilation cache: first and second run of 20 rows", "1 min", ()),
    "core_quality": ("planner core against dense-grid LP optima and the continuous optimum",
                     "30 min (LP cache: 10 min)", ("scipy", "ruckig")),
    "cpu_options": ("the CPU tile programmes' compiler options against others, one process",
                    "6 min", ()),
    "core_speed": ("throughput per solver, ruckig, compile time, memory, latency, gradients",
                   "10 min", ("ruckig",)),
    "exact_profile": ("the exact solve's parts timed alone at 8, 64 and 512 segments", "5 min",
                      ()),
    "exact_settings": ("exact-solver settings against each other, interleaved in one process",
                       "3 min", ()),
    "example1": ("paper Example 1: PSO, QPSO, IQPSO on Sphere and Rastrigin", "3 min",
                 ("matplotlib",)),
    "example2": ("paper Example 2: the Table 1 segment against exact and peer trajectories",
                 "5 min", ("scipy", "ruckig", "matplotlib")),
    "example3": ("paper Example 3 on a 6-UPS Stewart platform", "5 min", ("matplotlib",)),
    "gradient_ab": ("the exact solve's gradient with its KKT solve as a linear solve, one process",
                    "3 min", ()),
    "grid_jobs": ("the exact solve's grid stage as jobs against the chunks' loops, one process",
                  "1 min", ()),
    "late_segments": ("the segments left to the exchange's later rounds, and an active-set "
                      "step's probe", "2 min", ()),
    "min_duration": ("shortest durations and synchronisation against ruckig", "8 min",
                     ("scipy", "ruckig")),
    "numpy_iqpso": ("a NumPy IQPSO peer, one segment at a time", "2 min", ()),
    "products_ab": ("the kernels' products against their earlier forms, one process",
                    "3 min", ()),
    "quick_compile": ("the small tiles' quick compile: first calls, later calls and plans",
                      "4 min", ()),
    "reference_gaps": ("what the Bernstein model costs per degree (LP optima)", "20 min",
                       ("scipy", "ruckig")),
    "retime": ("retimed paths against TOPP-RA", "3 min", ("toppra",)),
    "swarm_budget": ("what the swarm's budget costs and adds beside the exact solver", "8 min",
                     ("ruckig",)),
    "tile_agreement": ("plans of the same problems in two tile sizes, float32 and float64",
                       "3 min", ("ruckig",)),
    "tile_choice": ("the tile default_tile picks against the others, per batch size", "2 min",
                    ("ruckig",)),
    "verdicts": ("where two exact-solver settings certify differently, against the dense LP",
                 "6 min per 100k", ("scipy", "ruckig")),
    "verify": ("randomised verification by an independent NumPy checker", "2 min per 100k",
               ("ruckig",)),
}  # fmt: skip


def run(args) -> int:
    import importlib.util
    import subprocess

    folder = bench_folder()
    scripts = sorted(
        f for f in os.listdir(folder) if f.endswith(".py") and not f.startswith("_")
    ) if folder else []  # fmt: skip
    if not scripts:
        # HOOK: the benchmark suite lives in the source tree's bench/ folder.
        raise UserError(
            "no benchmark scripts found: the suite lives in the bench/ folder of a source "
            "checkout of jaxqpso (run `jaxqpso bench` from an editable install)"
        )
    names = {os.path.splitext(s)[0]: s for s in scripts}
    if args.list:
        width = max(len(n) for n in names)
        for n in names:
            what, duration, needs = BENCHES.get(n, ("", "?", ()))
            extra = f"; needs {', '.join(needs)}" if needs else ""
            print(f"{n:<{width}}  {what} (about {duration}{extra})")
        return EXIT_OK
    chosen = list(names)
    if args.only:
        unknown = [n for n in args.only if n not in names]
        if unknown:
            raise UserError(
                f"unknown benchmark(s) {', '.join(unknown)}; available: {', '.join(names)}"
            )
        chosen = list(args.only)
    # A missing extra is one line, before anything runs.
    for n in chosen:
        needs = BENCHES.get(n, ("", "", ()))[2]
        missing = [m for m in needs if importlib.util.find_spec(m) is None]
        if missing:
            raise UserError(
                f"benchmark {n} needs {', '.join(missing)} (not installed): "
                'pip install "jaxqpso[bench]"'
            )
    env = dict(os.environ)
    if not args.write_committed:
        # Results go to --out (default ./jaxqpso-bench); the committed bench/results are
        # rewritten only with --write-committed.
        out = os.path.abspath(args.out)
        os.makedirs(out, exist_ok=True)
        env["JAXQPSO_BENCH_RESULTS"] = out
    status = EXIT_OK
    for n in chosen:
        print(f"== {n}", flush=True)
        rc = subprocess.call([sys.executable, os.path.join(folder, names[n]), *args.extra], env=env)
        if rc != 0:
            print(f"{n} exited with status {rc}", file=sys.stderr)
            status = rc
    if not args.write_committed:
        print(f"results in {env['JAXQPSO_BENCH_RESULTS']}")
    return status




def register(sub) -> None:
    bench = sub.add_parser(
        "bench",
        help="run the benchmark suite (bench/ of a source checkout)",
        description="Run the scripts of the bench/ folder one after the other; arguments after "
        "-- are passed to every script.",
    )
    bench.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    bench.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    bench.add_argument(
        "--out", default="jaxqpso-bench",
        help="folder for the results (default ./jaxqpso-bench)",
    )  # fmt: skip
    bench.add_argument(
        "--write-committed", action="store_true",
        help="write into the source tree's bench/results instead (the committed results)",
    )  # fmt: skip
    bench.add_argument("extra", nargs=argparse.REMAINDER, help="arguments for the scripts")
    bench.set_defaults(func=run)
