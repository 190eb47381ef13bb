"""Lost track and re-localization (our addition to FMPR): the test and the sequence search.

* :func:`probe_rows` / :func:`lost_evidence` — the lost-track test: does the tracked line
  explain the query better than copies of it displaced by ``lost_offset`` rows?
* :func:`pool_rows` — block means of the descriptor images, for the whole-map sequence search
  (:func:`tubeloc.match.sequence.sequence_scores`) that a lost track, or an unknown start, runs.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["lost_evidence", "pool_rows", "probe_rows"]


def probe_rows(i_est: int, offset: int, n_ref: int) -> list[int]:
    """Rows of the displaced lines of the lost-track test: ``I_est ± offset`` and their two
    neighbours (sides that leave the map are dropped)."""
    rows = []
    for centre in (i_est - offset, i_est + offset):
        if 1 <= centre < n_ref - 1:
            rows += [centre - 1, centre, centre + 1]
    return rows


def lost_evidence(window: np.ndarray, lo: int, i_est: int, probes: np.ndarray) -> float:
    """How much better the tracked line explains the query than the displaced ones.

    The mean over the displaced sides of their best APD among 3 rows, minus the best APD among
    ``I_est − 1 .. I_est + 1`` (the same selection on both sides, so a lost track, whose rows
    are as unrelated as the displaced ones, scores about 0).

    Args:
        window: APDs of the search window, rows ``lo ..``; i_est: the estimated row.
        probes: APDs of :func:`probe_rows`' rows (3 per side).
    """
    j = i_est - lo
    here = float(window[max(0, j - 1) : j + 2].min())
    sides = probes.reshape(-1, 3).min(axis=1).tolist()
    return sum(sides) / len(sides) - here


def pool_rows(data: np.ndarray, out_size: tuple[int, int], pool: int) -> np.ndarray:
    """``(n, dim) → (n, dim / pool²) uint8`` block means of the 2-D descriptor images.

    Args:
        data: ``(n, w·h) uint8`` descriptors, each a ``(h, w)`` image in row order.
        out_size: ``(w, h)`` of the descriptor image; pool: block side (1 = unchanged; a side
            that ``pool`` does not divide leaves the data unchanged too).
    """
    w, h = out_size
    if pool == 1 or w % pool or h % pool:
        return np.ascontiguousarray(data)
    n = data.shape[0]
    tall = np.ascontiguousarray(data).reshape(n * h, w)
    small = cv2.resize(tall, (w // pool, n * h // pool), interpolation=cv2.INTER_AREA)
    return small.reshape(n, (w // pool) * (h // pool))
