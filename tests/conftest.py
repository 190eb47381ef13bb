"""Shared fixtures: fixed-seed RNG, the real-data root (skips when absent), test-only plug-ins."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_ROOT = Path(os.environ.get("TUBELOC_DATA_ROOT", REPO.parent / "shared" / "data"))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def data_root() -> Path:
    """``../shared/data``; tests using it are skipped with a reason when it is absent."""
    if not (DATA_ROOT / "vpr").is_dir():
        pytest.skip(f"real data not found at {DATA_ROOT} (set TUBELOC_DATA_ROOT)")
    return DATA_ROOT


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@contextlib.contextmanager
def _module_at(path: Path) -> Iterator[ModuleType]:
    """The module in the file ``path`` (named by its stem), imported for the block."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and type hints look their module up there
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules[spec.name]


@contextlib.contextmanager
def _plugin(path: Path, registry: Any, name: str) -> Iterator[ModuleType]:
    with _module_at(path) as module:  # its decorator registers ``name``
        try:
            assert name in registry, f"{path.name} did not register {name!r}"
            yield module
        finally:
            registry._entries.pop(name, None)  # the registry has no public unregister; tests only


@pytest.fixture(scope="session")
def module_at() -> Callable[[Path], contextlib.AbstractContextManager[ModuleType]]:
    """``with module_at(path) as module:`` imports a file that is not a package module (a
    benchmark script used as a test harness) for the block."""
    return _module_at


@pytest.fixture(scope="session")
def plugin() -> Callable[[Path, Any, str], contextlib.AbstractContextManager[ModuleType]]:
    """``with plugin(path, REGISTRY, name) as module:`` imports a test-only plug-in module (which
    registers ``name`` in ``REGISTRY``) for the block and unregisters it afterwards, so the other
    tests see the registry as shipped."""
    return _plugin
