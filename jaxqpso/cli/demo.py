"""`jaxqpso demo`: the paper's Table 1 segment over a sweep of durations (Example 2) and the
parallel-robot example (Example 3), with a summary and figures."""

from __future__ import annotations

import os
import time

from jaxqpso.cli._common import (
    EXIT_OK,
    PLAN_FIELDS,
    add_planner_arguments,
    add_units_argument,
    planner_options,
    setup_jax,
)
from jaxqpso.cli._plot import VIOLATIONS, Panel, matplotlib_pyplot, plot_segments

# The paper's Table 1 segment (Example 2); the duration is not given, see README.
TABLE1 = dict(
    p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0,
    duration=6.0, vmax=800.0, amax=400.0, jmax=200.0,
)  # fmt: skip


DEMO_PARTS = ("table1", "robot")
DEMO_DURATIONS = (6.0, 5.5, 7.0, 8.0)
ROBOT_SAMPLES = 40
ROBOT_LIMIT_MARGIN = 1.25


def run(args) -> int:
    setup_jax(args)
    os.makedirs(args.out, exist_ok=True)
    if "table1" in args.parts:
        _demo_table1(args)
    if "robot" in args.parts:
        _demo_robot(args)
    return EXIT_OK


def _demo_table1(args) -> None:
    """The paper's Table 1 segment (Example 2) at T = 6 and three other durations."""
    import jax
    import numpy as np

    import jaxqpso
    from jaxqpso._io import write_plans

    durations = np.asarray(DEMO_DURATIONS)
    problem = jaxqpso.SegmentProblem(**{**TABLE1, "duration": durations})
    options = planner_options(args)
    start = time.perf_counter()
    plan = jaxqpso.plan_segments(problem, key=jax.random.key(args.seed), **options)
    jax.block_until_ready(plan)
    elapsed = time.perf_counter() - start
    flat = problem.broadcast()
    quintic = np.asarray(jaxqpso.quintic_coeffs(flat))
    # The quintic has no free coefficient: check it densely (2001 samples per segment).
    t = np.linspace(0.0, 1.0, 2001)[None, :] * durations[:, None]
    _, v, a, j = (np.abs(np.asarray(x)) for x in jaxqpso.evaluate(flat, quintic, t))
    q_peak = a.max(axis=1)
    limits = [TABLE1["vmax"], TABLE1["amax"], TABLE1["jmax"]]
    q_ratio = np.stack([x.max(1) / lim for x, lim in zip((v, a, j), limits, strict=True)], axis=1)
    print("Table 1 segment (paper, Example 2): p 100 -> -800, v 300 -> -50, a -350 -> 0,")
    print("limits vmax 800, amax 400, jmax 200; T = 6 is the reference (the paper gives none).")
    print(f"planned in {elapsed:.1f} s including compilation")
    print("     T | quintic peak |a|  limits      | jaxqpso peak |a|  feasible  max violation")
    for i, duration in enumerate(durations):
        worst = q_ratio[i].max()
        q_ok = (
            "ok" if worst <= 1.0 else f"{['v', 'a', 'jerk'][q_ratio[i].argmax()]} +{worst - 1:.0%}"
        )
        print(
            f"  {duration:4.1f} | {q_peak[i]:16.1f}  {q_ok:<11} | "
            f"{float(plan.peak_acceleration[i]):16.1f}  {str(bool(plan.feasible[i])):<8}  "
            f"{float(plan.max_violation[i]):.3g}"
        )
    print("  (peak |a| cannot be below |a0| = 350; the time-optimal duration is about 5.24)")
    out = os.path.join(args.out, "table1_plans.json")
    ids = [f"T={d:g}" for d in durations]
    write_plans(out, ids, {k: np.asarray(getattr(plan, k)) for k in PLAN_FIELDS})
    print(f"wrote {out}")
    if not args.no_plots:
        # The whole sweep, shortest first: the quintic (no free coefficient) against the plan.
        panels = []
        for i in np.argsort(durations):
            one = jaxqpso.SegmentProblem(*(np.asarray(f)[i] for f in flat))
            violations = {k: float(np.asarray(getattr(plan, k))[i]) for k in VIOLATIONS[1:]}
            curves = [("quintic", quintic[i]), ("jaxqpso", np.asarray(plan.coeffs)[i])]
            panels.append(Panel(f"T = {durations[i]:g} s", one, curves, violations))
        plot_segments(
            os.path.join(args.out, "table1.png"),
            panels,
            units=args.units,
            title="Table 1 segment (paper, Example 2) over the demo's durations",
        )


def _demo_robot(args) -> None:
    """The parallel-robot example (paper, Example 3) on the 6-UPS Stewart platform."""
    import jax
    import numpy as np

    import jaxqpso
    from jaxqpso import plan_path, sample_path

    robot, motion = jaxqpso.stewart_platform(), jaxqpso.helix_motion()
    duration = float(motion.duration)
    times = np.linspace(0.0, duration, ROBOT_SAMPLES + 1)
    lengths, vel, acc, _ = (np.asarray(x) for x in jaxqpso.helix_limb_motion(robot, motion, times))
    dense = np.linspace(0.0, duration, 1001)
    exact = [np.asarray(x) for x in jaxqpso.helix_limb_motion(robot, motion, dense)]
    # The paper does not give the limb limits: take the exact limb motion's peaks plus a margin.
    limits = {
        k: ROBOT_LIMIT_MARGIN * np.abs(x).max(axis=0)
        for k, x in zip(("vmax", "amax", "jmax"), exact[1:], strict=True)
    }
    start = time.perf_counter()
    plan = plan_path(
        times,
        lengths,
        velocities=vel,
        accelerations=acc,
        key=jax.random.fold_in(jax.random.key(args.seed), 1),
        **limits,
        **planner_options(args),
    )
    p, v, a, _ = (np.asarray(x) for x in sample_path(plan, dense))
    elapsed = time.perf_counter() - start
    limb_error = np.abs(p - exact[0]).max()
    fk = jaxqpso.stewart_fk(robot, p)
    position_error, angle_error = (
        np.asarray(x) for x in jaxqpso.pose_error(fk.pose, jaxqpso.helix_pose(motion, dense))
    )
    feasible = np.asarray(plan.feasible)
    print(
        "Parallel robot (paper, Example 3, on a 6-UPS Stewart platform: the paper's 4SPRR-SPR "
        "geometry is not published):"
    )
    print(
        f"  helix target, {ROBOT_SAMPLES} segments x 6 limbs planned in {elapsed:.1f} s "
        f"(including compilation), {int(feasible.sum())} of {feasible.size} feasible "
        f"(limits {ROBOT_LIMIT_MARGIN:g} x the exact limb peaks)"
    )
    print(
        f"  max limb-length error {limb_error:.3g} mm, max pose error {position_error.max():.3g}"
        f" mm and {angle_error.max():.3g} rad (forward kinematics of the planned limbs, "
        f"{int(np.asarray(fk.converged).sum())} of {dense.size} converged)"
    )
    if args.no_plots:
        return
    plt = matplotlib_pyplot()
    if plt is None:
        return
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.0), sharex=True)
    for i in range(6):
        colour = f"C{i}"
        axes[0].plot(dense, p[:, i] - exact[0][:, i], lw=0.9, color=colour, label=f"limb {i + 1}")
        axes[1].plot(dense, a[:, i], lw=0.9, color=colour)
        axes[1].plot(dense, exact[2][:, i], ":", color="k", lw=0.6,
                     label="exact limb motion (helix)" if i == 0 else None)  # fmt: skip
    axes[0].set_title(
        f"Example 3: {ROBOT_SAMPLES} segments x 6 limbs, {int(feasible.sum())} of "
        f"{feasible.size} feasible"
    )
    axes[0].set_ylabel("limb length error (mm)")
    axes[0].legend(ncol=3, fontsize="small")
    axes[1].set_ylabel("limb acceleration (mm/s²)")
    axes[1].legend(fontsize="small", loc="best")
    axes[2].semilogy(dense, np.maximum(position_error, 1e-12), label="position (mm)")
    axes[2].semilogy(dense, np.maximum(angle_error, 1e-15), label="orientation (rad)")
    axes[2].set_ylabel("platform pose error")
    axes[2].legend(fontsize="small")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = os.path.join(args.out, "robot.png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")


def register(sub) -> None:
    demo = sub.add_parser(
        "demo",
        help="plan the paper's Table 1 segment and the parallel-robot example",
        description="Plan the paper's Table 1 segment (p0=100, v0=300, a0=-350, p1=-800, "
        "v1=-50, a1=0, T=6, vmax=800, amax=400, jmax=200) and the parallel-robot example, "
        "print a summary and write figures (with matplotlib).",
    )
    demo.add_argument("--out", default="jaxqpso-demo", help="output folder (default jaxqpso-demo)")
    demo.add_argument("--no-plots", action="store_true", help="do not draw figures")
    demo.add_argument(
        "--parts", nargs="+", choices=DEMO_PARTS, default=list(DEMO_PARTS),
        help="which examples to run (default both)",
    )  # fmt: skip
    add_units_argument(demo)
    add_planner_arguments(demo)
    demo.set_defaults(func=run)
