"""Stream faults into ``localize`` for every matcher (issue 12): a CI-sized run of
``benchmarks/stream_faults.py`` on the tiny synthetic street. Dropped, duplicated, black,
over-exposed, resized and corrupt frames: never a crash, every record keeps the source's own
frame index and name, no readable frame is lost, and after the burst every matcher is right
(within 5 frames) again before the stream ends."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tubeloc.match import MATCHERS

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "stream_faults.py"


@pytest.fixture(scope="module")
def harness(module_at) -> Iterator[ModuleType]:
    with module_at(BENCH) as module:
        yield module


@pytest.fixture(scope="module")
def street(harness: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("faults")
    ref, routes = harness.make_route(root)
    n = len(list(ref.glob("frame_*.png")))
    plan = harness.faulty_query(ref, root / "query", n // 3, 12)
    return {"root": root, "routes": routes, "plan": plan, "query": root / "query"}


def test_every_fault_kind_is_injected(harness: ModuleType, street: dict[str, Any]) -> None:
    assert sorted(set(street["plan"]["faults"].values())) == sorted(harness.FAULTS)


@pytest.mark.parametrize("method", MATCHERS.names())
def test_faults_never_crash_and_the_matcher_recovers(
    harness: ModuleType, street: dict[str, Any], method: str
) -> None:
    out = street["root"] / f"{method}.jsonl"
    code, records, err = harness.localize(street["routes"][method], street["query"], method, out)
    assert code == 0 and "Traceback" not in err, err[-2000:]
    result = harness.score(records, street["query"], street["plan"], tolerance=5)
    assert result["wrong_index"] == 0  # the source's own indices (file order), names kept
    assert result["lost_frames"] == 0  # only the undecodable / resized frames are skipped
    assert result["recovery_frames"] is not None, result  # right again before the end
    assert "skipped" in err  # the skipped frames are reported


@pytest.fixture(scope="module")
def video(harness: ModuleType, street: dict[str, Any]) -> dict[str, Any]:
    ref = street["root"] / "data" / "reference"
    n = len(list(ref.glob("frame_*.png")))
    path = street["root"] / "query.avi"
    return {"path": path, "plan": harness.faulty_video(ref, path, n // 3, 12)}


def test_every_video_fault_kind_is_injected(harness: ModuleType, video: dict[str, Any]) -> None:
    plan = video["plan"]
    kinds = {k for k in plan["faults"] if k} | ({"drop"} if plan["dropped"] else set())
    assert sorted(kinds) == sorted(harness.VIDEO_FAULTS)


@pytest.mark.parametrize("method", MATCHERS.names())
def test_video_faults_keep_positions_and_the_matcher_recovers(
    harness: ModuleType, street: dict[str, Any], video: dict[str, Any], method: str
) -> None:
    out = street["root"] / f"{method}.video.jsonl"
    code, records, err = harness.localize(street["routes"][method], video["path"], method, out)
    assert code == 0 and "Traceback" not in err, err[-2000:]
    result = harness.score_video(records, video["plan"], tolerance=5)
    assert result["wrong_index"] == 0  # video positions ("<video>#<position>")
    assert result["lost_frames"] == 0
    assert result["recovery_frames"] is not None, result


def test_faults_without_skip_are_a_one_line_error(
    harness: ModuleType, street: dict[str, Any], capsys
) -> None:
    from tubeloc.cli import main

    code = main(["localize", str(street["routes"]["nn"]), str(street["query"]), "--method", "nn",
                 "--out", str(street["root"] / "strict.jsonl")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "frame_" in err
