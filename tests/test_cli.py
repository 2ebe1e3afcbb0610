"""The `jaxqpso` command line, end to end.

In a real process (`run`): the entry point (`python -m jaxqpso`), a plan whose output an
independent check confirms, exit statuses and one-line errors on bad files, and the user cache
(set up at process start). Subprocesses share one persistent JAX compilation cache (a temporary
folder of this session), so that the same planner compiled twice is compiled once.

Everything else goes through `cli.main` in this process (`call`): the same parsing, planning
and writing, without starting Python and JAX again for each command, and with the compiled
planners shared by the tests of this worker. Inputs are small and planned at the default
settings: the tile programmes are then those that the other test files compile too, and the
session's compilation cache compiles each once. These tests check the command line, not the
planner's optimality.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import jaxqpso
from jaxqpso import cli, reference
from jaxqpso._io import read_plans, read_segments
from jaxqpso._problem import FIELDS

HEADER = ",".join(FIELDS)
TABLE1 = "100,300,-350,-800,-50,0,6,800,400,200"


@pytest.fixture(scope="module")
def env():
    """The subprocesses' environment: this one, with the session's compilation cache and its
    settings (tests/conftest.py), so that what a subprocess compiles the in-process tests load,
    and the other way round."""
    return dict(os.environ, JAX_PLATFORMS="cpu")


def run(env, *args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "jaxqpso", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def call(capsys, *args):
    """`cli.main` on `args` in this process, as `run` reports it: exit status, stdout, stderr.

    The float64 setting is restored afterwards (a command may turn it on). The cache settings
    need no restoring: with JAX_COMPILATION_CACHE_DIR set (the suite's fixture sets it),
    `setup_jax` leaves the compilation cache and the exported-programme folder alone."""
    import jax

    capsys.readouterr()
    x64 = jax.config.jax_enable_x64
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    finally:
        jax.config.update("jax_enable_x64", x64)
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def segments_csv(path):
    """Ten segments: Table 1, a too-short Table 1 (T = 4, below the time-optimal 5.24, so no
    feasible trajectory exists), and eight small moves; with ids and an ignored column.

    Ten rows planned in one call and in chunks of 4 compile the same shapes as the path test
    (5 segments x 2 joints) and the demo (4 durations), which the compilation cache reuses."""
    rows = [
        f"table1,{TABLE1},x",
        "short,100,300,-350,-800,-50,0,4,800,400,200,x",
        "m1,0,0,0,1,0,0,2,2,3,10,x",
        "m2,-1,0.5,0,1,0,0,3,2,3,10,x",
        "m3,0.25,0,1,0,-0.5,0,2.5,2,3,10,x",
        "m4,5,-1,0,4,1,-0.5,3.5,2,3,10,x",
        "m5,0,0,0,-1,0,0,2,2,3,10,x",
        "m6,1,0,0,1,0,0,1,2,3,10,x",
        "m7,0,1,0,2,1,0,2,2,3,10,x",
        "m8,-2,0,-1,-1,0.5,1,2,2,3,10,x",
    ]
    path.write_text(f"id,{HEADER},note\n" + "\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def one_call(tmp_path_factory, env):
    """The ten segments planned in one call (the default chunk size), written as JSON."""
    folder = tmp_path_factory.mktemp("plan")
    src = segments_csv(folder / "segments.csv")
    result = run(env, "plan", src, "-o", folder / "one.json", "--seed", 3)
    return folder, src, result


def test_plan_writes_plans_that_an_independent_check_confirms(one_call):
    folder, src, result = one_call
    assert result.returncode == 0, result.stderr
    assert "planned 10 segments" in result.stdout and "9 feasible, 1 infeasible" in result.stdout
    ids, fields = read_plans(folder / "one.json")
    assert ids == ["table1", "short"] + [f"m{i}" for i in range(1, 9)]
    assert set(fields) == set(FIELDS) | set(cli.PLAN_FIELDS)
    problem, _ = read_segments(src)
    # Each record carries its problem (a plan file is a segment file again) and which limit
    # it breaks: some per-limit violation is > 0 exactly where the row is infeasible.
    for name in FIELDS:
        np.testing.assert_allclose(fields[name], getattr(problem, name), rtol=1e-6)
    per_limit = np.stack([fields[f"{k}_violation"] for k in ("velocity", "acceleration", "jerk")])
    assert np.array_equal(per_limit.max(axis=0) > 0, ~fields["feasible"])
    np.testing.assert_allclose(per_limit.max(axis=0), fields["max_violation"], rtol=1e-6)
    coeffs = fields["coeffs"]
    assert coeffs.shape == (10, 11)  # degree 10, the default
    # Independent float64 NumPy check by dense evaluation (jaxqpso.reference).
    check = reference.dense_check(problem, coeffs)
    assert np.all(check.boundary_error < 1e-4), check.boundary_error  # float32 plans
    feasible = fields["feasible"]
    assert not feasible[1], "T = 4 is below the time-optimal duration: nothing is feasible"
    assert fields["max_violation"][1] > 0
    # feasible=True certifies the limits for all t (hull bound); dense sampling must agree to
    # float32 rounding.
    assert np.all(check.max_violation[feasible] <= 1e-5), check.max_violation
    np.testing.assert_allclose(
        fields["peak_acceleration"], check.peak_acceleration, rtol=1e-4, atol=1e-6
    )


def test_plan_in_chunks_equals_one_call(one_call, capsys):
    folder, src, _ = one_call
    # Chunks of 4: two full chunks and a padded one; CSV output; a figure of two rows.
    chunked = call(
        capsys, "plan", src, "-o", folder / "chunked.csv", "--seed", 3, "--chunk-size", 4,
        "--plot", folder / "rows.svg", "--rows", "1,2", "--units", "rad",
    )  # fmt: skip
    assert chunked.returncode == 0, chunked.stderr
    assert "planning |" in chunked.stderr  # the progress bar
    # Rows are numbered from 1, as in error messages; the figure's text is searchable in SVG:
    # ids and row numbers, units, limits, and the infeasible row marked with its limit.
    svg = (folder / "rows.svg").read_text()
    for text in ("table1 (row 1)", "short (row 2)", "infeasible: ", "velocity (rad/s)",
                 "±vmax = 800", "time (s)"):
        assert text in svg, text
    ids_one, one_fields = read_plans(folder / "one.json")
    ids_chunked, chunked_fields = read_plans(folder / "chunked.csv")
    assert ids_one == ids_chunked
    # Same key, same per-segment index: the same plan whatever the chunking, up to the
    # rounding of a different tile size (chunks of 4 plan in tiles of 8, ten rows in 64). The
    # verdicts, violations and the minimised peak |a| agree to rounding. The coefficients and
    # with them the peak velocity and the tie-break's peak jerk are those of a float32 optimum
    # that need not be unique (one row here lands 3e-4 apart in peak velocity, of 0.89, and
    # 0.015 in peak jerk): they are held to what they must meet, the boundary conditions
    # and the certified peaks, by the independent dense check.
    loose = {"coeffs", "peak_velocity", "peak_jerk"}
    for name, value in one_fields.items():
        if value.dtype == bool:
            np.testing.assert_array_equal(chunked_fields[name], value, err_msg=name)
        elif name not in loose:
            np.testing.assert_allclose(chunked_fields[name], value, rtol=1e-5, atol=1e-4,
                                       err_msg=name)
    problem, _ = read_segments(src)
    check = reference.dense_check(problem, chunked_fields["coeffs"])
    assert np.all(check.boundary_error < 1e-4), check.boundary_error
    assert np.all(check.peak_acceleration <= chunked_fields["peak_acceleration"] * (1 + 1e-5))
    assert np.all(check.max_jerk <= chunked_fields["peak_jerk"] * (1 + 1e-5))
    assert np.all(check.max_velocity <= chunked_fields["peak_velocity"] * (1 + 1e-5))
    ok = chunked_fields["feasible"]
    assert np.all(check.max_violation[ok] <= 1e-5), check.max_violation[ok]


def test_planner_options_reach_the_planner(tmp_path, capsys, monkeypatch):
    """--degree, --num-particles, --num-iters, --objective and --method are what `plan` passes
    to plan_segments (seen by a stand-in that interrupts before anything is compiled)."""
    src = segments_csv(tmp_path / "segments.csv")
    seen = []

    def interrupted(*args, **kwargs):
        seen.append(kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(jaxqpso, "plan_segments", interrupted)
    result = call(capsys, "plan", src, "-o", tmp_path / "p.json", "--degree", "7",
                  "--num-particles", "4", "--num-iters", "3", "--objective", "peak_jerk",
                  "--method", "qpso", "-q")  # fmt: skip
    assert result.returncode == cli.EXIT_INTERRUPTED, result.stderr
    want = dict(degree=7, num_particles=4, num_iters=3, objective="peak_jerk", method="qpso")
    assert len(seen) == 1 and {k: seen[0].get(k) for k in want} == want, seen


def test_plan_min_duration_writes_certified_shortest_durations(tmp_path, capsys):
    """--min-duration on a file without a duration column: Table 1 gets a duration at or
    above ruckig's time-optimal 5.238 s whose written plan the independent check confirms; a
    start at the velocity limit accelerating outwards gets inf and feasible=False. Options of
    the swarm are refused with a message."""
    names = [f for f in FIELDS if f != "duration"]
    src = tmp_path / "nodur.csv"
    src.write_text(
        "id," + ",".join(names) + "\n"
        "table1,100,300,-350,-800,-50,0,800,400,200\n"
        "outwards,0,1,0.5,1,0,0,1,1,10\n"
    )
    out = tmp_path / "shortest.csv"
    result = call(capsys, "plan", src, "-o", out, "--min-duration", "-q")
    assert result.returncode == 0, result.stderr
    assert "shortest durations of 2 segments" in result.stdout
    ids, fields = read_plans(out)
    assert ids == ["table1", "outwards"]
    t = fields["duration"]
    assert 5.238 <= t[0] < 5.238 * 1.2 and bool(fields["feasible"][0])
    assert np.isinf(t[1]) and not fields["feasible"][1]
    row = dict(p0=100.0, v0=300.0, a0=-350.0, p1=-800.0, v1=-50.0, a1=0.0, duration=float(t[0]),
               vmax=800.0, amax=400.0, jmax=200.0)
    check = reference.dense_check(row, fields["coeffs"][0])
    assert check.max_violation <= 1e-5 and check.boundary_error < 1e-4, check
    refused = call(capsys, "plan", src, "-o", out, "--min-duration", "--num-iters", "5")
    assert refused.returncode == 2 and "--num-iters" in refused.stderr


def test_plan_keeps_compiled_planners_in_the_user_cache(tmp_path, env):
    """Without JAX_COMPILATION_CACHE_DIR the CLI caches compiled programmes under
    $XDG_CACHE_HOME/jaxqpso/jax and traced ones (jax.export) under .../exported; a second run,
    which loads both, writes the same bytes as the first, which compiled them; with --no-cache
    nothing is written (shown on a --check run, which sets up JAX as a plan does and plans
    nothing; plans made with --no-cache are compared in tests/test_cli_more.py). (The time a
    second run takes is measured in bench/cli_cache.py.)"""
    src = tmp_path / "two.csv"
    src.write_text("id," + HEADER + "\n" + f"a,{TABLE1}\n" + "b,0,0,0,1,0,0,2,2,3,10\n")
    fresh = {k: v for k, v in env.items() if not k.startswith("JAX_PERSISTENT")}
    fresh.pop("JAX_COMPILATION_CACHE_DIR")
    fresh["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    # A short swarm (jerk_squared plans with the swarm alone): this cache is the test's own, so
    # nothing is shared with the suite's programmes, and a swarm programme compiles faster than
    # the default pipeline's (bench/core_speed.json: first_call_s per mode, 8 s against 26 s).
    quick = ("--objective", "jerk_squared", "--num-iters", "4")
    first = run(fresh, "plan", src, "-o", tmp_path / "1.json", "-q", *quick)
    assert first.returncode == 0, first.stderr
    folder = tmp_path / "xdg" / "jaxqpso" / "jax"
    assert folder.is_dir() and any(folder.iterdir())
    exported = list((tmp_path / "xdg" / "jaxqpso" / "exported").glob("*.jax-exported"))
    # One tile programme: the swarm alone has two stages (prepare, choose; `_staged_tile`).
    assert len(exported) == 2, exported
    second = run(fresh, "plan", src, "-o", tmp_path / "2.json", "-q", *quick)
    assert second.returncode == 0, second.stderr
    assert (tmp_path / "2.json").read_bytes() == (tmp_path / "1.json").read_bytes()
    fresh["XDG_CACHE_HOME"] = str(tmp_path / "check")
    checked = run(fresh, "plan", src, "-o", tmp_path / "3.json", "--check")
    assert checked.returncode == 0 and (tmp_path / "check" / "jaxqpso").is_dir(), checked.stderr
    fresh["XDG_CACHE_HOME"] = str(tmp_path / "none")
    off = run(fresh, "--no-cache", "plan", src, "-o", tmp_path / "3.json", "--check")
    assert off.returncode == 0, off.stderr
    assert "2 valid rows" in off.stdout
    assert not (tmp_path / "none").exists()


def test_plan_suggests_durations_for_infeasible_rows(tmp_path, capsys):
    """--suggest-duration: the too-short Table 1 row (T = 4) gets a suggested duration at or
    above ruckig's 5.238 s at which the plan is certified; feasible rows get none (NaN)."""
    src = tmp_path / "rows.csv"
    src.write_text("id," + HEADER + "\n" + f"ok,{TABLE1}\n"
                   + "short,100,300,-350,-800,-50,0,4,800,400,200\n")
    out = tmp_path / "suggested.csv"
    # Chunks of 8: the suggestions plan in tiles of 8 (default_tile of the chunk size), the
    # exact programme that the other small float32 plans of the suite compile.
    result = call(capsys, "plan", src, "-o", out, "--suggest-duration", "--chunk-size", "8",
                  "-q")
    assert result.returncode == 0, result.stderr
    _, fields = read_plans(out)
    assert bool(fields["feasible"][0]) and not fields["feasible"][1]
    suggestion = fields["suggested_duration"]
    assert np.isnan(suggestion[0]) and 5.238 <= suggestion[1] < 5.238 * 1.3
    again = call(capsys, "plan", src, "-o", out, "--suggest-duration", "--min-duration")
    assert again.returncode == 2 and "do not go together" in again.stderr


def test_plan_bad_input_exits_2_naming_file_row_and_column(tmp_path, capsys):
    # In this process (`call`): what a real process prints on bad files is
    # test_unreadable_files_exit_2_with_one_line's.
    missing = tmp_path / "missing.csv"
    missing.write_text("p0,v0,a0,p1,v1,a1,duration,vmax,jmax\n1,2,3,4,5,6,7,8,9\n")
    nan = tmp_path / "nan.json"
    record = dict(zip(FIELDS, map(float, TABLE1.split(",")), strict=True))
    nan.write_text(json.dumps([record, {**record, "v1": float("nan")}]))
    unknown = tmp_path / "segments.txt"
    unknown.write_text(f"{HEADER}\n{TABLE1}\n")
    cases = [
        (missing, f"{missing}, line 1, column amax: missing column(s) amax in the header"),
        (nan, f"{nan}, row 2, column v1: value is nan"),
        (unknown, f"{unknown}: unknown file type '.txt'; expected .csv or .json"),
    ]
    for path, message in cases:
        out = tmp_path / "plans.json"
        result = call(capsys, "plan", path, "-o", out)
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith(f"jaxqpso plan: error: {message}"), result.stderr
        assert "Traceback" not in result.stderr
        assert not out.exists()


def test_path_with_non_increasing_times_exits_2(tmp_path, capsys):
    path = tmp_path / "path.csv"
    path.write_text("t,q1,q2\n0,0,0\n0.5,1,1\n0.5,2,1\n1,3,0\n")
    result = call(
        capsys, "path", path, "-o", tmp_path / "plan.json", "--vmax", 10, "--amax", 10,
        "--jmax", 100,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.startswith(
        f"jaxqpso path: error: {path}, row 3 (line 4), column t: times must be strictly "
        "increasing: times[2] = 0.5 <= times[1] = 0.5"
    ), result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.skipif(not hasattr(jaxqpso, "plan_path"), reason="no path planner in this version")
def test_path_plans_and_samples(tmp_path, capsys):
    t = np.linspace(0.0, 2.0, 6)
    q = np.stack([np.sin(t), t**2 / 4], axis=1)
    path = tmp_path / "path.csv"
    path.write_text(
        "t,shoulder,elbow\n"
        + "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in zip(t, *q.T, strict=True))
    )
    result = call(
        capsys, "path", path, "-o", tmp_path / "plan.csv", "--vmax", "5", "--amax", "4,4",
        "--jmax", 50, "--rate", 10, "-s", tmp_path / "samples.csv",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    # One record per segment and joint, with its via states: a segment file again.
    problems, ids = read_segments(tmp_path / "plan.csv")
    # Segments and joints are numbered from 1, as the CLI counts everywhere.
    assert ids[:3] == ["1:shoulder", "1:elbow", "2:shoulder"] and len(ids) == 10
    _, records = read_plans(tmp_path / "plan.csv")
    assert records["segment"][:3].tolist() == [1, 1, 2]
    assert records["joint"][:3].tolist() == [1, 2, 1]
    np.testing.assert_allclose(problems.p0.reshape(5, 2), q[:-1], rtol=1e-6, atol=1e-6)
    samples = jaxqpso._io.read_path(tmp_path / "samples.csv")
    np.testing.assert_allclose(samples.times, np.arange(21) / 10, atol=1e-6)
    assert samples.names == ["shoulder", "elbow"]
    # The planned path passes through the via points (every 0.4 s = every 4th sample).
    np.testing.assert_allclose(samples.positions[::4], q, atol=1e-4)


def test_path_without_times_is_retimed(tmp_path, capsys):
    """A path file with positions only: retimed from rest to rest; the written segments
    start at increasing times, are certified, and pass through the samples in order. v_
    columns with --retime are refused with a message."""
    s = np.linspace(0.0, 1.0, 5)
    q = np.stack([np.sin(2 * s), s**2], axis=1)
    path = tmp_path / "untimed.csv"
    path.write_text(
        "shoulder,elbow\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in q)
    )
    result = call(capsys, "path", path, "-o", tmp_path / "plan.csv", "--vmax", "1", "--amax", "2",
                 "--jmax", "10")
    assert result.returncode == 0, result.stderr
    assert "retimed the path" in result.stdout
    ids, fields = read_plans(tmp_path / "plan.csv")
    assert len(ids) == 8 and np.all(fields["feasible"])
    t0 = fields["t0"].reshape(4, 2)[:, 0]
    assert t0[0] == 0 and np.all(np.diff(t0) > 0)
    np.testing.assert_allclose(fields["p0"].reshape(4, 2), q[:-1], atol=1e-6)
    np.testing.assert_allclose(fields["v0"].reshape(4, 2)[0], 0.0, atol=0)
    timed = tmp_path / "timed.csv"
    timed.write_text("t,q,v_q\n0,0,0\n1,1,0\n")
    refused = call(capsys, "path", timed, "-o", tmp_path / "p.csv", "--retime", "--vmax", "1",
                  "--amax", "1", "--jmax", "1")
    assert refused.returncode == 2 and "v_/a_ columns" in refused.stderr


def test_path_error_names_file_column_time_and_a_fix(tmp_path, capsys):
    t = np.linspace(0.0, 1.0, 6)
    path = tmp_path / "fast.csv"
    path.write_text("t,shoulder,elbow\n" + "".join(
        f"{a:.17g},{a:.17g},{np.sin(3 * a):.17g}\n" for a in t))
    result = call(capsys, "path", path, "-o", tmp_path / "p.csv", "--vmax", "5,1.5", "--amax", "50",
                 "--jmax", "500")
    assert result.returncode == 2
    assert "fast.csv, column elbow, t = 0: the velocity estimated by the cubic spline" in (
        result.stderr)
    assert "raise --vmax for elbow or slow the path" in result.stderr
    assert "SegmentProblem" not in result.stderr


def test_path_jerk_continuous(tmp_path, capsys):
    """path --jerk-continuous: the written plans' jerk is equal on both sides of the via.
    In float64: the tile programme of tests/test_path.py's boundary-jerk plans."""
    path = tmp_path / "c3.csv"
    path.write_text("t,q\n0,0\n1,0.5\n2,2\n")
    result = call(capsys, "path", path, "-o", tmp_path / "p.json", "--vmax", "5", "--amax", "10",
                 "--jmax", "50", "--jerk-continuous", "--float64")
    assert result.returncode == 0, result.stderr
    problems, _ = read_segments(tmp_path / "p.json")
    _, fields = read_plans(tmp_path / "p.json")
    assert np.all(fields["feasible"])
    ends = np.stack([np.zeros(2), problems.duration], axis=1)
    jerk = np.asarray(jaxqpso.evaluate(problems, fields["coeffs"], ends)[3])
    np.testing.assert_allclose(jerk[0, 1], jerk[1, 0], rtol=1e-4, atol=1e-4)


def test_demo_writes_summary_plans_and_figure(tmp_path, capsys):
    result = call(capsys, "demo", "--out", tmp_path / "demo", "--parts", "table1")
    assert result.returncode == 0, result.stderr
    assert "Table 1 segment" in result.stdout
    _, fields = read_plans(tmp_path / "demo" / "table1_plans.json")
    assert fields["coeffs"].shape == (len(cli.DEMO_DURATIONS), 11)
    # The Table 1 plan meets its boundary accelerations exactly (they are coefficients).
    np.testing.assert_array_equal(fields["coeffs"][:, 0], -350.0)
    assert (tmp_path / "demo" / "table1.png").read_bytes()[:4] == b"\x89PNG"
    assert "wrote " + str(tmp_path / "demo" / "table1.png") in result.stdout


def test_module_help(env):
    result = run(env, "--help")
    assert result.returncode == 0
    for command in ("plan", "path", "demo", "bench"):
        assert command in result.stdout


# -- in-process: argument errors and help, no planning ------------------------------------------


@pytest.mark.parametrize("command", ["plan", "path", "demo", "bench"])
def test_help_on_every_command(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main([command, "--help"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: jaxqpso {command}")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["plan", "s.csv", "-o", "p.json", "--chunk-size", "0"], "expected a positive integer"),
        (["plan", "s.csv", "-o", "p.json", "--rows", "a,b"], "comma-separated row numbers"),
        (["plan", "s.csv", "-o", "p.json", "--rows", "0"], "rows are numbered from 1"),
        (["plan", "s.csv"], "the following arguments are required: -o/--output"),
        (["path", "p.csv", "-o", "p.json", "--rate", "-1"], "expected a positive finite number"),
    ],
)
def test_bad_arguments_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_user_errors_exit_2_without_planning(tmp_path, capsys):
    src = tmp_path / "s.csv"
    src.write_text(f"{HEADER}\n{TABLE1}\n")
    cases = [
        (["plan", src, "-o", tmp_path / "p.txt"], "unknown file type '.txt' for plans"),
        (["plan", src, "-o", tmp_path / "no" / "p.json"], "does not exist"),
        (["plan", src, "-o", tmp_path / "p.json", "--plot", tmp_path / "f.png", "--rows", "2"],
         "--rows 2 is out of range: "),
        (["path", src, "-o", tmp_path / "p.json", "-s", tmp_path / "s2.csv"], "needs --rate"),
        (["path", src, "-o", tmp_path / "p.json", "--vmax", "1"], "limits are needed: --amax"),
        (["plan", tmp_path / "absent.csv", "-o", tmp_path / "p.json"], "cannot open file"),
    ]  # fmt: skip
    for argv, message in cases:
        assert cli.main([str(a) for a in argv]) == 2
        err = capsys.readouterr().err
        assert message in err, err
    assert not (tmp_path / "p.json").exists()


def test_bench_lists_the_suite(capsys):
    """--list: one line per script with what it measures and a rough duration; every script
    is described; an unknown name is refused."""
    assert cli.main(["bench", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    bench = cli.bench_folder()
    scripts = sorted(f[:-3] for f in os.listdir(bench) if f.endswith(".py") and f[0] != "_")
    assert [line.split()[0] for line in lines] == scripts and scripts
    assert set(cli.BENCHES) == set(scripts)
    assert all("(about " in line and "min" in line for line in lines)
    assert cli.main(["bench", "--only", "no_such_bench"]) == 2
    assert "unknown benchmark(s) no_such_bench" in capsys.readouterr().err


def test_bench_missing_extra_is_one_line(capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "toppra" else real(name, *a))
    assert cli.main(["bench", "--only", "retime"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs toppra" in err and "jaxqpso[bench]" in err


def test_bench_results_go_to_the_output_folder(tmp_path, monkeypatch):
    """Benchmarks run with JAXQPSO_BENCH_RESULTS set to --out (the committed bench/results are
    written only with --write-committed), and the scripts write where it says."""
    import importlib.util
    import subprocess as sp

    calls = []
    monkeypatch.setattr(sp, "call", lambda argv, env=None: calls.append((argv, env)) or 0)
    assert cli.main(["bench", "--only", "numpy_iqpso", "--out", str(tmp_path / "out")]) == 0
    assert calls[-1][1]["JAXQPSO_BENCH_RESULTS"] == str(tmp_path / "out")
    assert (tmp_path / "out").is_dir()
    monkeypatch.delenv("JAXQPSO_BENCH_RESULTS", raising=False)
    assert cli.main(["bench", "--only", "numpy_iqpso", "--write-committed"]) == 0
    assert "JAXQPSO_BENCH_RESULTS" not in calls[-1][1]
    bench = cli.bench_folder()
    monkeypatch.setenv("JAXQPSO_BENCH_RESULTS", str(tmp_path / "elsewhere"))
    for name in ("min_duration", "retime", "core_speed", "example2"):
        path = os.path.join(bench, f"{name}.py")
        spec = importlib.util.spec_from_file_location(f"_b_{name}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        assert str(module.RESULTS) == str(tmp_path / "elsewhere"), name


def test_progress_bar_on_a_terminal():
    class Tty:
        text = ""

        def isatty(self):
            return True

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    stream = Tty()
    progress = cli.Progress(10, "planning", stream=stream)
    progress.update(5)
    progress.update(5)
    progress.close()
    frames = stream.text.split("\r")
    assert "5/10 (50%)" in frames[1] and "10/10 (100%)" in frames[2]
    assert stream.text.endswith("\n")


@pytest.mark.parametrize("flag", ["--retime", "--jerk-continuous"])
def test_exact_only_path_modes_refuse_swarm_options(flag, tmp_path, capsys):
    path = tmp_path / "p.csv"
    path.write_text("t,q\n0,0\n1,1\n")
    argv = ["path", str(path), "-o", str(tmp_path / "o.csv"), "--vmax", "1", "--amax", "1",
            "--jmax", "1", flag, "--num-iters", "5"]
    assert cli.main(argv) == 2
    assert "with the exact solver: --num-iters do not apply" in capsys.readouterr().err


def test_unreadable_files_exit_2_with_one_line(tmp_path, env):
    """Representatives of what tests/test_fuzz.py drives in-process, in a real process: a
    UTF-16 file, a semicolon-separated file, random bytes and JSON nested past the parser's
    stack each exit 2 with one line naming the file and no traceback."""
    files = {
        "utf16.csv": f"{HEADER}\n{TABLE1}\n".encode("utf-16"),
        "semicolons.csv": f"{HEADER}\n{TABLE1}\n".replace(",", ";").encode(),
        "noise.csv": bytes(range(256)) * 3,
        "deep.json": b"[" * 100_000,
    }
    expected = {
        "utf16.csv": "is not UTF-8 text",
        "semicolons.csv": "is the file separated by semicolons?",
        "noise.csv": "is not UTF-8 text",
        "deep.json": "nested too deeply",
    }
    for name, data in files.items():
        path = tmp_path / name
        path.write_bytes(data)
        result = run(env, "plan", path, "-o", tmp_path / "out.json", "--check")
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1, (name, result.stderr)
        assert lines[0].startswith(f"jaxqpso plan: error: {path}") and expected[name] in lines[0]
