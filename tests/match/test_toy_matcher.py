"""A new matcher touches one new file: ``toy_matcher.py`` registers ``toy`` and this test runs it
through the registry, ``create_matcher``, the evaluation API, ``tubeloc eval`` and
``tubeloc list`` — with no change anywhere in tubeloc."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest

from tubeloc.cli import main
from tubeloc.errors import ConfigError
from tubeloc.eval.run import evaluate
from tubeloc.io.frames import open_source
from tubeloc.io.groundtruth import synchronized
from tubeloc.match import MATCHERS, create_matcher, match_all
from tubeloc.route.builders import build_maps

TOY = Path(__file__).with_name("toy_matcher.py")


@pytest.fixture(scope="module")
def toy(plugin) -> Iterator[ModuleType]:
    """The toy module, imported (it registers ``toy``) for this module's tests only."""
    with plugin(TOY, MATCHERS, "toy") as module:
        yield module


def _drive(n: int, shift: int = 0, seed: int = 1) -> np.ndarray:
    """``(n, 48, 64) uint8`` views sliding along one smooth random panorama."""
    rng = np.random.default_rng(seed)
    panorama = cv2.GaussianBlur(rng.random((48, 64 + 8 * n + 8)).astype(np.float32), (0, 0), 2)
    panorama = cv2.normalize(panorama, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.stack([panorama[:, shift + 8 * i : shift + 8 * i + 64] for i in range(n)])


@pytest.fixture
def folders(tmp_path: Path) -> tuple[Path, Path]:
    ref, qry = tmp_path / "ref", tmp_path / "qry"
    for folder, frames in ((ref, _drive(30)), (qry, _drive(30, shift=2))):
        folder.mkdir()
        for i, frame in enumerate(frames):
            cv2.imwrite(str(folder / f"{i:03d}.png"), frame)
    return ref, qry


def test_registered_and_created_like_the_shipped_ones(toy: ModuleType) -> None:
    assert "toy" in MATCHERS.names() and MATCHERS.entry("toy").summary
    matcher = create_matcher("toy", {"toy": {"window": "3"}, "sad": {"patch": 4}})
    assert isinstance(matcher, toy.ToyMatcher) and matcher.config.window == 3
    assert matcher.descriptor.config.patch == 4  # its descriptor's namespace applies
    with pytest.raises(ConfigError, match=r"unknown config key toy\.nope \(valid: "):
        create_matcher("toy", {"toy": {"nope": 1}})


def test_streams_through_the_protocol(toy: ModuleType) -> None:
    matcher = create_matcher("toy")
    route = build_maps(open_source(_drive(30)), {"toy": matcher})["toy"]
    answers = match_all(matcher, route, list(_drive(30, shift=2)))
    reported = np.array([m.ref_index for m in answers])
    assert [m.query_index for m in answers] == list(range(30))
    assert np.mean(np.abs(reported - np.arange(30)) <= 1) >= 0.9  # the same drive, 2 px off


def test_evaluated_by_the_library(toy: ModuleType, tmp_path: Path) -> None:
    run = evaluate(
        open_source(_drive(30)),
        open_source(_drive(30, shift=2)),
        synchronized(30, 30),
        ["toy", "nn"],
        tolerances=(2,),
        out_dir=tmp_path / "ev",
        plots=False,
    )
    assert set(run.results) == {"toy", "nn"} and (tmp_path / "ev" / "matches" / "toy.csv").is_file()
    assert run.metrics["methods"]["toy"]["precision_at_full_recall"]["2"] >= 0.9


def test_the_cli_runs_and_lists_it(
    toy: ModuleType, folders: tuple[Path, Path], tmp_path: Path, capsys
) -> None:
    ref, qry = folders
    out = tmp_path / "ev"
    args = ["eval", "--reference", str(ref), "--query", str(qry), "--gt", "synchronized"]
    args += ["--methods", "toy", "--set", "toy.window=4", "--tolerance", "2", "--no-plots"]
    assert main([*args, "--out", str(out), "-q"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["methods"]["toy"]["config"]["matcher"]["window"] == 4
    capsys.readouterr()
    assert main(["list", "matchers"]) == 0
    listed = capsys.readouterr().out
    assert (
        "  toy: Nearest neighbour near the previous answer" in listed and "toy.window = 5" in listed
    )
