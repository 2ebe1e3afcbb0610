"""Example 3 of the paper (Section 4.2) on a 6-UPS Stewart-Gough platform.

The paper's 4SPRR-SPR robot has no published geometry; a fully specified hexapod with prismatic
driving limbs stands in for it (`jaxqpso.stewart_platform`: base radius 500 mm, platform radius
300 mm, home height 600 mm). Pipeline, in float64:

1. target motion of the platform: a helix of radius 50 mm, 2 turns, rising 100 mm in 10 s with
   roll/pitch/yaw oscillations of 1.7/1.7/2.9 degrees, at rest at both ends
   (`jaxqpso.helix_motion`);
2. K + 1 equally spaced samples, inverse kinematics to the six limb lengths, and the exact limb
   velocities and accelerations by `jax.jvp` (`jaxqpso.helix_limb_motion`);
3. all K x 6 limb segments planned in one call (`jaxqpso.plan_path`), limits
   vmax = 150 mm/s, amax = 300 mm/s^2, jmax = 800 mm/s^3;
4. measurement at dense times against the exact limb lengths of the target motion (not a
   smoothing spline of the samples), and through forward kinematics (`jaxqpso.stewart_fk`)
   against the exact platform pose: position error (mm) and orientation error (rad).

Runs the convergence study (error against K) for the minimum-peak plan (tracking = 0, the
paper's objective) and for the tracking plan (tracking = 1), and the blend sweep at K = 40.
Writes bench/results/example3.json, example3.md and example3_convergence.png.

    python bench/example3.py [--quick]
"""

from __future__ import annotations

import argparse
import inspect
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
LIMITS = {"vmax": 150.0, "amax": 300.0, "jmax": 800.0}
DURATION = 10.0
NUM_DENSE = 4001


def case(robot, motion, num_segments: int, tracking: float, seed: int = 0) -> dict:
    """Plan the helix with K = num_segments and measure every error; returns a flat record."""
    times = jnp.linspace(0.0, DURATION, num_segments + 1)
    lengths, vel, acc, _ = jaxqpso.helix_limb_motion(robot, motion, times)

    def target(t):
        return jaxqpso.helix_limb_motion(robot, motion, t)[0]

    def plan(key):
        return jaxqpso.plan_path(
            times,
            lengths,
            velocities=vel,
            accelerations=acc,
            key=key,
            target=target if tracking > 0 else None,
            tracking=tracking,
            **LIMITS,
        )

    start = time.perf_counter()
    first = jax.block_until_ready(plan(jax.random.key(seed + 1)))
    first_s = time.perf_counter() - start
    start = time.perf_counter()
    result = jax.block_until_ready(plan(jax.random.key(seed)))
    run_s = time.perf_counter() - start
    del first

    dense = jnp.linspace(0.0, DURATION, NUM_DENSE)
    exact_lengths = target(dense)
    exact_pose = jaxqpso.helix_pose(motion, dense)
    p, v, a, j = jaxqpso.sample_path(result, dense)
    fk = jaxqpso.stewart_fk(robot, p)
    position, orientation = jaxqpso.pose_error(fk.pose, exact_pose)
    _, _, exact_acc, exact_jerk = jaxqpso.helix_limb_motion(robot, motion, dense)
    return {
        "num_segments": num_segments,
        "num_samples": num_segments + 1,
        "tracking": tracking,
        "limb_error_mm": float(jnp.max(jnp.abs(p - exact_lengths))),
        "position_error_mm": float(jnp.max(position)),
        "orientation_error_rad": float(jnp.max(orientation)),
        "fk_converged": bool(jnp.all(fk.converged)),
        "fk_max_residual_mm": float(jnp.max(fk.residual)),
        "feasible": bool(jnp.all(result.feasible)),
        "max_violation": float(jnp.max(result.max_violation)),
        "max_abs_velocity": float(jnp.max(jnp.abs(v))),
        "max_abs_acceleration": float(jnp.max(jnp.abs(a))),
        "max_abs_jerk": float(jnp.max(jnp.abs(j))),
        "target_max_abs_acceleration": float(jnp.max(jnp.abs(exact_acc))),
        "target_max_abs_jerk": float(jnp.max(jnp.abs(exact_jerk))),
        "mean_segment_peak_acceleration": float(jnp.mean(result.peak_acceleration)),
        "segment_peak_acceleration": np.asarray(result.peak_acceleration).tolist(),
        "first_call_s": first_s,
        "run_s": run_s,
    }


def observed_orders(records: list[dict], field: str) -> list[float]:
    ks = np.asarray([r["num_segments"] for r in records], float)
    err = np.asarray([r[field] for r in records])
    return (np.log(err[:-1] / err[1:]) / np.log(ks[1:] / ks[:-1])).tolist()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer sample counts")
    args = parser.parse_args()
    robot, motion = jaxqpso.stewart_platform(), jaxqpso.helix_motion()
    counts = [10, 20, 40] if args.quick else [10, 20, 40, 80, 160, 320]
    blends = [0.0, 0.5, 1.0] if args.quick else [0.0, 0.25, 0.5, 0.75, 0.9, 1.0]
    convergence = {}
    for tracking in (0.0, 1.0):
        rows = []
        for k in counts:
            rec = case(robot, motion, k, tracking)
            print(
                f"tracking={tracking} K={k:4d}: limb {rec['limb_error_mm']:.3e} mm, "
                f"position {rec['position_error_mm']:.3e} mm, "
                f"orientation {rec['orientation_error_rad']:.3e} rad, "
                f"feasible {rec['feasible']}, run {rec['run_s']:.2f} s",
                flush=True,
            )
            rows.append(rec)
        convergence[str(tracking)] = {
            "records": rows,
            "order_limb": observed_orders(rows, "limb_error_mm"),
            "order_position": observed_orders(rows, "position_error_mm"),
        }
    blend_k = 40
    blend = []
    for w in blends:
        rec = case(robot, motion, blend_k, w)
        print(
            f"K={blend_k} tracking={w}: limb {rec['limb_error_mm']:.3e} mm, mean segment peak "
            f"{rec['mean_segment_peak_acceleration']:.4f}, max jerk {rec['max_abs_jerk']:.1f}",
            flush=True,
        )
        blend.append(rec)
    dense_peak0 = np.asarray(blend[0]["segment_peak_acceleration"])
    for rec in blend:
        ratio = np.asarray(rec["segment_peak_acceleration"]) / dense_peak0
        rec["segment_peak_increase_median"] = float(np.median(ratio) - 1)
        rec["segment_peak_increase_max"] = float(np.max(ratio) - 1)
    # What tracking costs at each K: the increase of every segment's peak |a| over the
    # minimum-peak plan of the same samples.
    for rec0, rec1 in zip(
        convergence["0.0"]["records"], convergence["1.0"]["records"], strict=True
    ):
        ratio = np.asarray(rec1["segment_peak_acceleration"]) / np.asarray(
            rec0["segment_peak_acceleration"]
        )
        rec1["segment_peak_increase_median"] = float(np.median(ratio) - 1)
        rec1["segment_peak_increase_max"] = float(np.max(ratio) - 1)
    for group in [*(c["records"] for c in convergence.values()), blend]:
        for rec in group:
            rec.pop("segment_peak_acceleration")

    meta = {
        "robot": "6-UPS Stewart-Gough platform standing in for the paper's 4SPRR-SPR",
        "geometry": {
            "base_radius_mm": 500.0,
            "platform_radius_mm": 300.0,
            "home_height_mm": 600.0,
            "base_half_angle_deg": 15.0,
            "platform_half_angle_deg": 10.0,
        },
        "motion": {
            "radius_mm": 50.0,
            "turns": 2,
            "rise_mm": 100.0,
            "duration_s": DURATION,
            "amplitude_rad": [0.03, 0.03, 0.05],
            "time_law": "quintic 10u^3-15u^4+6u^5 (rest to rest)",
        },
        "limits": LIMITS,
        "dense_times": NUM_DENSE,
        "planner": {
            name: param.default
            for name, param in inspect.signature(jaxqpso.plan_segments).parameters.items()
            if name
            in ("degree", "num_particles", "num_iters", "subdivisions", "method", "tie_break")
        },
        "dtype": "float64",
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "jaxlib": jax.lib.__version__ if hasattr(jax.lib, "__version__") else None,
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    out = {
        "meta": meta,
        "convergence": convergence,
        "blend": {"num_segments": blend_k, "records": blend},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (RESULTS / f"example3{suffix}.json").write_text(json.dumps(out, indent=1))
    (RESULTS / f"example3{suffix}.md").write_text(table(out))
    plot(out, RESULTS / f"example3{suffix}_convergence.png")
    print(table(out))


def table(out: dict) -> str:
    lines = [
        "| plan | samples K+1 | limb error (mm) | position error (mm) | orientation error (rad) "
        "| feasible | max jerk (mm/s^3) | max segment peak increase | run (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    names = {"0.0": "min-peak (tracking 0)", "1.0": "tracking 1"}
    for key, conv in out["convergence"].items():
        for r in conv["records"]:
            inc = (
                f"{100 * r['segment_peak_increase_max']:.2f} %"
                if "segment_peak_increase_max" in r
                else "-"
            )
            lines.append(
                f"| {names[key]} | {r['num_samples']} | {r['limb_error_mm']:.2e} | "
                f"{r['position_error_mm']:.2e} | {r['orientation_error_rad']:.2e} | "
                f"{r['feasible']} | {r['max_abs_jerk']:.0f} | {inc} | {r['run_s']:.2f} |"
            )
    lines.append("")
    lines.append(
        f"| tracking w (K = {out['blend']['num_segments']}) | limb error (mm) "
        "| mean segment peak (mm/s^2) | median / max segment peak increase | max jerk (mm/s^3) |"
    )
    lines.append("|---|---|---|---|---|")
    for r in out["blend"]["records"]:
        lines.append(
            f"| {r['tracking']} | {r['limb_error_mm']:.2e} | "
            f"{r['mean_segment_peak_acceleration']:.3f} | "
            f"{100 * r['segment_peak_increase_median']:.2f} % / "
            f"{100 * r['segment_peak_increase_max']:.2f} % | {r['max_abs_jerk']:.0f} |"
        )
    lines.append("")
    for key, conv in out["convergence"].items():
        lines.append(
            f"Observed order ({names[key]}), limb error, between consecutive K: "
            + ", ".join(f"{o:.2f}" for o in conv["order_limb"])
        )
    return "\n".join(lines) + "\n"


def plot(out: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    styles = {"0.0": ("min-peak (tracking 0)", "C0"), "1.0": ("tracking 1", "C3")}
    for key, conv in out["convergence"].items():
        label, color = styles[key]
        ks = [r["num_segments"] for r in conv["records"]]
        ax.loglog(
            ks,
            [r["limb_error_mm"] for r in conv["records"]],
            "o-",
            color=color,
            label=f"{label}: limb length",
        )
        ax.loglog(
            ks,
            [r["position_error_mm"] for r in conv["records"]],
            "s--",
            color=color,
            label=f"{label}: platform position",
        )
    ax.axhline(1e-4, color="k", lw=0.8, ls=":", label="1e-4 mm")
    ax.set_xlabel("number of segments K (samples K + 1 over 10 s)")
    ax.set_ylabel("max error over 4001 dense times (mm)")
    ax.set_title("Stewart platform helix: planned vs exact target motion")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
