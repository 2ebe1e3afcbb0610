"""The CLI's bulk-file safety and its figures, in-process: an interrupted `plan` resumes to the
same file, and the figures carry units, limits, ids and infeasible marks."""

import os

import numpy as np
import pytest

import jaxqpso
from jaxqpso import cli
from jaxqpso._problem import FIELDS

HEADER = ",".join(FIELDS)


def _segments(path, n=10):
    rng = np.random.default_rng(0)
    rows = [f"r{i},{rng.uniform(-1, 1):.6f},0,0,{rng.uniform(-1, 1):.6f},0,0,2,2,3,10"
            for i in range(n)]  # fmt: skip
    path.write_text(f"id,{HEADER}\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("ext", [".csv", ".json"])
def test_interrupted_plan_resumes_to_the_same_file(tmp_path, capsys, monkeypatch, ext):
    """Ctrl-C in the second of three chunks keeps the first chunk's rows in <out>.partial with a
    checkpoint and no <out>; bytes a crash left after the checkpoint are dropped; --resume plans
    only the rest and writes the same bytes as a run without interruption; a checkpoint of other
    options is refused."""
    src = _segments(tmp_path / "s.csv")
    argv = ["--no-cache", "plan", str(src), "--chunk-size", "4", "--seed", "3", "-q"]
    full, out = tmp_path / f"full{ext}", tmp_path / f"out{ext}"
    assert cli.main([*argv, "-o", str(full)]) == 0
    real = jaxqpso.plan_segments
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(kwargs.get("index_offset"))
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(jaxqpso, "plan_segments", interrupted)
    assert cli.main([*argv, "-o", str(out)]) == cli.EXIT_INTERRUPTED
    partial, checkpoint = f"{out}.partial", f"{out}.checkpoint"
    assert not out.exists() and os.path.exists(partial) and os.path.exists(checkpoint)
    assert "interrupted after 4 of 10 rows" in capsys.readouterr().out
    with open(partial, "a") as f:
        f.write("half a record, 1.2")  # as if killed during a write
    calls.clear()
    monkeypatch.setattr(jaxqpso, "plan_segments", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert cli.main([*argv, "-o", str(out), "--seed", "4", "--resume"]) == 2
    assert "belongs to another run (different options)" in capsys.readouterr().err
    assert cli.main([*argv, "-o", str(out), "--resume"]) == 0
    assert "resumed after row 4" in capsys.readouterr().out
    assert len(calls) == 2  # chunks 2 and 3 only
    assert out.read_bytes() == full.read_bytes()
    assert not os.path.exists(partial) and not os.path.exists(checkpoint)
    assert cli.main([*argv, "-o", str(out), "--resume"]) == 2
    assert "no checkpoint to resume from" in capsys.readouterr().err


def test_a_failed_write_without_checkpoint_leaves_nothing(tmp_path):
    from jaxqpso._io import PlanWriter

    out = tmp_path / "p.csv"
    with pytest.raises(ValueError), PlanWriter(out) as writer:
        writer.write(["a"], {"x": np.ones(1)})
        writer.write(["b"], {"y": np.ones(1)})  # fields changed: refused
    assert not out.exists() and not os.path.exists(f"{out}.partial")


def test_figure_has_units_limits_ids_and_infeasible_marks():
    """Axis labels in the given unit per second, the limits in the legend, the row's title; a
    column whose certificate shows a violation (Table 1's quintic at T = 4, below the
    time-optimal 5.24) is titled infeasible with its worst limit, a feasible one (a quintic
    rest-to-rest move with peaks 0.94, 1.44 and 7.5 under limits 2, 3 and 10) is not."""
    plt = pytest.importorskip("matplotlib.pyplot")
    from jaxqpso.cli._plot import Panel, segment_figure

    problem = jaxqpso.SegmentProblem(100.0, 300.0, -350.0, -800.0, -50.0, 0.0, 4.0, 800.0, 400.0,
                                     200.0)  # fmt: skip
    easy = jaxqpso.SegmentProblem(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 2.0, 3.0, 10.0)
    panels = []
    for name, p in (("short (row 2)", problem), ("easy (row 7)", easy)):
        coeffs = np.asarray(jaxqpso.quintic_coeffs(p))
        cert = jaxqpso.certify(p, coeffs)
        violations = {k: float(getattr(cert, k)) for k in
                      ("velocity_violation", "acceleration_violation", "jerk_violation")}
        panels.append(Panel(name, p, [("quintic", coeffs)], violations))
    assert max(panels[0].violations.values()) > 0  # T = 4 is below the time-optimal 5.24
    fig = segment_figure(plt, panels, units="rad")
    axes = np.asarray(fig.axes).reshape(4, 2)
    assert [ax.get_ylabel() for ax in axes[:, 0]] == [
        "position (rad)", "velocity (rad/s)", "acceleration (rad/s²)", "jerk (rad/s³)"]
    assert all(ax.get_xlabel() == "time (s)" for ax in axes[-1])
    legend = [t.get_text() for t in axes[1, 0].get_legend().get_texts()]
    assert legend == ["quintic", "±vmax = 800"]
    assert [t.get_text() for t in axes[3, 0].get_legend().get_texts()][-1] == "±jmax = 200"
    assert [t.get_text() for t in axes[3, 1].get_legend().get_texts()][-1] == "±jmax = 10"
    short, easy_title = axes[0, 0].get_title(), axes[0, 1].get_title()
    assert short.startswith("short (row 2)\ninfeasible: ")
    worst = max(panels[0].violations, key=panels[0].violations.get).split("_")[0]
    assert worst in short
    assert max(panels[1].violations.values()) == 0 and easy_title == "easy (row 7)"
    plt.close(fig)


def test_exported_tile_programmes_are_reused_and_rebuilt(tmp_path):
    """With a folder set, a tile programme is exported once (one file per stage: two for the
    swarm alone, `_segment._staged_tile`), loaded from the files by
    a later call (as a new process would), and gives the plans of the ordinary path bit for bit;
    a file cut short is exported again. Custom objectives are not exported."""
    pytest.importorskip("flatbuffers")
    import jax

    from jaxqpso import _aot, reference

    rows = reference.random_problems(6, 8)
    problems = jaxqpso.SegmentProblem(*(np.asarray(rows[f], np.float32) for f in FIELDS))
    options = dict(key=jax.random.key(1), num_iters=4, num_particles=8, tile=8, solver="swarm")
    plain = jaxqpso.plan_segments(problems, **options)
    try:
        _aot.use_folder(str(tmp_path))
        _aot._LOADED.clear()
        first = jaxqpso.plan_segments(problems, **options)
        files = sorted(tmp_path.glob("*.jax-exported"))
        assert len(files) == 2
        _aot._LOADED.clear()  # as in a new process: read from the file
        files[0].write_bytes(files[0].read_bytes())  # unchanged
        loaded = jaxqpso.plan_segments(problems, **options)
        _aot._LOADED.clear()
        files[0].write_bytes(files[0].read_bytes()[:100])  # cut short
        rebuilt = jaxqpso.plan_segments(problems, **options)
        assert files[0].stat().st_size > 100
        for plan in (first, loaded, rebuilt):
            for name in plain._fields:
                np.testing.assert_array_equal(getattr(plan, name), getattr(plain, name), name)
        custom = jaxqpso.plan_segments(problems, objective=lambda c, p, d: (c**2).sum(), **options)
        assert len(list(tmp_path.glob("*.jax-exported"))) == 2 and custom.coeffs.shape[0] == 8
    finally:
        _aot.use_folder(None)
        _aot._LOADED.clear()
