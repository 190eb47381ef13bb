from __future__ import annotations

import pytest

from tubeloc.errors import OutputExistsError
from tubeloc.fsutil import OWNER_MARKER, atomic_dir, atomic_open, write_text


def test_atomic_open_keeps_old_file_on_error(tmp_path) -> None:
    target = tmp_path / "out.txt"
    write_text(target, "old")
    with pytest.raises(RuntimeError), atomic_open(target, overwrite=True) as fh:
        fh.write("half")
        raise RuntimeError("crash")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temp file left


def test_no_overwrite_without_flag(tmp_path) -> None:
    target = tmp_path / "out.txt"
    write_text(target, "mine")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        write_text(target, "new")
    assert target.read_text() == "mine"
    write_text(target, "new", overwrite=True)
    assert target.read_text() == "new"


def test_atomic_dir(tmp_path) -> None:
    out = tmp_path / "res"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
    assert (out / "a.txt").read_text() == "1"
    with pytest.raises(OutputExistsError):
        with atomic_dir(out):
            pass
    with pytest.raises(RuntimeError), atomic_dir(out, overwrite=True) as tmp:
        (tmp / "b.txt").write_text("2")
        raise RuntimeError("crash")
    assert sorted(p.name for p in out.iterdir()) == [OWNER_MARKER, "a.txt"]
    with atomic_dir(out, overwrite=True) as tmp:
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [OWNER_MARKER, "b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]
