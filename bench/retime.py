"""Retimed CP paths (`retime_path`) against TOPP-RA on the same sampled paths.

Paths: the Example 3 helix (the six limb lengths of the 6-UPS platform at 21 equally spaced
samples of its 10 s motion; vmax = 150 mm/s, amax = 300 mm/s^2, jmax = 800 mm/s^3), and a
synthetic 6-joint path of 21 samples (limits 1, 2, 10). Both start and end at rest.

* ours: `retime_path` (8 iterations, degree 10, float64): total time, every segment certified
  (velocity, acceleration and jerk, continuous time), and the path's jerk against the limit;
* TOPP-RA (`toppra`, a bench extra): the time-optimal parametrisation of the cubic spline
  through the same samples (path parameter at the sample indices) with the same velocity and
  acceleration limits (TOPP-RA has no jerk limit), 1,000 grid points, constant-acceleration
  parametrisation; its total time and its largest |jerk| (finite differences of its
  acceleration sampled at 20 kHz) over the jerk limit; also its largest velocity and
  acceleration over their limits between the grid points.

Usage: python bench/retime.py
Writes bench/results/retime.json and retime.md.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def helix_path(samples=21):
    import jax.numpy as jnp

    from jaxqpso import helix_limb_motion, helix_motion, stewart_platform

    robot, motion = stewart_platform(), helix_motion()
    t = jnp.linspace(0.0, float(motion.duration), samples)
    lengths = helix_limb_motion(robot, motion, t)[0]
    return np.asarray(lengths, np.float64), (150.0, 300.0, 800.0)


def synthetic_path(samples=21):
    s = np.linspace(0, 1, samples)
    q = np.stack(
        [0.5 * np.sin(2 * np.pi * s), s**2, np.cos(3 * s), 0.3 * s, 0.2 * np.sin(5 * s), -s],
        axis=1,
    )
    return q, (1.0, 2.0, 10.0)


def ours(q, limits):
    import jax

    from jaxqpso import evaluate, retime_path

    start = time.perf_counter()
    res = retime_path(q, vmax=limits[0], amax=limits[1], jmax=limits[2], key=jax.random.key(0))
    elapsed = time.perf_counter() - start
    plan = res.plan
    tau = np.linspace(0.0, 1.0, 2001)
    jerk = 0.0
    for k in range(q.shape[0] - 1):
        prob = jax.tree_util.tree_map(lambda x, k=k: x[k], plan.problems)
        t = tau * float(plan.times[k + 1] - plan.times[k])
        out = evaluate(prob, plan.coeffs[k], np.broadcast_to(t, (q.shape[1], t.size)))
        jerk = max(jerk, float(np.max(np.abs(np.asarray(out[3]))) / limits[2]))
    return {
        "total_time": float(res.times[-1] - res.times[0]),
        "all_certified": bool(np.all(plan.feasible)),
        "candidates": res.candidates,
        "iterations": res.iterations,
        "max_jerk_over_limit": jerk,
        "wall_s": elapsed,
    }


def toppra_time(q, limits):
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("WARNING")
    s = np.linspace(0.0, 1.0, q.shape[0])
    path = ta.SplineInterpolator(s, q, bc_type="clamped")
    dof = q.shape[1]
    vlim = np.tile([[-limits[0], limits[0]]], (dof, 1))
    alim = np.tile([[-limits[1], limits[1]]], (dof, 1))
    inst = algo.TOPPRA(
        [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)],
        path,
        gridpoints=np.linspace(0.0, 1.0, 1001),
        parametrizer="ParametrizeConstAccel",
    )
    traj = inst.compute_trajectory(0.0, 0.0)
    total = float(traj.duration)
    t = np.linspace(0.0, total, int(total * 20000) + 1)
    vel, acc = traj(t, 1), traj(t, 2)
    jerk = np.diff(acc, axis=0) / np.diff(t)[:, None]
    return {
        "total_time": total,
        "max_jerk_over_limit": float(np.max(np.abs(jerk)) / limits[2]),
        "max_velocity_over_limit": float(np.max(np.abs(vel)) / limits[0]),
        "max_acceleration_over_limit": float(np.max(np.abs(acc)) / limits[1]),
    }


def main():
    import jax

    jax.config.update("jax_enable_x64", True)
    import toppra

    out = {
        "command": "python bench/retime.py",
        "device": f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}",
        "versions": {
            "jax": jax.__version__,
            "python": platform.python_version(),
            "toppra": getattr(toppra, "__version__", "0.6.10"),
        },
        "dtype": "float64",
        "paths": {},
    }
    for name, (q, limits) in (("helix (Example 3)", helix_path()), ("synthetic", synthetic_path())):
        out["paths"][name] = {
            "samples": q.shape[0],
            "joints": q.shape[1],
            "limits": limits,
            "ours": ours(q, limits),
            "toppra": toppra_time(q, limits),
        }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "retime.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [
        "# Retimed paths against TOPP-RA",
        "",
        f"`{out['command']}`; {out['device']}; jax {out['versions']['jax']}; float64.",
        "",
        "| path | ours: total s | certified | ours: max jerk / jmax | TOPP-RA: total s | "
        "TOPP-RA: max jerk / jmax | TOPP-RA: max v / vmax, a / amax |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in out["paths"].items():
        o, t = r["ours"], r["toppra"]
        lines.append(
            f"| {name} | {o['total_time']:.3f} | {o['all_certified']} | "
            f"{o['max_jerk_over_limit']:.3f} | {t['total_time']:.3f} | "
            f"{t['max_jerk_over_limit']:.1f} | {t['max_velocity_over_limit']:.4f}, "
            f"{t['max_acceleration_over_limit']:.4f} |"
        )
    lines.append("")
    (RESULTS / "retime.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
