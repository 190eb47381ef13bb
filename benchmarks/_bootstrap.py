"""Bootstrap 95 % intervals over queries for the deep benchmarks (issue 13).

A bootstrap draw gives every query frame a count (multinomial: ``n`` draws with replacement
among the ``n`` frames of the evaluated range); a metric of one run is then recomputed with
those counts as weights. The ranking by score does not change with the weights, so the sweep is
ordered once and every draw only re-sums counts; the counts feed :class:`tubeloc.eval.metrics.
Sweep`, so the metric definitions (max F1 under convention B, precision at full recall) are the
harness's own (tested: all counts 1 gives exactly ``evaluate_method``'s figures).

Several runs over the same frames (other encoders, other query starts) share the draws, so a
difference between two encoders gets a *paired* interval (:func:`interval` of the difference of
their draws), and a mean over query starts is the mean of the starts' draws.
"""

from __future__ import annotations

from typing import Any

import numpy as np

N_BOOT = 1000  # bootstrap draws (not tuned: the interval ends move by ~0.005 between seeds)


def draws(n_frames: int, n_boot: int = N_BOOT, seed: int = 0) -> np.ndarray:
    """``(n_boot, n_frames) int64`` query counts, each row a resample with replacement."""
    rng = np.random.default_rng([seed, 2027])
    return rng.multinomial(n_frames, np.full(n_frames, 1.0 / n_frames), size=n_boot)


def weighted_metrics(
    reported: np.ndarray, scores: np.ndarray, gt: Any, tolerance: int, weights: np.ndarray
) -> dict[str, np.ndarray]:
    """Max F1 (convention B) and precision at full recall of one run under query counts.

    Args:
        reported: ``(n,) int`` reported reference per query (``-1`` = no answer).
        scores: ``(n,) float`` confidence (higher = surer; NaN ranks last).
        gt: the run's :class:`~tubeloc.io.groundtruth.GroundTruth` (``n`` queries).
        tolerance: frames.
        weights: ``(n_boot, n)`` non-negative integer counts (all ones = the run itself).

    Returns:
        ``{"f1_max": (n_boot,), "precision_at_full_recall": (n_boot,)}``.
    """
    from tubeloc.eval.metrics import Sweep

    rep = np.asarray(reported, np.int64)
    w = np.atleast_2d(np.asarray(weights, np.int64))
    if w.shape[1] != len(rep) or gt.n_query != len(rep):
        raise ValueError(
            f"expected weights (n_boot, {len(rep)}) and ground truth of {len(rep)} queries, "
            f"got {w.shape} and {gt.n_query}"
        )
    answered = rep >= 0
    correct = gt.is_correct(rep, tolerance) & answered
    has_match = gt.has_match
    key = np.asarray(scores, np.float64)[answered]
    key = np.where(np.isnan(key), -np.inf, key)
    order = np.argsort(-key, kind="stable")
    key = key[order]
    ends = np.append(np.nonzero(key[1:] != key[:-1])[0] + 1, key.size) if key.size else key[:0]
    ends = ends.astype(np.int64)
    wa = w[:, answered][:, order]
    kept = np.cumsum(wa, axis=1)
    tp = np.cumsum(wa * correct[answered][order], axis=1)
    wm = np.cumsum(wa * has_match[answered][order], axis=1)
    n_query = w.sum(axis=1)
    n_with = (w * has_match).sum(axis=1)
    f1 = np.zeros(len(w))
    pfr = np.zeros(len(w))
    for b in range(len(w)):
        if not ends.size:
            continue
        sw = Sweep(
            kept=kept[b, ends - 1],
            tp=tp[b, ends - 1],
            with_match_kept=wm[b, ends - 1],
            threshold=key[ends - 1],
            n_query=int(n_query[b]),
            n_with_match=int(n_with[b]),
            n_answered=int(kept[b, -1]),
            tolerance=tolerance,
        )
        f1[b] = sw.curve("B").f1_max
        pfr[b] = sw.precision_at_full_recall
    return {"f1_max": f1, "precision_at_full_recall": pfr}


def interval(samples: np.ndarray) -> tuple[float, float]:
    """The 95 % percentile interval of bootstrap draws."""
    lo, hi = np.percentile(np.asarray(samples, np.float64), [2.5, 97.5])
    return float(lo), float(hi)


def fmt(value: float, samples: np.ndarray | None, digits: int = 3) -> str:
    """``"0.744 [0.701, 0.790]"``: the figure and its 95 % interval."""
    if samples is None:
        return f"{value:.{digits}f}"
    lo, hi = interval(samples)
    return f"{value:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def start_draws(n_starts: int, n_boot: int = N_BOOT, seed: int = 0) -> np.ndarray:
    """``(n_boot, n_starts)`` counts for a bootstrap over runs (initialization starts)."""
    return draws(n_starts, n_boot, seed + 1)


def mean_over_runs(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``(n_boot,)`` weighted means of per-run values (``(n_runs,)``) under run counts."""
    v = np.asarray(values, np.float64)
    return (counts * v).sum(axis=1) / np.maximum(counts.sum(axis=1), 1)
