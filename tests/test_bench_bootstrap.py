"""The deep benchmarks' bootstrap intervals (benchmarks/_bootstrap.py, issue 13)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from tubeloc.eval.metrics import evaluate_method
from tubeloc.io.groundtruth import GroundTruth

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import _bootstrap as bs


def _run(rng: np.random.Generator, n: int = 60) -> tuple[np.ndarray, np.ndarray, GroundTruth]:
    truth = np.arange(n)
    reported = np.where(rng.random(n) < 0.7, truth, rng.integers(0, n, n))
    reported[rng.random(n) < 0.1] = -1  # some unanswered queries
    scores = rng.random(n) + (reported == truth)  # right answers tend to score higher
    scores[:5] = scores[5]  # a tie group
    gt = GroundTruth.from_lists([[t] for t in truth[:-3]] + [[], [], []], n)
    return reported, scores, gt


@pytest.mark.parametrize("tol", [0, 2, 5])
def test_all_ones_reproduces_the_harness_metrics(rng: np.random.Generator, tol: int) -> None:
    reported, scores, gt = _run(rng)
    got = bs.weighted_metrics(reported, scores, gt, tol, np.ones((1, len(reported)), np.int64))
    ref = evaluate_method(reported, scores, gt, [tol])
    assert got["f1_max"][0] == pytest.approx(ref["f1_max"][str(tol)], abs=1e-12)
    assert got["precision_at_full_recall"][0] == pytest.approx(
        ref["precision_at_full_recall"][str(tol)], abs=1e-12
    )


def test_counts_equal_an_explicitly_resampled_run(rng: np.random.Generator) -> None:
    reported, scores, gt = _run(rng)
    w = bs.draws(len(reported), n_boot=3, seed=4)
    got = bs.weighted_metrics(reported, scores, gt, 2, w)
    for b in range(3):
        idx = np.repeat(np.arange(len(reported)), w[b])
        # repeated queries share a score: the resample's ties are one group each, as in counts
        ref = evaluate_method(reported[idx], scores[idx], gt.select_queries(idx), [2])
        assert got["f1_max"][b] == pytest.approx(ref["f1_max"]["2"], abs=1e-12)
        assert got["precision_at_full_recall"][b] == pytest.approx(
            ref["precision_at_full_recall"]["2"], abs=1e-12
        )


def test_interval_brackets_the_figure_and_shrinks_with_more_queries() -> None:
    rng = np.random.default_rng(0)
    widths = []
    for n in (40, 400):
        reported, scores, gt = _run(rng, n)
        full = bs.weighted_metrics(reported, scores, gt, 0, np.ones((1, n), np.int64))
        samples = bs.weighted_metrics(reported, scores, gt, 0, bs.draws(n, 300))["f1_max"]
        lo, hi = bs.interval(samples)
        assert lo <= full["f1_max"][0] <= hi
        widths.append(hi - lo)
    assert widths[1] < widths[0]
    assert bs.fmt(0.5, np.array([0.4, 0.6])).startswith("0.500 [0.40")


def test_bad_weights_shape_is_a_value_error(rng: np.random.Generator) -> None:
    reported, scores, gt = _run(rng)
    with pytest.raises(ValueError, match="expected weights"):
        bs.weighted_metrics(reported, scores, gt, 2, np.ones((2, 5), np.int64))


def test_mean_over_runs_under_counts() -> None:
    counts = np.array([[1, 1, 0], [0, 0, 3]])
    assert np.allclose(bs.mean_over_runs(np.array([0.2, 0.4, 1.0]), counts), [0.3, 1.0])
