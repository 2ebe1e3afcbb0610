"""`jaxqpso path`: a sampled multi-joint path from a .csv file, planned or retimed.

Records are numbered as a user counts: `segment` 1..K between the samples, `joint` 1..J in the
file's column order, and the id `<segment>:<joint column>`.
"""

from __future__ import annotations

import time

from jaxqpso.cli._common import (
    EXIT_INFEASIBLE,
    EXIT_OK,
    PLAN_FIELDS,
    UserError,
    add_planner_arguments,
    limit_values,
    output_path,
    planner_options,
    positive_float,
    refuse_swarm_options,
    setup_jax,
)


def register(sub) -> None:
    path = sub.add_parser(
        "path",
        help="plan a sampled multi-joint path from a .csv file",
        description="Plan a sampled multi-joint path: a CSV file with a `t` column and one "
        "column per joint (optional v_<joint> and a_<joint> columns give known velocities and "
        "accelerations at the samples).",
    )
    path.add_argument("path", help="input .csv file")
    path.add_argument(
        "-o", "--output", required=True,
        help="output plan, .json or .csv: one record per segment and joint with its via states, "
        "duration, limits and plan (readable again as a segment file)",
    )  # fmt: skip
    path.add_argument(
        "--vmax", type=limit_values, help="velocity limit, one value or one per joint"
    )
    path.add_argument("--amax", type=limit_values, help="acceleration limit")
    path.add_argument("--jmax", type=limit_values, help="jerk limit")
    path.add_argument("--rate", type=positive_float, help="sampling rate in Hz for --samples")
    path.add_argument(
        "--jerk-continuous", action="store_true",
        help="make the path C3: one jerk at every via from both sides (exact solver, degree >= 6)",
    )  # fmt: skip
    path.add_argument(
        "--retime", action="store_true",
        help="choose the via times (from rest to rest, as fast as the limits allow) instead of "
        "the t column; a file without a t column is always retimed",
    )  # fmt: skip
    path.add_argument(
        "-s", "--samples", metavar="SAMPLES.csv", help="write the planned path sampled at --rate"
    )
    path.add_argument(
        "--fail-infeasible", action="store_true",
        help="exit with status 1 if any segment is infeasible",
    )  # fmt: skip
    add_planner_arguments(path)
    path.set_defaults(func=run)


def _sample_times(t0: float, t1: float, rate: float):
    import numpy as np

    # Multiples of 1/rate from t0, and t1 itself when the span is not a whole number of steps.
    count = int(np.floor((t1 - t0) * rate * (1 + 1e-12))) + 1
    t = t0 + np.arange(count) / rate
    if t1 - t[-1] > 1e-9 * (t1 - t0):
        t = np.append(t, t1)
    return t


def run(args) -> int:
    output_path(args.output, (".json", ".csv"), "the path plan")
    if args.samples is not None:
        output_path(args.samples, (".csv",), "samples")
        if args.rate is None:
            raise UserError("--samples needs --rate HZ")
    missing = [f"--{k}" for k in ("vmax", "amax", "jmax") if getattr(args, k) is None]
    if missing:
        raise UserError(f"the path's limits are needed: {', '.join(missing)}")
    setup_jax(args)
    import jax
    import numpy as np

    from jaxqpso._io import read_path, write_plans, write_samples
    from jaxqpso._validate import InvalidInputError

    data = read_path(args.path, need_times=False)
    retime = args.retime or data.times is None
    from jaxqpso import plan_path, sample_path
    names = data.names
    limits = {}
    for k in ("vmax", "amax", "jmax"):
        value = np.asarray(getattr(args, k))
        limits[k] = value[0] if value.shape == (1,) else value
        if value.shape not in ((1,), (len(names),)):
            raise UserError(
                f"--{k}: expected one value or {len(names)} (one per joint: {', '.join(names)}), "
                f"got {value.shape[0]}"
            )
    start = time.perf_counter()
    if retime:
        refuse_swarm_options(args, "retiming plans")
        if data.velocities is not None or data.accelerations is not None:
            raise UserError(
                "a retimed path takes its via velocities and accelerations from the new times: "
                "drop the v_/a_ columns or the --retime flag"
            )
    try:
        if retime:
            import jaxqpso

            degree = {k: v for k, v in planner_options(args).items() if k == "degree"}
            result = jaxqpso.retime_path(
                data.positions, key=jax.random.key(args.seed), **limits, **degree
            )
            plan = result.plan
            data = data._replace(times=np.asarray(plan.times))
        else:
            options = planner_options(args)
            if args.jerk_continuous:
                refuse_swarm_options(args, "--jerk-continuous plans")
                options.update(jerk_continuous=True, solver="exact")
            plan = plan_path(
                data.times,
                data.positions,
                velocities=data.velocities,
                accelerations=data.accelerations,
                key=jax.random.key(args.seed),
                **limits,
                **options,
            )
        jax.block_until_ready(plan)
    except InvalidInputError as err:
        if err.field in limits:
            raise UserError(f"--{err.field}: {err.reason}") from None
        from jaxqpso._path import PathError

        if isinstance(err, PathError):
            # In the file's terms: the joint's column and the sample's time, where the value
            # came from, and what to do.
            name = names[err.joint]
            hint = (
                f"raise --{err.limit} for {name} or slow the path near t = {err.time:.6g} "
                "(longer times between samples)"
                if err.source != "given"
                else f"raise --{err.limit} for {name} or change that sample's "
                f"{'v_' if err.quantity == 'velocity' else 'a_'}{name}"
            )
            raise UserError(
                f"{args.path}, column {name}, t = {err.time:.6g}: the {err.quantity} "
                f"{err.source}, |{err.quantity[0]}| = {err.value}, exceeds {err.limit} = "
                f"{err.limit_value}; {hint}"
            ) from None
        raise
    except ValueError as err:
        if retime:
            raise UserError(str(err)) from None
        raise
    elapsed = time.perf_counter() - start
    num_segments, num_joints = np.shape(plan.feasible)
    feasible = np.asarray(plan.feasible)
    k_index, j_index = np.meshgrid(np.arange(num_segments), np.arange(num_joints), indexing="ij")
    # Numbered from 1, as a user counts segments and joints (the Python API counts from 0).
    ids = [f"{k + 1}:{names[j]}" for k, j in zip(k_index.ravel(), j_index.ravel(), strict=True)]
    fields = {
        "segment": k_index.ravel() + 1,
        "joint": j_index.ravel() + 1,
        "t0": np.repeat(np.asarray(plan.times)[:-1], num_joints),
    }
    for name in plan.problems._fields:
        fields[name] = np.asarray(getattr(plan.problems, name)).ravel()
    # The per-limit peaks and violations of the path's segments: its own certificate.
    import jaxqpso

    cert = jaxqpso.certify(plan.problems, plan.coeffs)
    for name in PLAN_FIELDS:
        value = np.asarray(getattr(plan, name) if name in plan._fields else getattr(cert, name))
        fields[name] = value.reshape(num_segments * num_joints, *value.shape[2:])
    write_plans(args.output, ids, fields)
    if retime:
        print(f"retimed the path: {float(data.times[-1] - data.times[0]):.6g} s from rest to rest")
    print(
        f"planned {num_segments} segments x {num_joints} joints in {elapsed:.1f} s (including "
        f"compilation): {int(feasible.sum())} of {feasible.size} feasible; wrote {args.output}"
    )
    if args.samples is not None:
        t = _sample_times(float(data.times[0]), float(data.times[-1]), args.rate)
        p, v, a, j = (np.asarray(x) for x in sample_path(plan, t))
        write_samples(args.samples, t, names, {"": p, "v_": v, "a_": a, "j_": j})
        print(f"wrote {len(t)} samples at {args.rate:g} Hz to {args.samples}")
    if args.fail_infeasible and not feasible.all():
        return EXIT_INFEASIBLE
    return EXIT_OK


