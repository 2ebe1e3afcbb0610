"""Plan files: written chunk by chunk into `<path>.partial` and renamed when complete, with an
optional checkpoint so that an interrupted run can be resumed; and read back."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from jaxqpso._io._common import ID_COLUMN, InputFileError, as_text, file_kind, open_text, py_value
from jaxqpso._io._json import load_json


class PlanWriter:
    """Writes plans to a .json or .csv file chunk by chunk (see `write_plans` for the layout).

    The records go to `<path>.partial` and the file is renamed to `path` by `close()`, so a run
    that stops half-way leaves no truncated output. Use as a context manager: on an exception
    the partial file is removed, unless the writer keeps a checkpoint.

    With `checkpoint` (a JSON-ready dict that identifies the run: its input and options), every
    `write` ends by flushing the partial file to disk and then recording in
    `<path>.checkpoint` how many records and bytes of it are complete, with the identity and
    the caller's `state`. An interrupted run keeps both files; `PlanWriter.resume` opens them
    again, cuts the partial file back to the last complete write (a write cut short by a crash
    is dropped) and appends from there.

    Args:
      path: output file, .json or .csv (the parent folder must exist).
      checkpoint: the run's identity, or None for no checkpoint.
    """

    def __init__(self, path: str | os.PathLike, *, checkpoint: dict | None = None):
        self.path = os.fspath(path)
        self.kind = file_kind(path)
        self.partial = self.path + ".partial"
        self.checkpoint_path = self.path + ".checkpoint"
        self.identity = checkpoint
        try:
            self.handle = open(self.partial, "wb")
        except OSError as err:
            why = f"cannot open file ({err.strerror or err})"
            raise InputFileError(self.partial, why) from None
        self.columns: list[tuple[str, int]] | None = None
        self.count = 0
        if os.path.exists(self.checkpoint_path):
            os.remove(self.checkpoint_path)  # a stale checkpoint of an earlier run
        if self.kind == "json":
            self._put("[")

    @classmethod
    def resume(cls, path: str | os.PathLike, identity: dict) -> tuple[PlanWriter, dict]:
        """Reopens an interrupted run's partial file at its last checkpoint.

        Returns:
          `(writer, state)`: the writer, positioned after `state["rows"]` records, and the
          state saved with them.

        Raises:
          ValueError: there is no checkpoint, or it belongs to another input or other options.
        """
        path = os.fspath(path)
        ckpt, partial = path + ".checkpoint", path + ".partial"
        if not (os.path.exists(ckpt) and os.path.exists(partial)):
            raise ValueError(f"no checkpoint to resume from ({ckpt} and {partial} are needed)")
        try:
            with open(ckpt, encoding="utf-8") as f:
                saved = json.load(f)
            size = int(saved["bytes"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{ckpt} cannot be read ({err})") from None
        if saved.get("identity") != json.loads(json.dumps(identity)):
            changed = [k for k in identity if saved.get("identity", {}).get(k) != identity[k]]
            raise ValueError(
                f"{ckpt} belongs to another run (different {', '.join(changed) or 'identity'}): "
                "run without --resume to start again"
            )
        if os.path.getsize(partial) < size:
            raise ValueError(f"{partial} is shorter than its checkpoint says: start again")
        writer = cls.__new__(cls)
        writer.path, writer.kind, writer.partial = path, file_kind(path), partial
        writer.checkpoint_path, writer.identity = ckpt, identity
        writer.handle = open(partial, "r+b")
        writer.handle.truncate(size)  # drop a write that a crash cut short
        writer.handle.seek(size)
        writer.columns = [tuple(c) for c in saved["columns"]] if saved["columns"] else None
        writer.count = int(saved["rows"])
        return writer, {"rows": writer.count, **saved.get("state", {})}

    def _put(self, text: str) -> None:
        self.handle.write(text.encode("utf-8"))

    def _save_checkpoint(self, state: dict | None) -> None:
        self.handle.flush()
        os.fsync(self.handle.fileno())
        record = {
            "identity": self.identity,
            "rows": self.count,
            "bytes": self.handle.tell(),
            "columns": self.columns,
            "state": state or {},
        }
        tmp = self.checkpoint_path + ".tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(record, f)
        os.replace(tmp, self.checkpoint_path)

    def write(
        self, ids: Sequence[Any], plan_fields: Mapping[str, Any], *, state: dict | None = None
    ) -> None:
        """Appends len(ids) records; every field has leading dimension len(ids). With a
        checkpoint, `state` (JSON-ready) is saved with it and returned by `resume`."""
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
                self._put(",".join(header) + "\n")
        elif columns != self.columns:
            raise ValueError(f"plan fields changed between chunks: {columns} != {self.columns}")
        texts = {k: as_text(a).tolist() for k, a in arrays.items()}
        lines = []
        if self.kind == "csv":
            buffer = io.StringIO()
            writer = csv.writer(buffer, lineterminator="\n")
            for i in range(n):
                row = [str(py_value(ids[i]))]
                for (_, m), values in zip(columns, texts.values(), strict=True):
                    row += values[i] if m else [values[i]]
                writer.writerow(row)
            self._put(buffer.getvalue())
        else:

            def number(t: str) -> str:
                # JSON has no NaN or inf.
                return "null" if t in ("nan", "inf", "-inf") else t

            for i in range(n):
                parts = [f"{json.dumps(ID_COLUMN)}: {json.dumps(py_value(ids[i]))}"]
                for (name, m), values in zip(columns, texts.values(), strict=True):
                    v = values[i]
                    v = "[" + ", ".join(map(number, v)) + "]" if m else number(v)
                    parts.append(f"{json.dumps(name)}: {v}")
                lines.append("{" + ", ".join(parts) + "}")
            if lines:
                self._put(("\n " if self.count == 0 else ",\n ") + ",\n ".join(lines))
        self.count += n
        if self.identity is not None:
            self._save_checkpoint(state)

    def close(self) -> None:
        """Finishes the file and moves it to `path`."""
        if self.kind == "json":
            self._put("\n]\n" if self.count else "]\n")
        self.handle.close()
        os.replace(self.partial, self.path)
        if os.path.exists(self.checkpoint_path):
            os.remove(self.checkpoint_path)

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
        elif self.identity is not None:
            self.handle.close()  # partial file and checkpoint are kept for a resume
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
    if file_kind(path) == "json":
        records = load_json(path)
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
    with open_text(path) as handle:
        rows = [row for row in csv.reader(handle) if row]
    if not rows:
        raise InputFileError(path, "the file is empty")
    header, body = rows[0], rows[1:]
    columns = {name: [row[j] for row in body] for j, name in enumerate(header)}
    ids = columns.pop(ID_COLUMN, list(range(1, len(body) + 1)))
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


