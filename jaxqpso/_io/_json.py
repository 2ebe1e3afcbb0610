"""JSON segment files: a list of objects, or one object of column lists. The standard library
has no streaming parser, so a JSON file is parsed whole and then chunked."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np

from jaxqpso._io._common import (
    ID_COLUMN,
    InputFileError,
    SegmentChunk,
    open_text,
    required_fields,
    validated,
    without_duration,
)
from jaxqpso._problem import FIELDS, SegmentProblem


def _json_number(path, value: Any, row: int, column: str) -> float:
    if isinstance(value, bool) or value is None or isinstance(value, list | dict):
        what = "null" if value is None else type(value).__name__
        what = {"bool": "a boolean", "list": "a list", "dict": "an object"}.get(what, what)
        raise InputFileError(path, f"expected a number, got {what}", row=row, column=column)
    if isinstance(value, int | float):
        try:
            return float(value)
        except OverflowError:
            raise InputFileError(
                path, f"the integer is too large for floating point ({len(str(value))} digits)",
                row=row, column=column,
            ) from None
    try:
        return float(str(value).strip())
    except ValueError:
        raise InputFileError(
            path, f"cannot read {value!r} as a number", row=row, column=column
        ) from None


def load_json(path) -> Any:
    try:
        with open_text(path) as handle:
            text = handle.read()
    except UnicodeDecodeError as err:
        raise InputFileError(
            path,
            f"the file is not UTF-8 text (byte 0x{err.object[err.start]:02x} at position "
            f"{err.start} cannot be decoded); save it as UTF-8",
        ) from None
    if not text.strip():
        raise InputFileError(path, "the file is empty")
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputFileError(
            path, f"invalid JSON: {err.msg} (column {err.colno})", line=err.lineno
        ) from None
    except (ValueError, RecursionError) as err:
        # An integer of more than 4300 digits, or nesting deeper than the parser's stack.
        why = "nested too deeply" if isinstance(err, RecursionError) else str(err)
        raise InputFileError(path, f"invalid JSON: {why}") from None


def _json_records(path, need_duration: bool = True) -> tuple[dict[str, list], int]:
    """Columns of a JSON segment file as lists, and the number of rows."""
    data = load_json(path)
    required = required_fields(need_duration)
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


def json_segment_chunks(path, chunk_size: int, need_duration: bool) -> Iterator[SegmentChunk]:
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
            ids = list(range(offset + 1, stop + 1))  # row numbers
        problem = without_duration(problem, need_duration)
        yield SegmentChunk(offset, validated(path, problem, offset, None), ids)


