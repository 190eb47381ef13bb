"""Run provenance: git hash, package versions, the standard record, atomic JSON records."""

from __future__ import annotations

import json
import platform
import re
import subprocess
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pytest

import tubeloc
from tubeloc import provenance
from tubeloc.errors import OutputExistsError


def _git(*args: str) -> str | None:
    try:
        folder = Path(provenance.__file__).parent
        out = subprocess.run(["git", *args], capture_output=True, text=True, cwd=folder)
    except OSError:
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def test_git_hash_matches_git() -> None:
    full, short = _git("rev-parse", "HEAD"), _git("rev-parse", "--short", "HEAD")
    if full is None:
        assert provenance.git_hash() is None and provenance.git_hash(short=False) is None
        return
    assert provenance.git_hash(short=False) == full
    assert re.fullmatch(r"[0-9a-f]{40}", full)
    assert provenance.git_hash() == short
    assert full.startswith(short)


def test_git_hash_none_without_git(monkeypatch: pytest.MonkeyPatch) -> None:
    def missing(*_a: object, **_k: object) -> None:
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", missing)
    assert provenance.git_hash() is None
    assert provenance.versions()["git"] == "unknown"


def test_package_versions_by_short_name() -> None:
    got = provenance.package_versions(["numpy", "tubeloc", "opencv", "python"])
    assert list(got) == ["numpy", "tubeloc", "opencv", "python"]  # the caller's order
    assert got == {
        "numpy": np.__version__,
        "tubeloc": tubeloc.__version__,
        "opencv": cv2.__version__,
        "python": platform.python_version(),
    }
    with pytest.raises(ImportError):
        provenance.package_version("no_such_package_xyz")


def test_versions_is_the_standard_record() -> None:
    v = provenance.versions()
    assert list(v) == [*provenance.BASE_PACKAGES, "platform", "machine", "git"]
    assert v["matplotlib"] == matplotlib.__version__
    assert v["platform"] == platform.platform()
    assert v["machine"] == platform.machine()
    assert v["git"] == (provenance.git_hash() or "unknown")
    extra = provenance.versions(["json", "numpy"])  # an extra already in the base set: once
    assert list(extra)[:6] == [*provenance.BASE_PACKAGES, "json"]
    assert extra["json"] == json.__version__


def test_machine_with_processor() -> None:
    assert provenance.machine() == platform.machine()
    with_cpu = provenance.machine(processor=True)
    assert with_cpu.startswith(platform.machine())
    assert with_cpu == f"{platform.machine()} {platform.processor() or ''}".strip()


def test_write_run_record_atomic_and_no_overwrite(tmp_path) -> None:
    path = tmp_path / "run" / "run.json"
    record = {"seed": 3, "versions": {"numpy": "x"}, "methods": ["nn"]}
    assert provenance.write_run_record(path, record) == path
    assert path.read_text(encoding="utf-8") == json.dumps(record, indent=2) + "\n"
    with pytest.raises(OutputExistsError):
        provenance.write_run_record(path, {"seed": 4})
    assert json.loads(path.read_text())["seed"] == 3
    provenance.write_run_record(path, {"seed": 4}, overwrite=True)
    assert json.loads(path.read_text()) == {"seed": 4}
    assert sorted(p.name for p in path.parent.iterdir()) == ["run.json"]  # no temp file left
    with pytest.raises(TypeError):
        provenance.write_run_record(tmp_path / "bad.json", {"a": object()})
    assert not (tmp_path / "bad.json").exists()
