"""Path files: a `t` column and one column per joint (CSV), and sampled trajectories."""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from jaxqpso._io._common import InputFileError, as_text, file_kind, open_text
from jaxqpso._io._csv import CsvTable
from jaxqpso._validate import InvalidInputError, check_path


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
    if file_kind(path) != "csv":
        raise InputFileError(path, "path files must be .csv")
    with open_text(path) as handle:
        table = CsvTable(path, ("t",) if need_times else (), handle)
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
    if file_kind(path) != "csv":
        raise InputFileError(path, "sample files must be .csv")
    t = np.asarray(t)
    blocks = {p: np.asarray(a) for p, a in columns.items()}
    for p, a in blocks.items():
        if a.shape != (t.shape[0], len(names)):
            raise ValueError(
                f"samples {p or 'positions'!r} must have shape ({t.shape[0]}, {len(names)}), "
                f"got {a.shape}"
            )
    with open_text(path, "w") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["t"] + [p + n for p in blocks for n in names])
        table = np.concatenate(
            [as_text(t)[:, None]] + [as_text(a) for a in blocks.values()], axis=1
        )
        writer.writerows(table.tolist())

