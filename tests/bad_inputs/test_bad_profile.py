"""Bad input-profile CSVs through the real ``scmil simulate``: exit 2, no traceback, the file and
the line / column named; nothing simulated, nothing written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bad_inputs.common import LATIN1

# (id, file content, what the message must name besides the file)
CASES = [
    ("empty", b"", ("empty profile",)),
    ("comments-only", b"# nothing here\n", ("empty profile",)),
    ("first-column-not-time", b"t,T_driver\n0,1\n", (":1", "column 1 must be 'time'")),
    ("bad-signal-name", b"time,T driver\n0,1\n", (":1", "column 2", "invalid signal name")),
    ("repeated-column", b"time,Fx,Fx\n0,1,2\n", (":1", "column 3 repeats signal 'Fx'")),
    ("no-data-rows", b"time,Fx\n", ("no data rows",)),
    ("ragged-row", b"time,Fx\n0,1\n1,2,3\n", (":3", "3 columns, the header has 2")),
    ("not-a-number", b"time,Fx\n0,1\n1,abc\n", (":3", "column 2 (Fx)", "'abc' is not a number")),
    ("nan-cell", b"time,Fx\n0,1\n1,nan\n", (":3", "column 2 (Fx)", "not finite")),
    ("inf-cell", b"time,Fx\n0,1\n1,-inf\n", (":3", "not finite")),
    ("time-not-increasing", b"time,Fx\n0,1\n2,1\n1,1\n", (":4", "does not increase")),
    ("time-repeated", b"time,Fx\n0,1\n0,2\n", (":3", "does not increase")),
    ("latin-1", b"time,T_driver\n0,1\n" + LATIN1, (":3", "not UTF-8")),
    ("binary", b"time,Fx\n\x00\x01\x02", ("NUL byte",)),
    ("stray-quote", b'time,Fx\n0,"' + b"1" * 140_000 + b"\n", ("malformed CSV",)),
    ("end-time-1e12", b"time,T_driver\n0,0\n1e12,1\n", ("time", "out of range", "86400")),
]


@pytest.mark.parametrize(("content", "names"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_profile(scmil, tmp_path: Path, content: bytes, names: tuple[str, ...]) -> None:
    path = tmp_path / "profile.csv"
    path.write_bytes(content)
    out = tmp_path / "out"
    scmil.error("simulate", path, "--out", out, "-q", names=(str(path), *names))
    assert not (out / "timeseries.csv").exists()


def _folder(p: Path) -> Path:
    p.mkdir()
    return p


def _fifo(p: Path) -> Path:
    os.mkfifo(p)
    return p


@pytest.mark.parametrize(("make", "names"), [
    (lambda p: p, ("profile CSV not found",)),
    (_folder, ("is a folder",)),
    (_fifo, ("not a regular file",)),
], ids=["missing", "directory", "fifo"])
def test_bad_profile_path(scmil, tmp_path: Path, make, names: tuple[str, ...]) -> None:
    path = make(tmp_path / "profile.csv")
    scmil.error("simulate", path, "--out", tmp_path / "out", "-q", names=(str(path), *names))


def test_column_that_drives_nothing(plant_fmus, scmil, tmp_path: Path) -> None:
    path = tmp_path / "profile.csv"
    path.write_text("time,T_drive\n0,0\n1,1\n")
    scmil.error("simulate", path, "--out", tmp_path / "out", "-q",
                names=("profile column 'T_drive'", "no free input", "T_driver"))
