"""Reading segment and path files, writing plans: CSV and JSON with the standard library.

Errors are `InputFileError` (a `ValueError`) naming the file, the row and the column. Rows are
counted as a user sees them: data row 1 is the first record after the CSV header (its line in
the file is given too) or the first object of a JSON list.

Segment files have the columns p0, v0, a0, p1, v1, a1, duration, vmax, amax, jmax in any order;
other columns are ignored, except an optional `id` column, which is kept. JSON files hold a list
of objects with those keys or one object of column lists.

The package has one module per format: `_csv` and `_json` read segment files, `_plans` writes
and reads plans, `_paths` reads paths and writes samples; `_common` holds what they share.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

from jaxqpso._io._common import ID_COLUMN, InputFileError, SegmentChunk, file_kind
from jaxqpso._io._csv import csv_segment_chunks
from jaxqpso._io._json import json_segment_chunks
from jaxqpso._io._paths import PathData, read_path, write_samples
from jaxqpso._io._plans import PlanWriter, read_plans, write_plans
from jaxqpso._problem import SegmentProblem

__all__ = [
    "ID_COLUMN", "InputFileError", "PathData", "PlanWriter", "SegmentChunk",
    "iter_segment_chunks", "read_path", "read_plans", "read_segments", "write_plans",
    "write_samples",
]  # fmt: skip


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
    if file_kind(path) == "csv":
        return csv_segment_chunks(path, int(chunk_size), need_duration)
    return json_segment_chunks(path, int(chunk_size), need_duration)


def read_segments(path: str | os.PathLike) -> tuple[SegmentProblem, list]:
    """Reads and validates a whole segment file (.csv or .json).

    Args:
      path: a file with the columns (CSV) or keys (JSON) p0, v0, a0, p1, v1, a1, duration,
        vmax, amax, jmax in any order; other columns are ignored except `id`.

    Returns:
      `(problem, ids)`: a `SegmentProblem` of float64 NumPy arrays of shape (N,), and the N
      row ids (the `id` column, or the row numbers 1..N when there is none).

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


