"""Reading segment and path files, writing plans: CSV and JSON with the standard library.

Errors are `InputFileError` (a `ValueError`) naming the file, the row and the column. Rows are
counted as a user sees them: data row 1 is the first record after the CSV header (its line in
the file is given too) or the first object of a JSON list.

Segment files have the columns p0, v0, a0, p1, v1, a1, duration, vmax, amax, jmax in any order;
other columns are ignored, except an optional `id` column, which is kept. JSON files hold a list
of objects with those keys or one object of column lists.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from jaxqpso._problem import FIELDS, SegmentProblem
from jaxqpso._validate import InvalidInputError, check_path, check_segment_problem

ID_COLUMN = "id"


class InputFileError(InvalidInputError):
    """Bad content in an input file.

    Attributes:
      path: the file.
      row: 1-based data row (first record after the header is 1), or None.
      column: the column (field) name, or None.
      line: 1-based line in the file where known (CSV), else None.
      field, index: as in `InvalidInputError` (`index` is the 0-based record index).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        reason: str,
        *,
        row: int | None = None,
        column: str | None = None,
        line: int | None = None,
    ):
        self.path = os.fspath(path)
        self.row = row
        self.column = column
        self.line = line
        where = [self.path]
        if row is not None:
            where.append(f"row {row}" + (f" (line {line})" if line is not None else ""))
        elif line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column}")
        ValueError.__init__(self, ", ".join(where) + ": " + reason)
        self.field = column or ""
        self.index = None if row is None else (row - 1,)
        self.reason = reason


class SegmentChunk(NamedTuple):
    """One chunk of a segment file.

    Attributes:
      offset: global 0-based index of the chunk's first row.
      problem: `SegmentProblem` of float64 NumPy arrays of shape (n,).
      ids: the `id` column's values (strings in CSV, as written in JSON), or the global 0-based
        row indices when the file has no `id` column.
    """

    offset: int
    problem: SegmentProblem
    ids: list


class PathData(NamedTuple):
    """A sampled multi-joint path read from a file.

    Attributes:
      times: (K+1,) float64, strictly increasing.
      positions: (K+1, J) float64.
      names: the J joint names (column names).
      velocities: (K+1, J) float64 from the `v_<name>` columns, or None.
      accelerations: (K+1, J) float64 from the `a_<name>` columns, or None.
    """

    times: np.ndarray
    positions: np.ndarray
    names: list[str]
    velocities: np.ndarray | None
    accelerations: np.ndarray | None


def _kind(path: str | os.PathLike) -> str:
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in (".csv", ".json"):
        raise InputFileError(
            path, f"unknown file type {ext or '(no extension)'!r}; expected .csv or .json"
        )
    return ext[1:]


def _open(path: str | os.PathLike, mode: str = "r"):
    try:
        # utf-8-sig: spreadsheet programs write a byte-order mark before the header.
        return open(path, mode, newline="", encoding="utf-8-sig" if "r" in mode else "utf-8")
    except OSError as err:
        raise InputFileError(path, f"cannot open file ({err.strerror or err})") from None


def _validated(
    path, problem: SegmentProblem, offset: int, lines: Sequence[int] | None
) -> SegmentProblem:
    """`check_segment_problem` in float64 with the error moved to the file's row and column."""
    try:
        return check_segment_problem(problem, dtype=np.float64)
    except InvalidInputError as err:
        i = err.index[0] if err.index else None
        raise InputFileError(
            path,
            err.reason,
            row=None if i is None else offset + i + 1,
            column=err.field,
            line=None if i is None or lines is None else lines[i],
        ) from None


# ---------------------------------------------------------------------------------------------
# CSV segments


class _CsvTable:
    """A CSV file read row by row: header checked once, numbers parsed per chunk."""

    def __init__(self, path, required: Sequence[str], handle):
        self.path = path
        self.reader = csv.reader(handle)
        header = None
        for row in self.reader:
            if any(cell.strip() for cell in row):
                header = [cell.strip() for cell in row]
                break
        if header is None:
            raise InputFileError(path, "the file is empty (expected a header line)")
        self.header_line = self.reader.line_num
        seen: dict[str, int] = {}
        for j, name in enumerate(header):
            if name in seen and name:
                raise InputFileError(
                    path, f"duplicate column {name!r} in the header", line=self.header_line
                )
            seen[name] = j
        missing = [name for name in required if name not in seen]
        if missing:
            raise InputFileError(
                path,
                f"missing column(s) {', '.join(missing)} in the header (found: "
                f"{', '.join(h for h in header if h) or 'nothing'})",
                line=self.header_line,
                column=missing[0],
            )
        self.header = header
        self.columns = seen
        self.row = 0

    def chunks(self, chunk_size: int) -> Iterator[tuple[int, list[list[str]], list[int]]]:
        """Yields (offset, rows, lines) with at most `chunk_size` non-blank rows each."""
        rows: list[list[str]] = []
        lines: list[int] = []
        offset = 0
        for row in self.reader:
            if not any(cell.strip() for cell in row):
                continue
            self.row += 1
            if len(row) > len(self.header):
                raise InputFileError(
                    self.path,
                    f"{len(row)} values but the header has {len(self.header)} columns",
                    row=self.row,
                    line=self.reader.line_num,
                )
            rows.append(row)
            lines.append(self.reader.line_num)
            if len(rows) == chunk_size:
                yield offset, rows, lines
                offset += len(rows)
                rows, lines = [], []
        if rows:
            yield offset, rows, lines

    def column(self, name: str, rows, lines, offset: int) -> np.ndarray:
        j = self.columns[name]
        cells = [row[j] if j < len(row) else "" for row in rows]
        try:
            # Fast path; the slow one below only runs to locate the bad cell.
            return np.asarray(cells, dtype=np.float64)
        except ValueError:
            pass
        out = np.empty(len(cells))
        for i, cell in enumerate(cells):
            out[i] = self._number(cell, name, offset + i + 1, lines[i], rows[i])
        return out  # pragma: no cover (NumPy refused something float() accepts)

    def _number(self, cell: str, name: str, row: int, line: int, cells) -> float:
        text = cell.strip()
        if not text:
            why = "missing value" if self.columns[name] >= len(cells) else "empty value"
            raise InputFileError(self.path, why, row=row, line=line, column=name)
        try:
            return float(text)
        except ValueError:
            raise InputFileError(
                self.path, f"cannot read {text!r} as a number", row=row, line=line, column=name
            ) from None


def _required(need_duration: bool) -> tuple[str, ...]:
    return FIELDS if need_duration else tuple(f for f in FIELDS if f != "duration")


def _without_duration(problem: SegmentProblem, need_duration: bool) -> SegmentProblem:
    """Where the duration is not needed (it is searched for), it reads as 1 whatever the file
    holds, so that a missing or invalid value is not an error."""
    if need_duration:
        return problem
    return problem._replace(duration=np.ones_like(problem.p0))


def _csv_segment_chunks(path, chunk_size: int, need_duration: bool) -> Iterator[SegmentChunk]:
    with _open(path) as handle:
        table = _CsvTable(path, _required(need_duration), handle)
        has_id = ID_COLUMN in table.columns
        any_rows = False
        for offset, rows, lines in table.chunks(chunk_size):
            any_rows = True
            problem = SegmentProblem(*(
                table.column(name, rows, lines, offset)
                if name in _required(need_duration) else np.ones(len(rows))
                for name in FIELDS
            ))  # fmt: skip
            if has_id:
                j = table.columns[ID_COLUMN]
                ids = [row[j].strip() if j < len(row) else "" for row in rows]
            else:
                ids = list(range(offset, offset + len(rows)))
            problem = _without_duration(problem, need_duration)
            yield SegmentChunk(offset, _validated(path, problem, offset, lines), ids)
        if not any_rows:
            raise InputFileError(path, "no data rows after the header (the batch is empty)")


# ---------------------------------------------------------------------------------------------
# JSON segments


def _json_number(path, value: Any, row: int, column: str) -> float:
    if isinstance(value, bool) or value is None or isinstance(value, list | dict):
        what = "null" if value is None else type(value).__name__
        what = {"bool": "a boolean", "list": "a list", "dict": "an object"}.get(what, what)
        raise InputFileError(path, f"expected a number, got {what}", row=row, column=column)
    if isinstance(value, int | float):
        return float(value)
    try:
        return float(str(value).strip())
    except ValueError:
        raise InputFileError(
            path, f"cannot read {value!r} as a number", row=row, column=column
        ) from None


def _load_json(path) -> Any:
    with _open(path) as handle:
        text = handle.read()
    if not text.strip():
        raise InputFileError(path, "the file is empty")
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputFileError(
            path, f"invalid JSON: {err.msg} (column {err.colno})", line=err.lineno
        ) from None


def _json_records(path, need_duration: bool = True) -> tuple[dict[str, list], int]:
    """Columns of a JSON segment file as lists, and the number of rows."""
    data = _load_json(path)
    required = _required(need_duration)
    if isinstance(data, list):
        if not data:
            raise InputFileError(path, "the list of segments is empty (the batch is empty)")
        columns: dict[str, list] = {name: [] for name in (*FIELDS, ID_COLUMN)}
        for i, record in enumerate(data):
            if not isinstance(record, dict):
                raise InputFileError(
                    path, f"expected an object, got {type(record).__name__}", row=i + 1
                )
            for name in FIELDS:
                if name not in required:
                    columns[name].append(1.0)
                    continue
                if name not in record:
                    raise InputFileError(path, "missing key", row=i + 1, column=name)
                columns[name].append(record[name])
            columns[ID_COLUMN].append(record.get(ID_COLUMN))
        if all(v is None for v in columns[ID_COLUMN]):
            del columns[ID_COLUMN]
        return columns, len(data)
    if isinstance(data, dict):
        missing = [name for name in required if name not in data]
        if missing:
            raise InputFileError(
                path,
                f"missing key(s) {', '.join(missing)} (expected a list of objects or an object "
                "of column lists)",
                column=missing[0],
            )
        columns = {k: data[k] for k in (*required, ID_COLUMN) if k in data}
        for name, values in columns.items():
            if not isinstance(values, list):
                raise InputFileError(path, "expected a list of values", column=name)
        n = len(columns[FIELDS[0]])
        for name, values in columns.items():
            if len(values) != n:
                raise InputFileError(
                    path,
                    f"has {len(values)} values but {FIELDS[0]} has {n}",
                    column=name,
                )
        if n == 0:
            raise InputFileError(path, "the columns are empty (the batch is empty)")
        if not need_duration:
            columns["duration"] = [1.0] * n
        return columns, n
    raise InputFileError(
        path, f"expected a list of objects or an object of column lists, got {type(data).__name__}"
    )


def _json_segment_chunks(path, chunk_size: int, need_duration: bool) -> Iterator[SegmentChunk]:
    # The standard library has no streaming JSON parser: the file is read whole, then chunked.
    columns, n = _json_records(path, need_duration)
    for offset in range(0, n, chunk_size):
        stop = min(offset + chunk_size, n)
        problem = SegmentProblem(
            *(
                np.array(
                    [
                        _json_number(path, v, offset + i + 1, name)
                        for i, v in enumerate(columns[name][offset:stop])
                    ],
                    dtype=np.float64,
                )
                for name in FIELDS
            )
        )
        if ID_COLUMN in columns:
            ids = list(columns[ID_COLUMN][offset:stop])
        else:
            ids = list(range(offset, stop))
        problem = _without_duration(problem, need_duration)
        yield SegmentChunk(offset, _validated(path, problem, offset, None), ids)


# ---------------------------------------------------------------------------------------------
# Public readers and writers


def iter_segment_chunks(
    path: str | os.PathLike, chunk_size: int, *, need_duration: bool = True
) -> Iterator[SegmentChunk]:
    """Reads a segment file in chunks of at most `chunk_size` rows, validating each chunk.

    CSV files are streamed (memory grows with `chunk_size`, not with the file); JSON files are
    parsed whole and then chunked. The chunks put together equal `read_segments(path)`.

    Args:
      path: a .csv or .json segment file.
      chunk_size: rows per chunk, >= 1.
      need_duration: False where durations are searched for (`minimum_duration`): the
        duration column may be missing and reads as 1.

    Yields:
      `SegmentChunk(offset, problem, ids)` with float64 NumPy arrays of shape (n,), n <=
      `chunk_size`.

    Raises:
      InputFileError: naming the file, row and column (missing column, a value that is not a
        number, an empty file, or a value rejected by `check_segment_problem`). In a CSV file an
        error in a later chunk is raised when that chunk is reached.
    """
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if _kind(path) == "csv":
        return _csv_segment_chunks(path, int(chunk_size), need_duration)
    return _json_segment_chunks(path, int(chunk_size), need_duration)


def read_segments(path: str | os.PathLike) -> tuple[SegmentProblem, list]:
    """Reads and validates a whole segment file (.csv or .json).

    Args:
      path: a file with the columns (CSV) or keys (JSON) p0, v0, a0, p1, v1, a1, duration,
        vmax, amax, jmax in any order; other columns are ignored except `id`.

    Returns:
      `(problem, ids)`: a `SegmentProblem` of float64 NumPy arrays of shape (N,), and the N
      row ids (the `id` column, or the 0-based row indices 0..N-1 when there is none).

    Raises:
      InputFileError: a `ValueError` naming the file, row and column, for example
        ``segments.csv, row 3 (line 4), column v0: |v0| = 900 exceeds vmax = 800``.

    >>> import os, tempfile
    >>> d = tempfile.mkdtemp()
    >>> f = os.path.join(d, "s.csv")
    >>> with open(f, "w") as out:
    ...     _ = out.write("id,p0,v0,a0,p1,v1,a1,duration,vmax,amax,jmax\\n"
    ...                   "a,100,300,-350,-800,-50,0,6,800,400,200\\n")
    >>> problem, ids = read_segments(f)
    >>> problem.a0, ids
    (array([-350.]), ['a'])
    """
    chunks = list(iter_segment_chunks(path, 1 << 62))
    chunk = chunks[0]
    return chunk.problem, chunk.ids


def _py(x: Any) -> Any:
    """An id as a JSON-ready Python value."""
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(str(x))
    return x


def _text(a: np.ndarray) -> np.ndarray:
    """Array values as text: floats in their shortest round-trip form, booleans true/false."""
    if a.dtype == np.bool_:
        return np.where(a, "true", "false")
    # NumPy's str of a float is the shortest string that reads back to the same value in its
    # own dtype (0.1 for float32 0.1, not 0.10000000149011612); nan, inf and -inf as such.
    return a.astype(str)


class PlanWriter:
    """Writes plans to a .json or .csv file chunk by chunk (see `write_plans` for the layout).

    The records go to `<path>.partial` and the file is renamed to `path` by `close()`, so a run
    that stops half-way leaves no truncated output. Use as a context manager: on an exception
    the partial file is removed.

    Args:
      path: output file, .json or .csv (the parent folder must exist).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        self.kind = _kind(path)
        self.partial = self.path + ".partial"
        self.handle = _open(self.partial, "w")
        self.columns: list[tuple[str, int]] | None = None
        self.count = 0
        if self.kind == "json":
            self.handle.write("[")

    def write(self, ids: Sequence[Any], plan_fields: Mapping[str, Any]) -> None:
        """Appends len(ids) records; every field has leading dimension len(ids)."""
        n = len(ids)
        arrays = {}
        for name, value in plan_fields.items():
            a = np.asarray(value)
            if a.ndim not in (1, 2) or a.shape[0] != n:
                raise ValueError(
                    f"plan field {name!r} must have shape ({n},) or ({n}, m), got {a.shape}"
                )
            arrays[name] = a
        columns = [(k, a.shape[1] if a.ndim == 2 else 0) for k, a in arrays.items()]
        if self.columns is None:
            self.columns = columns
            if self.kind == "csv":
                header = [ID_COLUMN]
                for name, m in columns:
                    header += [f"{name}_{k}" for k in range(m)] if m else [name]
                self.handle.write(",".join(header) + "\n")
        elif columns != self.columns:
            raise ValueError(f"plan fields changed between chunks: {columns} != {self.columns}")
        texts = {k: _text(a).tolist() for k, a in arrays.items()}
        lines = []
        if self.kind == "csv":
            buffer = io.StringIO()
            writer = csv.writer(buffer, lineterminator="\n")
            for i in range(n):
                row = [str(_py(ids[i]))]
                for (_, m), values in zip(columns, texts.values(), strict=True):
                    row += values[i] if m else [values[i]]
                writer.writerow(row)
            self.handle.write(buffer.getvalue())
        else:

            def number(t: str) -> str:
                # JSON has no NaN or inf.
                return "null" if t in ("nan", "inf", "-inf") else t

            for i in range(n):
                parts = [f"{json.dumps(ID_COLUMN)}: {json.dumps(_py(ids[i]))}"]
                for (name, m), values in zip(columns, texts.values(), strict=True):
                    v = values[i]
                    v = "[" + ", ".join(map(number, v)) + "]" if m else number(v)
                    parts.append(f"{json.dumps(name)}: {v}")
                lines.append("{" + ", ".join(parts) + "}")
            if lines:
                self.handle.write(("\n " if self.count == 0 else ",\n ") + ",\n ".join(lines))
        self.count += n

    def close(self) -> None:
        """Finishes the file and moves it to `path`."""
        if self.kind == "json":
            self.handle.write("\n]\n" if self.count else "]\n")
        self.handle.close()
        os.replace(self.partial, self.path)

    def abort(self) -> None:
        """Closes and removes the partial file."""
        self.handle.close()
        if os.path.exists(self.partial):
            os.remove(self.partial)

    def __enter__(self) -> PlanWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_plans(
    path: str | os.PathLike, ids: Sequence[Any], plan_fields: Mapping[str, Any]
) -> None:
    """Writes one record per row to a .json or .csv file.

    Arrays of shape (N,) become one value per record; arrays of shape (N, m) (for example the
    Bernstein coefficients `coeffs`, (N, degree+1)) become a list in JSON and the columns
    `coeffs_0`..`coeffs_{m-1}` in CSV. Booleans are `true`/`false`. Floats are written in their
    shortest form that reads back to the same value of their dtype; in JSON a non-finite value
    is `null` (JSON has no NaN or inf), in CSV it is `nan`, `inf` or `-inf`. JSON files are a
    list of objects, one per line.

    Args:
      path: output file, .json or .csv (the parent folder must exist).
      ids: N row ids, written first as the `id` column.
      plan_fields: name -> array with leading dimension N, for example `coeffs`,
        `peak_acceleration`, `feasible`, `max_violation`.
    """
    with PlanWriter(path) as writer:
        writer.write(ids, plan_fields)


_INDEXED = re.compile(r"^(.*)_(\d+)$")


def read_plans(path: str | os.PathLike) -> tuple[list, dict[str, np.ndarray]]:
    """Reads a file written by `write_plans`.

    Returns:
      `(ids, fields)`: ids as written (strings in CSV), and name -> NumPy array of shape (N,)
      or (N, m); `name_0`..`name_{m-1}` CSV columns are put back together, `true`/`false`
      become booleans, JSON nulls become NaN.
    """
    if _kind(path) == "json":
        records = _load_json(path)
        if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
            raise InputFileError(path, "expected a list of objects")
        ids = [r.get(ID_COLUMN) for r in records]
        names = [k for k in (records[0] if records else {}) if k != ID_COLUMN]
        fields = {}
        for name in names:
            values = [r.get(name) for r in records]
            if all(isinstance(v, bool) for v in values):
                fields[name] = np.array(values, dtype=bool)
            else:
                fields[name] = np.array(
                    [
                        [math.nan if x is None else x for x in v]
                        if isinstance(v, list)
                        else (math.nan if v is None else v)
                        for v in values
                    ],
                    dtype=np.float64,
                )
        return ids, fields
    with _open(path) as handle:
        rows = [row for row in csv.reader(handle) if row]
    if not rows:
        raise InputFileError(path, "the file is empty")
    header, body = rows[0], rows[1:]
    columns = {name: [row[j] for row in body] for j, name in enumerate(header)}
    ids = columns.pop(ID_COLUMN, list(range(len(body))))
    groups: dict[str, list[str]] = {}
    for name in columns:
        m = _INDEXED.match(name)
        groups.setdefault(m.group(1) if m else name, []).append(name)
    fields = {}
    for base, names in groups.items():

        def parse(cells):
            if all(c in ("true", "false") for c in cells):
                return np.array([c == "true" for c in cells], dtype=bool)
            return np.array(cells, dtype=np.float64)

        if len(names) == 1 and names[0] == base:
            fields[base] = parse(columns[base])
        else:
            fields[base] = np.stack([parse(columns[n]) for n in names], axis=1)
    return ids, fields


# ---------------------------------------------------------------------------------------------
# Paths


def read_path(path: str | os.PathLike, *, need_times: bool = True) -> PathData:
    """Reads a sampled multi-joint path from a CSV file.

    The file has a `t` column (strictly increasing times) and one column per joint; columns
    `v_<name>` and `a_<name>` give known velocities and accelerations at the samples (for
    all joints or for none); `j_<name>` columns are ignored, so that a file written by
    `write_samples` reads back. Values are validated with `check_path`; errors name the file,
    row and column.

    Args:
      path: a .csv file.
      need_times: False for a path to be retimed (`jaxqpso.retime_path`): the `t` column may
        be missing, and then `times` is None.

    Returns:
      `PathData(times, positions, names, velocities, accelerations)` of float64 NumPy
      arrays: times (K+1,), positions (K+1, J), velocities and accelerations (K+1, J) or None.

    >>> import os, tempfile
    >>> f = os.path.join(tempfile.mkdtemp(), "p.csv")
    >>> with open(f, "w") as out:
    ...     _ = out.write("t,q1,q2\\n0,0,1\\n0.5,1,2\\n1,3,2\\n")
    >>> data = read_path(f)
    >>> data.names, data.positions.shape
    (['q1', 'q2'], (3, 2))
    """
    if _kind(path) != "csv":
        raise InputFileError(path, "path files must be .csv")
    with _open(path) as handle:
        table = _CsvTable(path, ("t",) if need_times else (), handle)
        chunks = list(table.chunks(1 << 62))
    header = [h for h in table.header if h]
    # v_/a_ columns of a joint are its known states; j_ (jerk) columns, as `write_samples`
    # writes them, are not used.
    derived = {
        h for h in header if h[:2] in ("v_", "a_", "j_") and h[2:] != "t" and h[2:] in table.columns
    }
    names = [h for h in header if h != "t" and h not in derived]
    if not names:
        raise InputFileError(path, "no joint columns besides t", line=table.header_line)
    if not chunks:
        raise InputFileError(path, "no data rows after the header")
    _, rows, lines = chunks[0]
    if len(rows) < 2:
        raise InputFileError(
            path,
            f"a path needs at least 2 samples (1 segment), got {len(rows)}",
            row=1,
            line=lines[0],
        )

    def block(columns: list[str]) -> np.ndarray:
        return np.stack([table.column(c, rows, lines, 0) for c in columns], axis=1)

    has_times = "t" in table.columns
    # Without times (a path to retime) the sample index stands in for the check below.
    times = table.column("t", rows, lines, 0) if has_times else np.arange(len(rows), dtype=float)
    positions = block(names)
    extra = {}
    for prefix, label in (("v_", "velocities"), ("a_", "accelerations")):
        wanted = [prefix + n for n in names]
        present = [c for c in wanted if c in table.columns]
        if present and len(present) != len(wanted):
            missing = [c for c in wanted if c not in table.columns]
            raise InputFileError(
                path,
                f"known {label} must be given for all joints or none; missing {', '.join(missing)}",
                column=missing[0],
                line=table.header_line,
            )
        extra[label] = block(wanted) if present else None
    columns = {"times": ["t"], "positions": names}
    columns["velocities"] = ["v_" + n for n in names]
    columns["accelerations"] = ["a_" + n for n in names]
    try:
        checked = check_path(
            times, positions, extra["velocities"], extra["accelerations"], dtype=np.float64
        )
    except InvalidInputError as err:
        i = err.index[0] if err.index else None
        j = err.index[1] if err.index and len(err.index) > 1 else 0
        raise InputFileError(
            path,
            err.reason,
            row=None if i is None else i + 1,
            line=None if i is None else lines[i],
            column=columns.get(err.field, [err.field])[j],
        ) from None
    return PathData(
        checked.times if has_times else None, checked.positions, names, checked.velocities,
        checked.accelerations,
    )


def write_samples(
    path: str | os.PathLike, t: Any, names: Sequence[str], columns: Mapping[str, Any]
) -> None:
    """Writes sampled trajectories to CSV: a `t` column, then `<prefix><name>` per joint.

    Args:
      path: a .csv file.
      t: (S,) sample times.
      names: the J joint names.
      columns: prefix -> (S, J) array, for example {"": positions, "v_": velocities,
        "a_": accelerations, "j_": jerks}; the empty prefix gives the bare joint names, as in
        the files `read_path` reads.
    """
    if _kind(path) != "csv":
        raise InputFileError(path, "sample files must be .csv")
    t = np.asarray(t)
    blocks = {p: np.asarray(a) for p, a in columns.items()}
    for p, a in blocks.items():
        if a.shape != (t.shape[0], len(names)):
            raise ValueError(
                f"samples {p or 'positions'!r} must have shape ({t.shape[0]}, {len(names)}), "
                f"got {a.shape}"
            )
    with _open(path, "w") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["t"] + [p + n for p in blocks for n in names])
        table = np.concatenate([_text(t)[:, None]] + [_text(a) for a in blocks.values()], axis=1)
        writer.writerows(table.tolist())
