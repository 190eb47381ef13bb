"""``kill -9`` during map builds and folder writes (issue 12, item 5): a CI-sized run of
``benchmarks/crash_safety.py`` (which does >= 100 kills): after each kill the target is the old or
the new complete, loadable output (with the two-rename fallback a kill between the renames may
strand the old folder as ``.old-*``), and the next run restores / removes every temp entry."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "crash_safety.py"


@pytest.fixture(scope="module")
def harness(module_at) -> Iterator[ModuleType]:
    with module_at(BENCH) as module:
        yield module


@pytest.fixture(scope="module")
def scenarios(harness: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Every scenario on one tiny street (each writes its own folder)."""
    return {s.name: s for s in harness.make_scenarios(tmp_path_factory.mktemp("crash"))}


@pytest.mark.parametrize(
    ("scenario", "mode", "allowed"),
    [
        ("map build", "file-written", {"old"}),
        ("map build fmpr", "random", {"old", "new"}),
        ("inpaint masks", "dir-swapped", {"new"}),
        ("inpaint masks (two renames)", "dir-swapped", {"missing, old stranded"}),
    ],
)
def test_kill_leaves_old_or_new_and_next_run_cleans(
    harness: ModuleType, scenarios: dict[str, Any], scenario: str, mode: str, allowed: set[str]
) -> None:
    s = scenarios[scenario]
    harness._run_ok(s.old, s.env)
    assert s.check(s.target) == "old"
    result = harness.trial(s, mode, delay=0.8)
    if mode != "random":
        assert result["killed"] and result["stale_after_kill"] >= 1
    assert result["state"] in allowed
    assert result["after_next_run"] == "old"
    assert result["stale_after_next_run"] == 0
    if result["stale_after_kill"]:
        assert result["recovered"] >= 1  # the next run said what it cleaned
