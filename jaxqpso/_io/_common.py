"""What the readers and writers share: `InputFileError`, file kinds, opening files, checking
the values read, and values as text."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from jaxqpso._problem import FIELDS, SegmentProblem
from jaxqpso._validate import InvalidInputError, check_segment_problem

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
        # One line whatever the file holds: line breaks and other control characters from
        # the file's cells are shown escaped, as in Python's repr.
        message = ", ".join(where) + ": " + reason
        ValueError.__init__(self, "".join(
            c if c.isprintable() else repr(c)[1:-1] for c in message
        ))  # fmt: skip
        self.field = column or ""
        self.index = None if row is None else (row - 1,)
        self.reason = reason


class SegmentChunk(NamedTuple):
    """One chunk of a segment file.

    Attributes:
      offset: global 0-based index of the chunk's first row.
      problem: `SegmentProblem` of float64 NumPy arrays of shape (n,).
      ids: the `id` column's values (strings in CSV, as written in JSON), or the global row
        numbers (from 1, as in error messages) when the file has no `id` column.
    """

    offset: int
    problem: SegmentProblem
    ids: list


def file_kind(path: str | os.PathLike) -> str:
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in (".csv", ".json"):
        raise InputFileError(
            path, f"unknown file type {ext or '(no extension)'!r}; expected .csv or .json"
        )
    return ext[1:]


def open_text(path: str | os.PathLike, mode: str = "r"):
    try:
        # utf-8-sig: spreadsheet programs write a byte-order mark before the header.
        return open(path, mode, newline="", encoding="utf-8-sig" if "r" in mode else "utf-8")
    except OSError as err:
        raise InputFileError(path, f"cannot open file ({err.strerror or err})") from None


def validated(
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



def required_fields(need_duration: bool) -> tuple[str, ...]:
    return FIELDS if need_duration else tuple(f for f in FIELDS if f != "duration")


def without_duration(problem: SegmentProblem, need_duration: bool) -> SegmentProblem:
    """Where the duration is not needed (it is searched for), it reads as 1 whatever the file
    holds, so that a missing or invalid value is not an error."""
    if need_duration:
        return problem
    return problem._replace(duration=np.ones_like(problem.p0))


def py_value(x: Any) -> Any:
    """An id as a JSON-ready Python value."""
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(str(x))
    return x


def as_text(a: np.ndarray) -> np.ndarray:
    """Array values as text: floats in their shortest round-trip form, booleans true/false."""
    if a.dtype == np.bool_:
        return np.where(a, "true", "false")
    # NumPy's str of a float is the shortest string that reads back to the same value in its
    # own dtype (0.1 for float32 0.1, not 0.10000000149011612); nan, inf and -inf as such.
    return a.astype(str)


