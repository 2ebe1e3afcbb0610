"""The file readers under hypothesis: random bytes, cut lines, huge numbers, odd encodings and
other delimiters. A reader either reads the file or raises `InputFileError` naming the file; the
CLI (`plan --check`, which reads and validates without planning) never shows a traceback: it exits
0 or 2, and on 2 prints one line that starts with the file's name. A file separated by
semicolons or tabs gets a delimiter hint.

Fixed seeds (`derandomize=True`) keep the examples the same on every run.
"""

import os
import tempfile

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from jaxqpso import cli
from jaxqpso._io import InputFileError, iter_segment_chunks, read_path
from jaxqpso._problem import FIELDS

HEADER = ",".join(FIELDS)
VALID_CSV = f"id,{HEADER}\na,100,300,-350,-800,-50,0,6,800,400,200\nb,0,0,0,1,0,0,2,2,3,10\n"
VALID_JSON = (
    '[{"id": "a", "p0": 100, "v0": 300, "a0": -350, "p1": -800, "v1": -50, "a1": 0,'
    ' "duration": 6, "vmax": 800, "amax": 400, "jmax": 200}]'
)
VALID_PATH = "t,q1,q2\n0,0,1\n0.5,0.2,1.1\n1,0.5,1.5\n"
SETTINGS = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# Cells that stress number parsing: huge, tiny, non-finite, localised, and not numbers at all.
ODD_CELLS = st.sampled_from([
    "1e999", "-1e999", "9" * 400, "1e-400", "nan", "inf", "0x10", "1,5", "1_000", "", " ",
    "\x00", "\u00e9", "null", "true", "[]", "{}", '"', "1e308", "-0", "+5", "١٢",
])  # fmt: skip


def _write(data: bytes, ext: str) -> str:
    fd, path = tempfile.mkstemp(suffix=ext)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return path


def _check_cli(path: str, capsys) -> None:
    """`jaxqpso plan FILE --check`: exit 0, or 2 with one line naming the file."""
    out = path + ".out.json"
    try:
        status = cli.main(["--no-cache", "plan", path, "-o", out, "--check"])
        captured = capsys.readouterr()
        assert status in (0, 2), (status, captured)
        if status == 2:
            lines = captured.err.strip().splitlines()
            assert len(lines) == 1, captured.err
            assert lines[0].startswith(f"jaxqpso plan: error: {path}"), lines[0]
        assert not os.path.exists(out)  # --check writes nothing
    finally:
        os.remove(path)


def _read_segments(path: str) -> None:
    try:
        for _ in iter_segment_chunks(path, 3):
            pass
    except InputFileError as err:
        assert str(err).startswith(path), err


@SETTINGS
@given(data=st.binary(max_size=300), ext=st.sampled_from([".csv", ".json"]))
@example(data=b"\x00\x0b\x00", ext=".csv")  # a vertical tab: a line break to str.splitlines
@example(data="p0;v0\n1;2\n".encode("utf-16"), ext=".csv")
@example(data=b"[" * 100_000, ext=".json")  # nested past the parser's stack
@example(data=b'[{"p0": 1' + b"0" * 5000 + b"}]", ext=".json")  # more digits than int() takes
def test_random_bytes_never_crash(data, ext, capsys):
    path = _write(data, ext)
    _read_segments(path)
    _check_cli(path, capsys)


@SETTINGS
@given(
    base=st.sampled_from([VALID_CSV, VALID_JSON]),
    cut=st.integers(0, 400),
    cell=ODD_CELLS,
    where=st.integers(0, 400),
    encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1", "cp1252"]),
    delimiter=st.sampled_from([",", ";", "\t", "|"]),
)
def test_mutated_files_never_crash(base, cut, cell, where, encoding, delimiter, capsys):
    """A valid file cut short, with an odd cell spliced in, another delimiter, another
    encoding: read or refused with a message naming the file."""
    ext = ".json" if base.startswith("[") else ".csv"
    text = base.replace(",", delimiter) if ext == ".csv" else base
    text = text[: max(cut, 1)] if cut < len(text) else text
    where = min(where, len(text))
    text = text[:where] + cell + text[where:]
    try:
        data = text.encode(encoding)
    except UnicodeEncodeError:
        data = text.encode("utf-8")
    path = _write(data, ext)
    _read_segments(path)
    _check_cli(path, capsys)


@SETTINGS
@given(data=st.one_of(st.binary(max_size=200), st.text(max_size=200).map(str.encode)),
       splice=ODD_CELLS, where=st.integers(0, 60))  # fmt: skip
def test_path_reader_never_crashes(data, splice, where):
    for raw in (data, (VALID_PATH[:where] + splice + VALID_PATH[where:]).encode()):
        path = _write(raw, ".csv")
        try:
            read_path(path, need_times=bool(where % 2))
        except InputFileError as err:
            assert str(err).startswith(path), err
        finally:
            os.remove(path)


@pytest.mark.parametrize("delimiter,name", [(";", "semicolons"), ("\t", "tabs")])
def test_other_delimiters_get_a_hint(tmp_path, capsys, delimiter, name):
    path = tmp_path / "s.csv"
    path.write_text(VALID_CSV.replace(",", delimiter))
    assert cli.main(["--no-cache", "plan", str(path), "-o", str(tmp_path / "o.json"),
                     "--check"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert f"is the file separated by {name}?" in err and "comma-separated" in err, err


def test_check_counts_valid_rows(tmp_path, capsys):
    path = tmp_path / "s.csv"
    path.write_text(VALID_CSV)
    assert cli.main(["--no-cache", "plan", str(path), "-o", str(tmp_path / "o.json"),
                     "--check"]) == 0  # fmt: skip
    assert f"{path}: 2 valid rows" in capsys.readouterr().out
