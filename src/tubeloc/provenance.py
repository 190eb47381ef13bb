"""Run provenance, written once: which code, which packages, which machine produced a result.

Every command that writes results records where they came from (``style.md``: "every run writes
its resolved config, seed, package version and git hash next to its outputs"). The pieces:

* :func:`git_hash` — the commit of the tubeloc checkout (short or full), ``None`` outside one;
* :func:`package_version` / :func:`package_versions` — versions by the project's short names
  (``"tubeloc"``, ``"python"``, ``"numpy"``, ``"opencv"``, ``"matplotlib"``, ``"torch"``, or any
  importable module);
* :func:`machine` — the CPU architecture (optionally with the processor name);
* :func:`versions` — the standard record: :data:`BASE_PACKAGES` (+ extra packages), the
  platform, the machine and the short git hash;
* :func:`write_run_record` — a JSON record written atomically (:mod:`tubeloc.fsutil`).

Nothing here runs at import time; ``git`` is called only by :func:`git_hash`.
"""

from __future__ import annotations

import importlib
import json
import platform
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "BASE_PACKAGES",
    "git_hash",
    "machine",
    "package_version",
    "package_versions",
    "versions",
    "write_run_record",
]

# The packages every run record names: the toolkit, the interpreter and the required libraries.
BASE_PACKAGES = ("tubeloc", "python", "numpy", "opencv", "matplotlib")

# Short names whose module is called differently.
_MODULES = {"opencv": "cv2"}


def git_hash(short: bool = True) -> str | None:
    """The commit of the checkout tubeloc is imported from (``git rev-parse [--short] HEAD``).

    Args:
        short: the abbreviated hash (``git``'s default length) instead of the full 40 digits.

    Returns:
        The hash, or ``None`` when tubeloc is not in a git checkout, ``git`` is missing or does
        not answer within 5 s.
    """
    command = ["git", "rev-parse", "--short", "HEAD"] if short else ["git", "rev-parse", "HEAD"]
    try:
        out = subprocess.run(
            command,
            capture_output=True,
            text=True,
            timeout=5,
            cwd=Path(__file__).resolve().parent,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def package_version(name: str) -> str:
    """The version of one package by its short name (see the module docstring).

    ``"python"`` is the interpreter's version; ``"opencv"`` is ``cv2``; any other name is
    imported as a module and its ``__version__`` read.

    Raises:
        ImportError: the package is not installed. AttributeError: it has no ``__version__``.
    """
    if name == "tubeloc":
        from tubeloc import __version__

        return __version__
    if name == "python":
        return platform.python_version()
    module = importlib.import_module(_MODULES.get(name, name))
    return str(module.__version__)


def package_versions(names: Iterable[str]) -> dict[str, str]:
    """``{name: version}`` for ``names``, in their order (see :func:`package_version`)."""
    return {name: package_version(name) for name in names}


def machine(processor: bool = False) -> str:
    """The machine architecture (``platform.machine()``, e.g. ``"x86_64"``).

    Args:
        processor: append ``platform.processor()`` (the CPU name where the OS reports one).
    """
    if not processor:
        return platform.machine()
    return f"{platform.machine()} {platform.processor() or ''}".strip()


def versions(extra: Iterable[str] = ()) -> dict[str, str]:
    """The standard provenance record of a run.

    Keys, in order: :data:`BASE_PACKAGES`, then ``extra`` packages (e.g. ``("torch",)``), then
    ``"platform"`` (``platform.platform()``), ``"machine"`` (:func:`machine`) and ``"git"``
    (the short :func:`git_hash`, ``"unknown"`` outside a checkout).

    Raises:
        ImportError: an ``extra`` package is not installed.
    """
    names = list(BASE_PACKAGES) + [n for n in extra if n not in BASE_PACKAGES]
    return {
        **package_versions(names),
        "platform": platform.platform(),
        "machine": machine(),
        "git": git_hash() or "unknown",
    }


def write_run_record(path: str | Path, record: Mapping[str, Any], overwrite: bool = False) -> Path:
    """Write ``record`` as indented JSON (2 spaces, trailing newline) to ``path``, atomically.

    The file appears complete or not at all (:func:`tubeloc.fsutil.write_text`). ``record`` must
    be JSON-serializable as it is (convert numpy scalars and non-finite floats first).

    Raises:
        OutputExistsError: ``path`` exists and ``overwrite`` is false.
    """
    from tubeloc.fsutil import write_text

    return write_text(path, json.dumps(dict(record), indent=2) + "\n", overwrite=overwrite)
