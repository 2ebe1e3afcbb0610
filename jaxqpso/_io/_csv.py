"""CSV segment files, streamed chunk by chunk (memory grows with the chunk, not the file)."""

from __future__ import annotations

import csv
from collections.abc import Iterator, Sequence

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

# Separators a spreadsheet may write instead of commas: a header of one column that holds one of
# these gets a hint instead of a bare "missing columns".
OTHER_DELIMITERS = {";": "semicolons", "\t": "tabs", "|": "vertical bars"}


class CsvTable:
    """A CSV file read row by row: header checked once, numbers parsed per chunk."""

    def __init__(self, path, required: Sequence[str], handle):
        self.path = path
        self.reader = csv.reader(handle)
        header = None
        for row in self._records():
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
            found = ", ".join(h for h in header if h) or "nothing"
            hint = ""
            others = [what for d, what in OTHER_DELIMITERS.items() if d in header[0]]
            if len(header) == 1 and others:
                hint = (f"; the header is one column: is the file separated by {others[0]}? "
                        "jaxqpso reads comma-separated files")  # fmt: skip
            raise InputFileError(
                path,
                f"missing column(s) {', '.join(missing)} in the header (found: {found[:200]})"
                + hint,
                line=self.header_line,
                column=missing[0],
            )
        self.header = header
        self.columns = seen
        self.row = 0

    def _records(self) -> Iterator[list[str]]:
        """The reader's rows, with undecodable bytes and malformed CSV as `InputFileError`."""
        while True:
            try:
                row = next(self.reader)
            except StopIteration:
                return
            except UnicodeDecodeError as err:
                raise InputFileError(
                    self.path,
                    f"the file is not UTF-8 text (byte 0x{err.object[err.start]:02x} cannot be "
                    "decoded); save it as UTF-8 CSV",
                    line=self.reader.line_num + 1,
                ) from None
            except csv.Error as err:
                raise InputFileError(
                    self.path, f"malformed CSV ({err})", line=self.reader.line_num
                ) from None
            yield row

    def chunks(self, chunk_size: int) -> Iterator[tuple[int, list[list[str]], list[int]]]:
        """Yields (offset, rows, lines) with at most `chunk_size` non-blank rows each."""
        rows: list[list[str]] = []
        lines: list[int] = []
        offset = 0
        for row in self._records():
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


def csv_segment_chunks(path, chunk_size: int, need_duration: bool) -> Iterator[SegmentChunk]:
    with open_text(path) as handle:
        table = CsvTable(path, required_fields(need_duration), handle)
        has_id = ID_COLUMN in table.columns
        any_rows = False
        for offset, rows, lines in table.chunks(chunk_size):
            any_rows = True
            problem = SegmentProblem(*(
                table.column(name, rows, lines, offset)
                if name in required_fields(need_duration) else np.ones(len(rows))
                for name in FIELDS
            ))  # fmt: skip
            if has_id:
                j = table.columns[ID_COLUMN]
                ids = [row[j].strip() if j < len(row) else "" for row in rows]
            else:
                ids = list(range(offset + 1, offset + len(rows) + 1))  # row numbers
            problem = without_duration(problem, need_duration)
            yield SegmentChunk(offset, validated(path, problem, offset, lines), ids)
        if not any_rows:
            raise InputFileError(path, "no data rows after the header (the batch is empty)")


