"""Fixtures of the synth tests: one tiny dataset per session (built in about a second)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tubeloc.synth import tiny_dataset


@pytest.fixture(scope="session")
def tiny_manifest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_dataset(tmp_path_factory.mktemp("tiny") / "synth", seed=0)
