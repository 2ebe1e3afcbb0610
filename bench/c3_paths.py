"""What jerk continuity costs: C2 paths (the default) against C3 (`jerk_continuous=True`).

Paths, each planned both ways with the exact solver in float64 at degree 10:

* the Example 3 helix: the six limb lengths of the 6-UPS platform at 41 equally spaced samples of
  its 10 s motion with the exact limb velocities and accelerations as via states (as in
  Example 3), vmax = 150 mm/s, amax = 300 mm/s^2, jmax = 800 mm/s^3;
* a synthetic 6-joint path of 21 samples, 0.8 s apart, from rest to rest (clamped spline via
  states), limits 1, 2, 10.

Reported per path: segments certified; the largest jump of the jerk at a via, over the path's
peak jerk (C2: the jump the default leaves; C3: rounding); the peak |a| of the whole path and
the median over segments of peak |a| (C3 / C2).

Usage: python bench/c3_paths.py
Writes bench/results/c3_paths.json and c3_paths.md.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np

# JAXQPSO_BENCH_RESULTS (set by `jaxqpso bench --out`) redirects the results.
RESULTS = Path(os.environ.get("JAXQPSO_BENCH_RESULTS") or Path(__file__).parent / "results")


def _end_jerks(plan):
    import jax

    from jaxqpso import evaluate

    times = np.asarray(plan.times)
    out = []
    for k in range(len(times) - 1):
        prob = jax.tree_util.tree_map(lambda x, k=k: x[k], plan.problems)
        ends = np.tile([[0.0, times[k + 1] - times[k]]], (plan.coeffs.shape[1], 1))
        out.append(np.asarray(evaluate(prob, plan.coeffs[k], ends)[3]))
    return np.asarray(out)  # (K, J, 2)


def _report(c2, c3):
    from jaxqpso import certify

    out = {}
    for name, plan in (("c2", c2), ("c3", c3)):
        ends = _end_jerks(plan)
        peak_jerk = float(np.max(np.asarray(certify(plan.problems, plan.coeffs).peak_jerk)))
        out[name] = {
            "certified": int(np.sum(plan.feasible)),
            "segments": int(np.size(plan.feasible)),
            "via_jerk_jump_over_peak_jerk": float(
                np.max(np.abs(ends[1:, :, 0] - ends[:-1, :, 1])) / peak_jerk
            ),
            "peak_acceleration": float(np.max(plan.peak_acceleration)),
        }
    a2, a3 = np.asarray(c2.peak_acceleration), np.asarray(c3.peak_acceleration)
    out["peak_ratio"] = out["c3"]["peak_acceleration"] / out["c2"]["peak_acceleration"]
    out["segment_peak_ratio_median"] = float(np.median(a3 / a2))
    out["segment_peak_ratio_max"] = float(np.max(a3 / a2))
    return out


def main():
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxqpso import helix_limb_motion, helix_motion, plan_path, stewart_platform

    key = jax.random.key(0)
    paths = {}
    robot, motion = stewart_platform(), helix_motion()
    t = jnp.linspace(0.0, float(motion.duration), 41)
    lengths, vel, acc, _ = helix_limb_motion(robot, motion, t)
    kw = dict(vmax=150.0, amax=300.0, jmax=800.0, key=key, solver="exact",
              velocities=vel, accelerations=acc)  # fmt: skip
    paths["helix (Example 3), 40 segments x 6 limbs"] = _report(
        plan_path(t, lengths, **kw), plan_path(t, lengths, jerk_continuous=True, **kw)
    )
    s = np.linspace(0, 1, 21)
    q = np.stack(
        [0.5 * np.sin(2 * np.pi * s), s**2, np.cos(3 * s), 0.3 * s, 0.2 * np.sin(5 * s), -s],
        axis=1,
    )
    times = np.arange(21) * 0.8
    kw = dict(vmax=1.0, amax=2.0, jmax=10.0, key=key, solver="exact", bc="clamped",
              end_velocities=(0.0, 0.0))  # fmt: skip
    paths["synthetic, 20 segments x 6 joints"] = _report(
        plan_path(times, q, **kw), plan_path(times, q, jerk_continuous=True, **kw)
    )
    out = {
        "command": "python bench/c3_paths.py",
        "device": f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}",
        "versions": {"jax": jax.__version__, "python": platform.python_version()},
        "dtype": "float64",
        "degree": 10,
        "paths": paths,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "c3_paths.json").write_text(json.dumps(out, indent=2) + "\n")
    lines = [
        "# C2 against C3 paths",
        "",
        f"`{out['command']}`; {out['device']}; jax {out['versions']['jax']}; float64, degree 10.",
        "",
        "| path | certified C2, C3 | via jerk jump / peak jerk: C2, C3 | peak \\|a\\| C3 / C2 | "
        "per segment (median, max) |",
        "|---|---|---|---|---|",
    ]
    for name, r in paths.items():
        lines.append(
            f"| {name} | {r['c2']['certified']}/{r['c2']['segments']}, "
            f"{r['c3']['certified']}/{r['c3']['segments']} | "
            f"{r['c2']['via_jerk_jump_over_peak_jerk']:.3f}, "
            f"{r['c3']['via_jerk_jump_over_peak_jerk']:.1e} | {r['peak_ratio']:.4f} | "
            f"{r['segment_peak_ratio_median']:.4f}, {r['segment_peak_ratio_max']:.4f} |"
        )
    lines.append("")
    (RESULTS / "c3_paths.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
