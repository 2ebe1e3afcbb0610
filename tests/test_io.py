"""Segment, plan and path files: round trips, chunked reading, errors naming file/row/column."""

import json
import re

import numpy as np
import pytest

from jaxqpso._io import (
    InputFileError,
    PlanWriter,
    iter_segment_chunks,
    read_path,
    read_plans,
    read_segments,
    write_plans,
    write_samples,
)
from jaxqpso._problem import FIELDS, SegmentProblem

HEADER = ",".join(FIELDS)
TABLE1 = "100,300,-350,-800,-50,0,6,800,400,200"


def random_problems(n, seed=0):
    """n valid problems with non-round float64 values (boundary states inside the limits)."""
    rng = np.random.default_rng(seed)
    vmax = rng.uniform(1.0, 1000.0, n)
    amax = rng.uniform(1.0, 500.0, n)
    return SegmentProblem(
        p0=rng.normal(0, 100, n),
        v0=rng.uniform(-1, 1, n) * vmax,
        a0=rng.uniform(-1, 1, n) * amax,
        p1=rng.normal(0, 100, n),
        v1=rng.uniform(-1, 1, n) * vmax,
        a1=rng.uniform(-1, 1, n) * amax,
        duration=rng.uniform(0.1, 10.0, n),
        vmax=vmax,
        amax=amax,
        jmax=rng.uniform(1.0, 300.0, n),
    )


def write_csv(path, problem, order=FIELDS, ids=None, extra=None):
    names = list(order) + (["id"] if ids is not None else []) + (["note"] if extra else [])
    lines = [",".join(names)]
    for i in range(len(problem.p0)):
        cells = [repr(float(getattr(problem, k)[i])) for k in order]
        cells += [str(ids[i])] if ids is not None else []
        cells += ["some text"] if extra else []
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_problems_equal(a, b):
    for name, x, y in zip(FIELDS, a, b, strict=True):
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_csv_round_trip_any_column_order_extra_columns_and_ids(tmp_path):
    problem = random_problems(7)
    order = FIELDS[::-1]
    ids = [f"seg{i}" for i in range(7)]
    path = write_csv(tmp_path / "s.csv", problem, order=order, ids=ids, extra=True)
    read, read_ids = read_segments(path)
    assert_problems_equal(read, problem)  # repr() of a float64 reads back exactly
    assert read.p0.dtype == np.float64
    assert read_ids == ids


def test_csv_without_id_column_gets_row_numbers(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text(f"{HEADER}\n{TABLE1}\n{TABLE1}\n")
    problem, ids = read_segments(path)
    assert ids == [1, 2]  # row numbers, counted from 1
    np.testing.assert_array_equal(problem.a0, [-350.0, -350.0])


def test_json_list_of_objects_and_object_of_columns(tmp_path):
    problem = random_problems(5, seed=1)
    records = [{k: float(getattr(problem, k)[i]) for k in FIELDS} for i in range(5)]
    for i, r in enumerate(records):
        r["id"] = 10 + i
        r["comment"] = "ignored"
    (tmp_path / "a.json").write_text(json.dumps(records))
    columns = {k: getattr(problem, k).tolist() for k in FIELDS}
    (tmp_path / "b.json").write_text(json.dumps(columns))
    a, ids_a = read_segments(tmp_path / "a.json")
    b, ids_b = read_segments(tmp_path / "b.json")
    assert_problems_equal(a, problem)
    assert_problems_equal(b, problem)
    assert ids_a == [10, 11, 12, 13, 14]
    assert ids_b == [1, 2, 3, 4, 5]  # row numbers


@pytest.mark.parametrize("suffix", ["csv", "json"])
@pytest.mark.parametrize("chunk_size", [1, 3, 7, 100])
def test_chunked_reading_equals_whole_reading(tmp_path, suffix, chunk_size):
    problem = random_problems(10, seed=2)
    path = tmp_path / f"s.{suffix}"
    if suffix == "csv":
        write_csv(path, problem)
    else:
        path.write_text(json.dumps({k: getattr(problem, k).tolist() for k in FIELDS}))
    whole, whole_ids = read_segments(path)
    chunks = list(iter_segment_chunks(path, chunk_size))
    assert [c.offset for c in chunks] == list(range(0, 10, chunk_size))
    assert all(len(c.problem.p0) <= chunk_size for c in chunks)
    joined = SegmentProblem(
        *(np.concatenate(xs) for xs in zip(*(c.problem for c in chunks), strict=True))
    )
    assert_problems_equal(joined, whole)
    assert sum((c.ids for c in chunks), []) == whole_ids


def test_error_in_a_later_chunk_names_the_global_row(tmp_path):
    rows = [TABLE1] * 9
    rows[7] = "100,300,-350,-800,-50,0,6,800,400,-1"
    path = tmp_path / "s.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    chunks = iter_segment_chunks(path, 3)
    assert len(next(chunks).problem.p0) == 3
    assert len(next(chunks).problem.p0) == 3
    with pytest.raises(InputFileError) as err:
        next(chunks)
    assert (err.value.row, err.value.line, err.value.column) == (8, 9, "jmax")
    assert str(err.value) == f"{path}, row 8 (line 9), column jmax: jmax = -1 must be > 0"


@pytest.mark.parametrize(
    "text, row, line, column, reason",
    [
        (f"{HEADER}\n{TABLE1}\n100,300,-350,-800,-50,abc,6,800,400,200\n", 2, 3, "a1",
         "cannot read 'abc' as a number"),
        (f"{HEADER}\n100,300,-350,-800,-50,,6,800,400,200\n", 1, 2, "a1", "empty value"),
        (f"{HEADER}\n100,300,-350,-800,-50,0,6,800\n", 1, 2, "amax", "missing value"),
        (f"{HEADER}\n{TABLE1}\n\n{TABLE1},7\n", 2, 4, None, "11 values but the header has 10"),
        (f"{HEADER}\n{TABLE1}\n100,nan,-350,-800,-50,0,6,800,400,200\n", 2, 3, "v0",
         "value is nan (NaN and infinite values are not allowed)"),
        (f"{HEADER}\n100,300,-350,-800,-50,0,6,800,400,inf\n", 1, 2, "jmax", "value is inf"),
        (f"{HEADER}\n{TABLE1}\n{TABLE1}\n100,900,-350,-800,-50,0,6,800,400,200\n", 3, 4, "v0",
         "|v0| = 900 exceeds vmax = 800"),
        (f"{HEADER}\n100,300,-350,-800,-50,0,0,800,400,200\n", 1, 2, "duration",
         "duration = 0 must be > 0"),
    ],
)  # fmt: skip
def test_csv_value_errors_name_file_row_line_column(tmp_path, text, row, line, column, reason):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputFileError) as err:
        read_segments(path)
    assert (err.value.row, err.value.line, err.value.column) == (row, line, column)
    where = f"{path}, row {row} (line {line})" + (f", column {column}" if column else "")
    assert str(err.value).startswith(where + ": " + reason)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    "text, match",
    [
        ("", "the file is empty"),
        ("\n  \n", "the file is empty"),
        (f"{HEADER}\n", "no data rows after the header"),
        ("p0,v0,a0,p1,v1,a1,duration,amax,jmax\n1,2,3,4,5,6,7,8,9\n",
         r"line 1, column vmax: missing column\(s\) vmax in the header \(found: p0, v0"),
        (f"{HEADER},p0\n", "duplicate column 'p0'"),
    ],
)  # fmt: skip
def test_csv_structure_errors(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputFileError, match=match) as err:
        read_segments(path)
    assert str(err.value).startswith(str(path))


def test_csv_header_with_byte_order_mark_and_spaces(tmp_path):
    path = tmp_path / "s.csv"
    path.write_bytes(("\ufeff" + ", ".join(FIELDS) + "\n" + TABLE1 + "\n").encode())
    problem, _ = read_segments(path)
    assert float(problem.p1[0]) == -800.0


def record(**overrides):
    values = dict(zip(FIELDS, map(float, TABLE1.split(",")), strict=True))
    values.update(overrides)
    return values


@pytest.mark.parametrize(
    "data, match",
    [
        ([record(), {k: v for k, v in record().items() if k != "amax"}],
         "row 2, column amax: missing key"),
        ([record(), record(v1="fast")], "row 2, column v1: cannot read 'fast' as a number"),
        ([record(v1=None)], "row 1, column v1: expected a number, got null"),
        ([record(v1=True)], "row 1, column v1: expected a number, got a boolean"),
        ([record(), record(), record(a0=-500.0)], r"row 3, column a0: \|a0\| = 500 exceeds"),
        ([record(), 3], "row 2: expected an object, got int"),
        ([], "the list of segments is empty"),
        ({"p0": [1.0]}, r"column v0: missing key\(s\) v0, a0"),
        ({k: [1.0, 2.0] if k != "jmax" else [1.0] for k in FIELDS}, "column jmax: has 1 values"),
        ({k: 1.0 for k in FIELDS}, "column p0: expected a list of values"),
        ("text", "expected a list of objects or an object of column lists, got str"),
    ],
)  # fmt: skip
def test_json_errors_name_row_and_column(tmp_path, data, match):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(
        InputFileError, match=rf"^{re.escape(str(path))}, {match}" if "row" in match else match
    ):
        read_segments(path)


def test_json_nan_literal_is_reported(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps([record(), record(p0=float("nan"))]))
    with pytest.raises(
        InputFileError, match=rf"^{re.escape(str(path))}, row 2, column p0: value is nan"
    ):
        read_segments(path)


def test_invalid_json_and_empty_json(tmp_path):
    (tmp_path / "a.json").write_text('[{"p0": 1,]')
    with pytest.raises(InputFileError, match=r"a.json, line 1: invalid JSON"):
        read_segments(tmp_path / "a.json")
    (tmp_path / "b.json").write_text(" \n")
    with pytest.raises(InputFileError, match=r"b.json: the file is empty"):
        read_segments(tmp_path / "b.json")


def test_unknown_file_type_and_missing_file(tmp_path):
    with pytest.raises(InputFileError, match=r"unknown file type '.txt'; expected .csv or .json"):
        read_segments(tmp_path / "s.txt")
    with pytest.raises(InputFileError, match=r"nope.csv: cannot open file"):
        read_segments(tmp_path / "nope.csv")
    with pytest.raises(ValueError, match="chunk_size must be >= 1"):
        iter_segment_chunks(tmp_path / "s.csv", 0)


# -- plans --------------------------------------------------------------------------------------


def plan_fields(n, dtype):
    rng = np.random.default_rng(3)
    return {
        "coeffs": rng.normal(size=(n, 6)).astype(dtype),
        "peak_acceleration": rng.uniform(0, 400, n).astype(dtype),
        "feasible": rng.uniform(size=n) < 0.5,
        "max_violation": np.where(rng.uniform(size=n) < 0.5, 0, rng.uniform(size=n)).astype(dtype),
    }


@pytest.mark.parametrize("suffix", ["json", "csv"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_write_plans_round_trip(tmp_path, suffix, dtype):
    fields = plan_fields(4, dtype)
    path = tmp_path / f"plans.{suffix}"
    write_plans(path, ["a", "b", "c", "d"], fields)
    ids, read = read_plans(path)
    assert ids == ["a", "b", "c", "d"]
    assert set(read) == set(fields)
    assert read["coeffs"].shape == (4, 6)
    assert read["feasible"].dtype == bool
    for name, value in fields.items():
        # Written in the shortest form that reads back to the same value of the input dtype.
        np.testing.assert_array_equal(read[name].astype(value.dtype), value, err_msg=name)


def test_json_plans_layout_and_non_finite_values(tmp_path):
    path = tmp_path / "plans.json"
    write_plans(
        path,
        [7],
        {"coeffs": np.array([[1.5, np.float32(0.1)]], np.float32), "max_violation": [np.inf]},
    )
    text = path.read_text()
    assert json.loads(text) == [{"id": 7, "coeffs": [1.5, 0.1], "max_violation": None}]
    _, read = read_plans(path)
    assert np.isnan(read["max_violation"][0])


@pytest.mark.parametrize("suffix", ["json", "csv"])
def test_plan_writer_in_chunks_writes_the_same_bytes(tmp_path, suffix):
    fields = plan_fields(7, np.float32)
    ids = list(range(7))
    write_plans(tmp_path / f"whole.{suffix}", ids, fields)
    with PlanWriter(tmp_path / f"chunked.{suffix}") as writer:
        for start in (0, 3, 6):
            writer.write(
                ids[start : start + 3], {k: v[start : start + 3] for k, v in fields.items()}
            )
    assert (tmp_path / f"chunked.{suffix}").read_bytes() == (
        tmp_path / f"whole.{suffix}"
    ).read_bytes()


def test_plan_writer_leaves_no_file_on_error(tmp_path):
    path = tmp_path / "plans.json"
    with pytest.raises(RuntimeError), PlanWriter(path) as writer:
        writer.write([0], {"x": [1.0]})
        raise RuntimeError("stopped")
    assert list(tmp_path.iterdir()) == []


def test_write_plans_rejects_mismatched_lengths(tmp_path):
    with pytest.raises(ValueError, match=r"'coeffs' must have shape \(2,\) or \(2, m\)"):
        write_plans(tmp_path / "p.json", [0, 1], {"coeffs": np.zeros((3, 4))})


# -- paths --------------------------------------------------------------------------------------


def test_read_path_with_known_velocities_and_accelerations(tmp_path):
    path = tmp_path / "path.csv"
    path.write_text(
        "t,q1,q2,v_q1,v_q2,a_q1,a_q2\n0,0,1,0,0,0,0\n0.5,1,2,1.5,0,0,0\n1.25,3,2,0,0,0,-1\n"
    )
    data = read_path(path)
    assert data.names == ["q1", "q2"]
    np.testing.assert_array_equal(data.times, [0.0, 0.5, 1.25])
    np.testing.assert_array_equal(data.positions, [[0, 1], [1, 2], [3, 2]])
    np.testing.assert_array_equal(data.velocities[:, 0], [0, 1.5, 0])
    assert data.accelerations[2, 1] == -1.0


def test_write_samples_then_read_path_round_trip(tmp_path):
    t = np.linspace(0.0, 1.0, 5)
    q = np.stack([np.sin(t), np.cos(t)], axis=1)
    v = np.stack([np.cos(t), -np.sin(t)], axis=1)
    path = tmp_path / "samples.csv"
    write_samples(path, t, ["x", "y"], {"": q, "v_": v, "j_": -q})  # j_ columns are ignored
    data = read_path(path)
    assert data.names == ["x", "y"] and data.accelerations is None
    np.testing.assert_array_equal(data.times, t)
    np.testing.assert_array_equal(data.positions, q)
    np.testing.assert_array_equal(data.velocities, v)


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,q1\n0,0\n1,1\n1,2\n", r"row 3 \(line 4\), column t: times must be strictly increasing"),
        ("t,q1\n0,0\n2,1\n1,2\n", r"row 3 \(line 4\), column t: .*times\[2\] = 1 <= times\[1\]"),
        ("t,q1,q2\n0,0,0\n1,1,nan\n", r"row 2 \(line 3\), column q2: value is nan"),
        ("t,q1,q2,v_q1\n0,0,0,0\n1,1,1,0\n", r"column v_q2: known velocities .* missing v_q2"),
        ("t,q1\n0,0\n", r"row 1 \(line 2\): a path needs at least 2 samples"),
        ("t\n0\n1\n", r"no joint columns besides t"),
        ("q1,q2\n0,0\n1,1\n", r"column t: missing column\(s\) t"),
        ("t,q1\n0,0\n1,x\n", r"row 2 \(line 3\), column q1: cannot read 'x' as a number"),
    ],
)  # fmt: skip
def test_read_path_errors(tmp_path, text, match):
    path = tmp_path / "path.csv"
    path.write_text(text)
    with pytest.raises(InputFileError, match=rf"^{re.escape(str(path))}, .*{match}"):
        read_path(path)
    with pytest.raises(InputFileError, match="path files must be .csv"):
        read_path(tmp_path / "path.json")
