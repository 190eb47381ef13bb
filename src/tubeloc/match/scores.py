"""Ranking a distance row and scoring the best match (shared by nn, ABLE-M, SeqSLAM).

* :func:`uniqueness` — ``1 − d_best / d_second`` with the second best taken outside a window
  around the best (its neighbours show the same place);
* :func:`rank` — candidates, best row, its distance and the nn-style confidence of one row.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tubeloc.describe.base import Metric, similarity_from_distance
from tubeloc.match.base import top_k

__all__ = ["rank", "uniqueness"]


def uniqueness(values: np.ndarray, best: int, window: int) -> float:
    """``1 − values[best] / min(values outside |i − best| ≤ window // 2)``, in [0, 1].

    ``values`` are non-negative and ``values[best]`` is their minimum. 1 when nothing lies
    outside the window; 0 when the second best is 0.
    """
    half = window // 2
    lo, hi = max(0, best - half), min(values.shape[0], best + half + 1)
    if lo == 0 and hi == values.shape[0]:
        return 1.0
    second = min(
        float(values[:lo].min()) if lo > 0 else math.inf,
        float(values[hi:].min()) if hi < values.shape[0] else math.inf,
    )
    if second <= 0.0:
        return 0.0
    return float(np.clip(1.0 - float(values[best]) / second, 0.0, 1.0))


def rank(
    distances: np.ndarray, config: Any, metric: Metric
) -> tuple[np.ndarray, int, float, float]:
    """Candidates, best row, its distance and its confidence for nn-style configs.

    ``config`` has ``top_k``, ``score`` (``"ratio"`` | ``"similarity"``) and ``ratio_window``.
    Returns ``(candidates (K,) int64 rows best first, best row, best distance, score)``.
    """
    cand = top_k(distances, config.top_k)
    best = int(cand[0])
    d_best = float(distances[best])
    if config.score == "ratio":
        score = uniqueness(distances, best, config.ratio_window)
    else:
        score = float(similarity_from_distance(d_best, metric))
    return cand, best, d_best, score
