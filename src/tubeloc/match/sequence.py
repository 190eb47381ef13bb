"""Sequence matching pieces several matchers share (SeqSLAM's, FMPR's re-localization).

* :func:`line_offsets` — the straight lines through a window of query columns at a set of
  velocities (SeqSLAM step 4; rounded halves away from zero, :func:`round_half_away`);
* :func:`enhance_column` — SeqSLAM's local contrast enhancement of one difference column
  (``baselines.md`` step 3), with an optional floor on the local σ;
* :func:`sequence_scores` — a whole-map sequence search over a short window of query
  descriptors (FMPR's lost-track re-localization and unknown start).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tubeloc.describe.base import l1_distances

__all__ = ["enhance_column", "line_offsets", "round_half_away", "sequence_scores"]


def round_half_away(x: np.ndarray) -> np.ndarray:
    """Round to the nearest integer, halves away from zero (C's ``round``), as ``int64``."""
    a = np.asarray(x, np.float64)
    return (np.sign(a) * np.floor(np.abs(a) + 0.5 + 1e-9)).astype(np.int64)


def line_offsets(n_cols: int, anchor: int, velocities: np.ndarray) -> np.ndarray:
    """Row offsets of the distinct lines through ``n_cols`` columns.

    Args:
        n_cols: columns in the window (oldest first).
        anchor: the column (0-based) whose row is the line's reference row ``i``.
        velocities: ``(n_v,)`` reference rows per query frame.

    Returns:
        ``(n_distinct, n_cols) int64``: line ``u`` visits row ``i + out[u, c]`` at column ``c``;
        rows are unique (velocities giving the same rounded line appear once).
    """
    k = np.arange(n_cols, dtype=np.float64) - anchor
    offsets = round_half_away(np.asarray(velocities, np.float64)[:, None] * k[None, :])
    return np.unique(offsets, axis=0)


def enhance_column(
    column: np.ndarray, half: int, sigma_floor: float, above: int | None = None
) -> np.ndarray:
    """Local contrast enhancement of one difference column (SeqSLAM's step 3).

    Args:
        column: ``(n_ref,)`` distances of one query to every reference.
        half: window half-width ``h`` (rows ``i − h .. i + above``, clipped at the ends).
        sigma_floor: σ floor as a fraction of the column's std.
        above: rows above ``i`` in the window (default ``half``: a centred, odd window;
            ``half − 1`` gives the even window ``i − h .. i + h − 1`` of C++ SeqSLAM ports).

    Returns:
        ``(n_ref,) float32`` z-scores, each in ``[−sqrt(2h), sqrt(2h)]``.
    """
    d = np.asarray(column, np.float64)
    n = d.shape[0]
    centred = d - d.mean()  # smaller prefix sums, less cancellation
    c1 = np.concatenate(([0.0], np.cumsum(centred)))
    c2 = np.concatenate(([0.0], np.cumsum(centred * centred)))
    rows = np.arange(n)
    lo = np.maximum(rows - half, 0)
    hi = np.minimum(rows + (half if above is None else above) + 1, n)
    count = hi - lo
    mean = (c1[hi] - c1[lo]) / count
    var = np.maximum((c2[hi] - c2[lo]) / count - mean * mean, 0.0)
    floor = max(sigma_floor * float(centred.std()), 1e-12)
    z = (centred - mean) / np.maximum(np.sqrt(var), floor)
    return z.astype(np.float32)


def sequence_scores(
    query: np.ndarray,
    references: np.ndarray,
    velocities: np.ndarray,
    half_window: int = 5,
    distances: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Low-resolution sequence search over the whole map (our re-localization).

    ``D[k, i]`` = APD of query ``k`` (oldest first) to reference ``i``; every column is
    contrast-enhanced along the references (SeqSLAM's step 2,
    :func:`enhance_column`, σ floored at the column's std); a line ending
    at row ``i`` on the newest query with velocity ``v`` visits ``i + round(v · (k − K + 1))``
    on query ``k`` (:func:`line_offsets`); its score is the mean enhanced
    difference along it (cells before the route's start count 0). Lower = better.

    Args:
        query: ``(K, d) uint8`` pooled query descriptors, oldest first.
        references: ``(n_ref, d) uint8`` pooled reference descriptors.
        velocities: ``(n_v,)`` reference rows per matched query frame.
        half_window: half-width of the enhancement window (rows).
        distances: ``(query, references) -> (K, n_ref)`` distances; default APD
            (:func:`tubeloc.describe.base.l1_distances` of uint8 descriptors).

    Returns:
        ``scores (n_ref,) float32`` (best line per end row), ``line (n_ref,) int64`` (index of
        that line in ``offsets``), ``offsets (n_lines, K) int64`` (row offsets per query).
    """
    n_q = query.shape[0]
    n_ref = references.shape[0]
    dist = l1_distances(query, references) if distances is None else distances(query, references)
    offsets = line_offsets(n_q, n_q - 1, np.asarray(velocities, np.float64))
    pad = int(-offsets.min()) if offsets.size else 0
    enhanced = np.zeros((n_q, n_ref + pad), np.float32)
    for k in range(n_q):
        enhanced[k, pad:] = enhance_column(dist[k], half_window, 1.0)
    best = np.full(n_ref, np.inf, np.float32)
    line = np.zeros(n_ref, np.int64)
    acc = np.empty(n_ref, np.float32)
    for u, row in enumerate(offsets):
        acc.fill(0.0)
        for k, off in enumerate(row.tolist()):
            acc += enhanced[k, pad + off : pad + off + n_ref]
        better = acc < best
        best[better] = acc[better]
        line[better] = u
    return best / np.float32(n_q), line, offsets
