"""Shared fixtures: fixed-seed RNG, the real-data root (skips when absent)."""

from __future__ import annotations

import os
from pathlib import Path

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
