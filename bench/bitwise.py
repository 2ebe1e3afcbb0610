"""Are two revisions' plans the same bits? A change meant to leave the planner's results alone
(a kernel rewritten, a loop restructured, a test-only or compile-time change) is checked here
before the quality and verification results of the planner it replaces are carried over.

Each case plans a fixed set of problems (`reference.mixed_problems`: half random feasible problems,
half stress cases, drawn once for both) in a fresh process, once with this tree and once with
`--baseline REV` (exported with `git archive`, imported through PYTHONPATH, as in
bench/core_speed.py), and compares every output field of `plan_segments` bit for bit; the
gradient case compares `jax.grad` of the summed certified peak with respect to p1.

Plans are bitwise reproducible on one machine (README, "Guarantees"), so both revisions must
run here, in the same run. A case that differs reports how many rows differ and the largest
relative difference of each field; then the change is a planner change, and its
quality (bench/core_quality.py) and verification (bench/verify.py) must be measured again.

Usage: python bench/bitwise.py [--baseline REV] [--count 1000] [--cases a,b] [--out bitwise]
(the default baseline, HEAD, checks the working tree's uncommitted changes).
Writes bench/results/<out>.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")

# (name, solver, dtype, tile, degree, rows): the default pipeline and each solver alone, in the
# tile sizes the planner picks (8, 64, 512; the tiles of 8 compile with the quick tiles'
# options, `_segment._cpu_options`), both dtypes, and degree 12.
CASES = [
    ("default-f32-512", "swarm+exact", "float32", 512, 10, None),
    ("exact-f32-512", "exact", "float32", 512, 10, None),
    ("default-f64-512", "swarm+exact", "float64", 512, 10, None),
    ("swarm-f32-64", "swarm", "float32", 64, 10, 256),
    ("swarm-f32-512", "swarm", "float32", 512, 10, None),
    ("swarm-f64-64", "swarm", "float64", 64, 10, 256),
    ("default-f32-8", "swarm+exact", "float32", 8, 10, 128),
    ("exact-f64-8", "exact", "float64", 8, 10, 64),
    ("exact-f64-64", "exact", "float64", 64, 10, 256),
    ("default-f32-deg12-64", "swarm+exact", "float32", 64, 12, 128),
    ("default-f32-deg12-8", "swarm+exact", "float32", 8, 12, 128),
    ("default-f64-deg12-8", "swarm+exact", "float64", 8, 12, 64),
    ("grad-exact-f64-8", "exact", "float64", 8, 10, 16),
]


def task(name: str, problems: str, path: str) -> None:
    """Plan case `name` with the jaxqpso on the import path on the problems saved in
    `problems`; save every output to `path`."""
    _, solver, dtype, tile, degree, rows = next(c for c in CASES if c[0] == name)
    import jax

    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import SegmentProblem, plan_segments, reference

    saved = np.load(problems)
    fields = {k: saved[k][: rows or None] for k in reference.FIELDS}
    prob = SegmentProblem(*(jnp.asarray(fields[k], dtype) for k in reference.FIELDS))
    kw = dict(key=jax.random.key(5), solver=solver, tile=tile, degree=degree)
    if name.startswith("grad"):
        # Rest-to-rest moves of the set (the gradient needs no boundary state near a limit).
        zero = jnp.zeros_like(prob.p0)
        prob = prob._replace(v0=zero, a0=zero, v1=zero, a1=zero)

        def peak(p1):
            return plan_segments(prob._replace(p1=p1), check=False, **kw).peak_acceleration.sum()

        out = {"grad_p1": np.asarray(jax.jit(jax.grad(peak))(prob.p1))}
    else:
        plan = plan_segments(prob, **kw)
        out = {k: np.asarray(v) for k, v in plan._asdict().items()}
    np.savez(path, **out)


def compare(a: dict, b: dict) -> dict:
    """Field by field: bitwise equal, rows that differ, largest relative difference."""
    fields = {}
    for k in sorted(a):
        x, y = a[k], b[k]
        same = (
            x.shape == y.shape
            and x.dtype == y.dtype
            and np.array_equal(x.view(np.uint8), y.view(np.uint8))
        )
        rec = {"bitwise": bool(same)}
        if not same and x.shape == y.shape:
            diff = x != y
            if np.issubdtype(x.dtype, np.floating):
                diff &= ~(np.isnan(x) & np.isnan(y))
            rows = diff.reshape(diff.shape[0], -1).any(axis=1) if diff.ndim else diff
            rec["rows_differing"] = int(np.sum(rows))
            if x.dtype != bool:
                scale = np.maximum(np.abs(x), np.abs(y))
                with np.errstate(invalid="ignore", divide="ignore"):
                    rel = np.where(scale > 0, np.abs(x - y) / scale, 0.0)
                rec["max_relative_difference"] = float(np.nanmax(rel))
        fields[k] = rec
    return {"bitwise": all(f["bitwise"] for f in fields.values()), "fields": fields}


def _run(name: str, problems: str, path: str, tree: str | None) -> None:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([tree, env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, __file__, "--task", name, problems, path]
    subprocess.run(cmd, env=env, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="HEAD",
                    help="git revision to compare with (default HEAD: the working tree's "
                    "uncommitted changes)")  # fmt: skip
    ap.add_argument("--count", type=int, default=1000, help="problems of the tile-512 cases")
    ap.add_argument("--cases", default=",".join(c[0] for c in CASES))
    ap.add_argument("--out", default="bitwise")
    ap.add_argument("--task", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.task:
        task(*args.task)
        return
    import jax
    import jaxlib
    from core_speed import _export

    from jaxqpso import reference

    res = {
        "command": "python bench/bitwise.py " + " ".join(sys.argv[1:]),
        "device": str(jax.devices()[0]),
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "cases": {},
    }
    git = ["git", "-C", str(Path(__file__).parent)]
    head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout  # fmt: skip
    head = head.strip()
    res["this"] = head + (" with uncommitted changes" if dirty.strip() else "")
    with tempfile.TemporaryDirectory() as folder:
        tree = os.path.join(folder, "tree")
        os.mkdir(tree)
        res["baseline"] = _export(args.baseline, tree)
        # One problem set, drawn here, for both revisions (seed 3).
        problems = os.path.join(folder, "problems.npz")
        np.savez(problems, **reference.mixed_problems(3, args.count))
        for name in args.cases.split(","):
            paths = {label: os.path.join(folder, f"{name}-{label}.npz") for label in ("a", "b")}
            _run(name, problems, paths["a"], None)
            _run(name, problems, paths["b"], tree)
            a, b = (dict(np.load(paths[label])) for label in ("a", "b"))
            rec = compare(a, b)
            rec["rows"] = int(next(iter(a.values())).shape[0])
            res["cases"][name] = rec
            print(name, "bitwise" if rec["bitwise"] else "DIFFERS", flush=True)
    res["bitwise"] = all(c["bitwise"] for c in res["cases"].values())
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{args.out}.json").write_text(json.dumps(res, indent=2) + "\n")
    lines = [
        f"`{res['command']}`: this tree {res['this']} against {res['baseline']}.",
        f"Device: {res['device']} ({res['machine']}), jax {res['jax']}.",
        "",
        "| case | rows | bitwise | fields that differ |",
        "|---|---:|---|---|",
    ]
    for name, rec in res["cases"].items():
        bad = [f"{k} ({v.get('rows_differing', '?')} rows, "
               f"{v.get('max_relative_difference', 0):.1e})"
               for k, v in rec["fields"].items() if not v["bitwise"]]  # fmt: skip
        lines.append(f"| {name} | {rec['rows']} | {'yes' if rec['bitwise'] else 'no'} | "
                     f"{', '.join(bad) or '-'} |")  # fmt: skip
    (RESULTS / f"{args.out}.md").write_text("\n".join(lines) + "\n")
    print("bitwise" if res["bitwise"] else "DIFFERS")


if __name__ == "__main__":
    main()
