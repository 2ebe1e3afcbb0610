"""Example 1 of the paper (Section 2.4): PSO, QPSO and IQPSO on Sphere and Rastrigin.

Run from the repository root (about 3-5 minutes on 2 CPU cores):

    python bench/example1.py

It runs Sphere and Rastrigin at D = 10 and D = 30, their shifted versions f(x - o) with o
drawn uniformly in 80 % of the box (a new o per seed), and a rotated Rastrigin f(R x) with a
fixed random orthogonal R, for PSO, QPSO, IQPSO (default, translation-invariant dispersion)
and IQPSO with the literal reading of Eq. 35, 20 seeds each, in float64. It writes
bench/results/example1.json (settings, jax version, device, dtype; median / mean / worst final
error and median convergence curves) and bench/results/example1_convergence.png (the
analogue of the paper's Figures 3-4, with the shifted and rotated cases added).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxqpso  # noqa: E402

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(
    os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).resolve().parent / "results"
)
NUM_SEEDS = 20
NUM_PARTICLES = 40
NUM_ITERS = 1000
METHODS = {
    "PSO": ("pso", {}),
    "QPSO": ("qpso", {}),
    "IQPSO": ("iqpso", {}),
    "IQPSO literal": ("iqpso", {"dispersion": "literal"}),
}


def sphere(z):
    return jnp.sum(z**2)


def rastrigin(z):
    return 10.0 * z.shape[0] + jnp.sum(z**2 - 10.0 * jnp.cos(2 * jnp.pi * z))


def problem(name, base, box, kind):
    """fun(x, (o, R)) = base(R (x - o)); kind in plain / shifted / rotated."""
    return dict(name=name, base=base, box=box, kind=kind)


PROBLEMS = [
    problem("Sphere", sphere, 100.0, "plain"),
    problem("Rastrigin", rastrigin, 5.12, "plain"),
    problem("shifted Sphere", sphere, 100.0, "shifted"),
    problem("shifted Rastrigin", rastrigin, 5.12, "shifted"),
    problem("rotated Rastrigin", rastrigin, 5.12, "rotated"),
]


def data(kind, num_dims, box):
    """Shifts o (NUM_SEEDS, D) and rotations R (NUM_SEEDS, D, D) for one problem kind."""
    o = jax.random.uniform(jax.random.key(101), (NUM_SEEDS, num_dims), jnp.float64,
                           -0.8 * box, 0.8 * box)
    if kind != "shifted":
        o = jnp.zeros_like(o)
    if kind == "rotated":
        q, _ = jnp.linalg.qr(jax.random.normal(jax.random.key(202), (num_dims, num_dims),
                                               jnp.float64))
    else:
        q = jnp.eye(num_dims, dtype=jnp.float64)
    return o, jnp.broadcast_to(q, (NUM_SEEDS, num_dims, num_dims))


def run_case(prob, num_dims, method, options):
    base = prob["base"]

    def fun(x, args):
        o, r = args
        return base(r @ (x - o))

    lo = -prob["box"] * jnp.ones(num_dims)
    hi = prob["box"] * jnp.ones(num_dims)

    def one(key, o, r):
        res = jaxqpso.minimize(fun, lo, hi, key=key, method=method,
                               num_particles=NUM_PARTICLES, num_iters=NUM_ITERS,
                               args=(o, r), **options)
        return res.history

    keys = jax.random.split(jax.random.key(2023), NUM_SEEDS)
    o, r = data(prob["kind"], num_dims, prob["box"])
    history = np.asarray(jax.block_until_ready(jax.jit(jax.vmap(one))(keys, o, r)))
    return history  # (NUM_SEEDS, NUM_ITERS); the optimum of every problem is 0


def main():
    RESULTS.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    cases = []
    curves = {}
    for prob in PROBLEMS:
        for num_dims in (10, 30):
            for label, (method, options) in METHODS.items():
                history = run_case(prob, num_dims, method, options)
                final = history[:, -1]
                cases.append(dict(
                    problem=prob["name"], num_dims=num_dims, method=label,
                    median=float(np.median(final)), mean=float(np.mean(final)),
                    worst=float(np.max(final)), best=float(np.min(final)),
                ))
                curve = np.median(history, axis=0)
                curves[(prob["name"], num_dims, label)] = curve
                print(f"{prob['name']:18s} D={num_dims:2d} {label:14s} "
                      f"median {cases[-1]['median']:.3e}  worst {cases[-1]['worst']:.3e}",
                      flush=True)
    steps = np.unique(np.geomspace(1, NUM_ITERS, 60).astype(int)) - 1
    out = dict(
        command="python bench/example1.py",
        jax_version=jax.__version__,
        device=str(jax.devices()[0]),
        platform=platform.platform(),
        dtype="float64",
        num_seeds=NUM_SEEDS,
        num_particles=NUM_PARTICLES,
        num_iters=NUM_ITERS,
        boxes={"Sphere": [-100.0, 100.0], "Rastrigin": [-5.12, 5.12]},
        shift="o ~ U(-0.8 b, 0.8 b)^D per seed, b = box half-width",
        rotation="R from the QR decomposition of a fixed Gaussian matrix",
        error="best objective found minus the optimum value 0",
        defaults="PSO w 0.9->0.4, c1 = c2 = 2, vmax 0.2 box; QPSO/IQPSO alpha 1.0->0.5; "
        "IQPSO selection_fraction 0.1, ip_strength 0.25",
        cases=cases,
        curves=[dict(problem=p, num_dims=d, method=m, iteration=(steps + 1).tolist(),
                     median_error=c[steps].tolist()) for (p, d, m), c in curves.items()],
        wall_seconds=time.perf_counter() - start,
    )
    (RESULTS / "example1.json").write_text(json.dumps(out, indent=1))
    plot(curves)


def plot(curves):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(PROBLEMS), figsize=(4 * len(PROBLEMS), 7), sharex=True)
    for col, prob in enumerate(PROBLEMS):
        for row, num_dims in enumerate((10, 30)):
            ax = axes[row, col]
            for label in METHODS:
                curve = np.maximum(curves[(prob["name"], num_dims, label)], 1e-300)
                ax.semilogy(np.arange(1, NUM_ITERS + 1), curve, label=label)
            ax.set_title(f"{prob['name']}, D = {num_dims}")
            ax.set_xlabel("iteration")
            ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].set_ylabel("median best error (20 seeds)")
    axes[1, 0].set_ylabel("median best error (20 seeds)")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(RESULTS / "example1_convergence.png", dpi=80)


if __name__ == "__main__":
    main()
