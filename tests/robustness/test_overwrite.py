"""``--overwrite`` never loses a file tubeloc did not write (issue 12, item 4).

Generated folder trees (hypothesis): an output folder is replaced only when it is empty or holds
exactly what tubeloc's ownership marker lists; otherwise it is refused and left byte for byte as
it was. Outputs that are, contain or lie inside an input are refused; a symbolic-link output is
never followed into deleting what it points to. End-to-end: the three commands of the issue.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tubeloc.cli import main
from tubeloc.errors import ConfigError, OutputExistsError
from tubeloc.fsutil import (
    OWNER_MARKER,
    atomic_dir,
    check_not_input,
    check_out_dir,
    foreign_entry,
    recover_stale,
)

NAMES = st.sampled_from(["a.txt", "b.png", "c", "sub/d.txt", "sub/e.bin", "deep/x/y.csv"])
PROFILE = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


def _snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder``: file bytes, link targets, ``"dir"`` for folders."""
    out: dict[str, bytes | str] = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = Path(root) / name
            rel = p.relative_to(folder).as_posix()
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = p.read_bytes()
    return out


def _write(folder: Path, names: list[str], tag: str) -> None:
    for name in names:
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(f"{tag}:{name}")


def _fresh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("ow")


@PROFILE
@given(owned=st.lists(NAMES, min_size=1, unique=True), foreign=st.lists(NAMES, unique=True))
def test_overwrite_replaces_only_tubelocs_folders(
    tmp_path_factory: pytest.TempPathFactory, owned: list[str], foreign: list[str]
) -> None:
    base = _fresh(tmp_path_factory)
    out = base / "out"
    with atomic_dir(out) as tmp:
        _write(tmp, owned, "old")
    foreign = [f for f in foreign if f not in owned]
    _write(out, foreign, "user")
    before = _snapshot(out)
    if foreign:
        with pytest.raises(OutputExistsError, match="tubeloc did not write"):
            with atomic_dir(out, overwrite=True) as tmp:
                (tmp / "new.txt").write_text("new")
        assert _snapshot(out) == before  # nothing lost, nothing added
    else:
        with atomic_dir(out, overwrite=True) as tmp:
            (tmp / "new.txt").write_text("new")
        assert (out / "new.txt").read_text() == "new"
        assert not any((out / o).exists() for o in owned)
    assert sorted(p.name for p in base.iterdir()) == ["out"]  # no temp or old entries left


@PROFILE
@given(names=st.lists(NAMES, min_size=1, unique=True))
def test_folder_without_marker_is_never_replaced(
    tmp_path_factory: pytest.TempPathFactory, names: list[str]
) -> None:
    out = _fresh(tmp_path_factory) / "project"
    out.mkdir()
    _write(out, names, "user")
    before = _snapshot(out)
    with pytest.raises(OutputExistsError, match="marker; it holds"):
        with atomic_dir(out, overwrite=True):
            pass
    assert _snapshot(out) == before
    assert foreign_entry(out) is not None


@PROFILE
@given(
    relation=st.sampled_from(["same", "inside", "contains"]),
    depth=st.integers(1, 3),
    via_link=st.booleans(),
)
def test_output_related_to_an_input_is_refused(
    tmp_path_factory: pytest.TempPathFactory, relation: str, depth: int, via_link: bool
) -> None:
    base = _fresh(tmp_path_factory)
    deep = Path(*[f"d{i}" for i in range(depth)])
    src = base / "data" / deep
    src.mkdir(parents=True)
    (src / "frame.png").write_bytes(b"x")
    given_input = src
    if via_link:  # the same folder named through a link must be recognized too
        (base / "alias").symlink_to(src)
        given_input = base / "alias"
    out = {"same": src, "inside": src / "results", "contains": base / "data"}[relation]
    with pytest.raises(ConfigError, match="input"):
        check_not_input(out, [given_input])
    with pytest.raises(ConfigError):
        with atomic_dir(out, overwrite=True, inputs=[given_input]):
            pass
    assert (src / "frame.png").read_bytes() == b"x"


def test_unrelated_input_is_accepted(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    check_not_input(tmp_path / "data2", [tmp_path / "data", None, ""])
    check_not_input(tmp_path / "out", [tmp_path / "data" / "file.csv"])


def test_symlinked_output_is_not_followed_into_deleting(tmp_path: Path) -> None:
    user = tmp_path / "user"
    user.mkdir()
    (user / "precious.txt").write_text("keep")
    link = tmp_path / "out"
    link.symlink_to(user)
    with pytest.raises(OutputExistsError):
        with atomic_dir(link, overwrite=True):
            pass
    assert (user / "precious.txt").read_text() == "keep" and link.is_symlink()
    # a link to a folder tubeloc wrote: that folder is replaced, the link stays
    real = tmp_path / "real"
    with atomic_dir(real) as tmp:
        (tmp / "a.txt").write_text("old")
    link2 = tmp_path / "out2"
    link2.symlink_to(real)
    with atomic_dir(link2, overwrite=True) as tmp:
        (tmp / "a.txt").write_text("new")
    assert link2.is_symlink() and (real / "a.txt").read_text() == "new"
    # a link inside tubeloc's folder that points at the user's files: refused, nothing followed
    (real / "mine").symlink_to(user)
    with pytest.raises(OutputExistsError, match="mine"):
        with atomic_dir(real, overwrite=True):
            pass
    assert (user / "precious.txt").read_text() == "keep"
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputExistsError, match="does not exist"):
        check_out_dir(dangling, overwrite=True)


def test_edited_marker_or_file_output_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("1")
    (out / OWNER_MARKER).write_text("not json")
    with pytest.raises(OutputExistsError, match="unreadable"):
        check_out_dir(out, overwrite=True)
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(OutputExistsError, match="not a folder"):
        check_out_dir(afile, overwrite=True)


# ---- crash leftovers (item 5): stale entries of dead processes ------------------------------


def _dead_pid() -> int:
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    return int(proc.stdout)


def test_stale_entries_of_dead_processes_are_cleaned(tmp_path: Path, caplog) -> None:
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    dead, live = _dead_pid(), os.getppid()
    stale_tmp = tmp_path / f".tmp-out.{dead}.abc"
    stale_tmp.mkdir()
    (stale_tmp / "half.txt").write_text("half")
    kept = tmp_path / f".tmp-out.{live}.abc"  # a live process's work is never touched
    kept.mkdir()
    stale_file = tmp_path / f".tmp-out.{dead}.xyz"
    with caplog.at_level("WARNING", logger="tubeloc.fsutil"):
        with atomic_dir(out, overwrite=True) as tmp:
            (tmp / "a.txt").write_text("new")
    assert not stale_tmp.exists() and not stale_file.exists() and kept.is_dir()
    assert any("removed stale" in r.message for r in caplog.records)
    assert (out / "a.txt").read_text() == "new"


def test_stranded_old_folder_is_restored(tmp_path: Path, caplog) -> None:
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    dead = _dead_pid()
    out.rename(tmp_path / f".old-out.{dead}.q1")  # a kill between the two renames
    (tmp_path / f".tmp-out.{dead}.q2").mkdir()
    with caplog.at_level("WARNING", logger="tubeloc.fsutil"):
        lines = recover_stale(out)
    assert (out / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert any("restored" in line for line in lines) and caplog.records


def test_two_rename_fallback_replaces(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("TUBELOC_NO_EXCHANGE", "1")
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    with atomic_dir(out, overwrite=True) as tmp:
        (tmp / "a.txt").write_text("new")
    assert (out / "a.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


# ---- the commands of the issue ----------------------------------------------------------------


def _frames(folder: Path, n: int = 6) -> None:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), rng.integers(0, 255, (24, 32, 3), np.uint8))


def test_eval_query_as_out_is_refused(tmp_path: Path, capsys) -> None:
    ref, qry = tmp_path / "ref", tmp_path / "qry"
    _frames(ref)
    _frames(qry)
    before = _snapshot(qry)
    args = ["eval", "--reference", str(ref), "--query", str(qry), "--gt", "synchronized",
            "--methods", "nn", "--no-plots", "--overwrite"]  # fmt: skip
    assert main([*args, "--out", str(qry)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(qry) in err and "input" in err
    assert _snapshot(qry) == before
    out = tmp_path / "ev"
    assert main([*args, "--out", str(out)]) == 0
    assert main([*args, "--out", str(out)]) == 0  # its own previous output stays replaceable
    assert (out / "metrics.json").is_file() and (out / OWNER_MARKER).is_file()


def test_clean_into_its_own_frames_is_refused(tmp_path: Path, capsys) -> None:
    frames, masks = tmp_path / "F", tmp_path / "M"
    _frames(frames)
    (frames / "metadata.csv").write_text("frame,t\n")
    masks.mkdir()
    cv2.imwrite(str(masks / "f000.png"), np.full((24, 32), 255, np.uint8))
    before = _snapshot(frames)
    for out in (frames, frames / "cleaned", masks):
        code = main(["clean", str(frames), "--masks", str(masks), "-o", str(out), "--overwrite"])
        assert code == 2
        assert "input" in capsys.readouterr().err
    assert _snapshot(frames) == before


def test_inpaint_masks_over_a_project_folder_is_refused(tmp_path: Path, capsys) -> None:
    project = tmp_path / "project"
    project.mkdir()
    (project / "notes.txt").write_text("unrelated")
    args = ["inpaint", "masks", "--kind", "rect", "--n", "2", "--size", "16", "--overwrite"]
    assert main([*args, "--out", str(project)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "project" in err and "not written by tubeloc" in err
    assert (project / "notes.txt").read_text() == "unrelated"
    masks = tmp_path / "masks"
    assert main([*args, "--out", str(masks)]) == 0
    assert main([*args, "--out", str(masks)]) == 0
    (masks / "mine.png").write_bytes(b"user")  # the user added a file: no longer replaceable
    assert main([*args, "--out", str(masks)]) == 1
    assert (masks / "mine.png").read_bytes() == b"user"


def test_inpaint_run_never_overwrites_its_inputs(tmp_path: Path, capsys) -> None:
    images = tmp_path / "img"
    _frames(images, 2)
    mask = tmp_path / "m.png"
    cv2.imwrite(str(mask), np.full((24, 32), 255, np.uint8))
    before = _snapshot(images)
    assert main(["inpaint", "run", str(images), "--mask", str(mask), "-o", str(images),
                 "--overwrite"]) == 2  # fmt: skip
    one = images / "f000.png"
    assert main(["inpaint", "run", str(one), "--mask", str(mask), "-o", str(one),
                 "--overwrite"]) == 2  # fmt: skip
    assert main(["inpaint", "run", str(one), "--mask", str(mask), "-o", str(mask),
                 "--overwrite"]) == 2  # fmt: skip
    assert _snapshot(images) == before


def test_legacy_and_other_targets_entries(tmp_path: Path) -> None:
    target = tmp_path / "route"
    old_legacy = tmp_path / ".tmp-route.k3j_x9a2"  # an older tubeloc's name: no pid
    young_legacy = tmp_path / ".tmp-route.ab12cd34"
    other = tmp_path / f".tmp-route.tlmap.{_dead_pid()}.abc"  # belongs to route.tlmap
    for p in (old_legacy, young_legacy, other):
        p.write_bytes(b"x")
    two_days_ago = os.path.getmtime(old_legacy) - 2 * 86400
    os.utime(old_legacy, (two_days_ago, two_days_ago))
    lines = recover_stale(target)
    assert not old_legacy.exists() and young_legacy.exists() and other.exists()
    assert len(lines) == 1 and "older tubeloc" in lines[0]
    assert recover_stale(tmp_path / "route.tlmap") and not other.exists()


def test_restored_old_folder_is_not_overwritten_without_the_flag(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("old")
    out.rename(tmp_path / f".old-out.{_dead_pid()}.q1")  # a kill between the two renames
    with pytest.raises(OutputExistsError, match="--overwrite"):
        with atomic_dir(out):  # the old output comes back first, so this run must not replace it
            pass
    assert (out / "a.txt").read_text() == "old"


def test_resample_into_its_own_traversals_is_refused(tmp_path: Path) -> None:
    from tubeloc.synth import resample_traversal

    ref, qry = tmp_path / "ref", tmp_path / "qry"
    _frames(ref, 8)
    _frames(qry, 8)
    before = _snapshot(qry)
    for out in (qry, qry / "resampled", tmp_path):
        with pytest.raises(ConfigError, match="input"):
            resample_traversal(qry, "synchronized", ref, "constant:1.0", out, overwrite=True)
    assert _snapshot(qry) == before
    result = resample_traversal(qry, "synchronized", ref, "constant:1.0", tmp_path / "ds")
    assert (tmp_path / "ds" / OWNER_MARKER).is_file() and result is not None
