"""Result files are written to a temporary name and renamed: a reader sees the old file or the
new one, never half of one, and a failed write leaves the old file and no debris."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from harness.outputs import atomic_path, atomic_write_text, plain_name, prepare_out_dir


def test_reader_never_sees_a_partial_file(tmp_path: Path) -> None:
    """A writer replaces a 2 MB JSON file 30 times while a reader parses it continuously:
    every read is one complete version (a plain ``write_text`` fails this within a few reads:
    the reader sees a truncated file)."""
    path = tmp_path / "metrics.json"
    versions = [json.dumps({"v": i, "pad": "x" * 2_000_000}) for i in range(30)]
    atomic_write_text(path, versions[0])
    seen: set[int] = set()
    errors: list[str] = []
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            try:
                seen.add(json.loads(path.read_text())["v"])
            except ValueError as e:  # a torn read
                errors.append(str(e))

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for text in versions[1:]:
            atomic_write_text(path, text)
    finally:
        done.set()
        reader.join()
    assert not errors and len(seen) >= 2
    assert json.loads(path.read_text())["v"] == 29
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    path.write_text("time,x\n0,1\n")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text("time,x\n0,")
        raise RuntimeError("writer crashed half-way")
    assert path.read_text() == "time,x\n0,1\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["timeseries.csv"]


def test_temporary_name_keeps_the_suffix(tmp_path: Path) -> None:
    """Writers that choose the format from the suffix (matplotlib's savefig) still work."""
    with atomic_path(tmp_path / "figure4.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path and tmp.name.startswith(".")
        tmp.write_bytes(b"png")
    assert (tmp_path / "figure4.png").read_bytes() == b"png"


@pytest.mark.parametrize("name", ["", ".", "..", "a/b", "../x", ".lock"])
def test_plain_name_refuses(name: str) -> None:
    with pytest.raises(ValueError, match="not a plain folder name"):
        plain_name(name, "where")


def test_prepare_out_dir_creates_parents(tmp_path: Path) -> None:
    out = prepare_out_dir(tmp_path / "a" / "b")
    assert out.is_dir() and not list(out.iterdir())  # the probe file is gone


def test_write_error_is_a_clear_error(tmp_path: Path) -> None:
    """An OSError while writing (here a simulated ENOSPC, disk full) names the
    file and keeps the old one."""
    import errno

    path = tmp_path / "run.json"
    path.write_text("old")
    with pytest.raises(ValueError, match=f"{path}: cannot write: No space left") as info, \
            atomic_path(path):
        raise OSError(errno.ENOSPC, "No space left on device")
    assert info.type.__name__ == "OutputError" and path.read_text() == "old"
