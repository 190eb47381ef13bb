"""ABLE-M: matching binary codes of image sequences (``baselines.md``, ABLE-M steps 3–4).

Arroyo, Alcantarilla, Bergasa & Romera, "Towards life-long visual localization using an
efficient matching of binary sequences from images", ICRA 2015; OpenABLE (ITSC 2016).

The sequence code of query ``j`` concatenates the descriptors of queries ``j − l + 1 .. j``; the
code of reference row ``i`` concatenates references ``i − l + 1 .. i``. Both are compared by the
normalized Hamming distance, which for equal-length per-frame codes is the *mean of the per-frame
distances along the diagonal*::

    S[i] = (1 / L) · Σ_{k=0}^{L-1} d(query j − k, reference i − k)

so the matcher never builds concatenated codes: each step computes one per-frame distance column
(the descriptor's own metric, so any registered descriptor works; for ``l1`` the mean is again
the APD of the concatenation, for ``cosine`` it is the mean per-frame cosine distance) and keeps
running diagonal sums ``A_j[i] = d_j[i] + A_{j−1}[i − 1]``; then
``S[i] = (A_j[i] − A_{j−L}[i − L]) / L``. Cost per step: the distance column O(n_ref · dim) plus
O(n_ref) (a ring buffer of ``l + 1`` diagonal-sum columns). Measured at 100k references, one
core: 0.7 ms for the running sums against 1.2 ms for the direct O(n_ref · l) sum of ``l`` shifted
columns — both small next to the Hamming column itself (about 18 ms).

*Warm-up:* until ``l`` queries were seen, ``L = j + 1`` (state ``"warmup"``). *Route start:*
references ``i < L − 1`` have only ``i + 1`` frames before them; the ``L − i − 1`` missing frame
pairs count as the query frame's *mean* distance to the whole map (what an unrelated place
scores: about 0.5 for Hamming), so a short code neither wins by luck (averaging fewer frames is
noisier) nor is excluded (OpenABLE simply has no code for them). The best match is the lowest
distance; no temporal logic beyond the concatenation.

*Confidence:* ``score = "similarity"`` (default, the source's) is
``similarity_from_distance(S_best)`` — for Hamming ``1 − S_best``; ``"ratio"`` is the uniqueness
``1 − S_best / S_second`` outside ``ratio_window`` as in :mod:`tubeloc.match.nn` (PR AUC (B) at
tolerance 2 on the three GardensPoint pairings and Corridor: similarity 0.985 / 0.378 / 0.165 /
0.969, ratio 0.999 / 0.397 / 0.109 / 0.994 — the same mean, so the source's choice stays).

``threshold`` (off by default so that precision at full recall compares with the other methods)
rejects answers whose sequence *distance* is above it. The source study's "similarity past 0.35"
is read as a normalized Hamming distance of at most 0.35 (``--set ablem.threshold=0.35``): as a
similarity (distance ≤ 0.65) it would accept codes of unrelated places, whose expected distance
is 0.5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.describe.base import DescriptorBase
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase
from tubeloc.match.scores import rank
from tubeloc.route.routemap import DescriptorSet
from tubeloc.route.rows import as_rows, distances


@dataclass(frozen=True)
class ABLEMConfig:
    """Settings of the ``ablem`` matcher."""

    # Descriptor it runs on; ABLE-M's global LDB binary code.
    descriptor: str = "ldb"
    # Sequence length l in frames (20 in the FMPR study; 1, 150, 300 in the deep study).
    length: int = 20
    # Confidence: "similarity" of the sequence distance (source) or "ratio" uniqueness.
    score: Literal["similarity", "ratio"] = "similarity"
    # Rows around the best excluded from the second best ("ratio" only); as nn.
    ratio_window: int = 10
    # Reject when the best sequence distance is above this (source: 0.35); None = off.
    threshold: float | None = None
    # Candidates returned for Recall@K.
    top_k: int = 10

    def __post_init__(self) -> None:
        require_at_least(self, length=1, ratio_window=0, threshold=0, top_k=1)


@MATCHERS.register("ablem", config=ABLEMConfig)
class ABLEMMatcher(MatcherBase):
    """ABLE-M: nearest reference sequence by the distance of concatenated binary codes."""

    def __init__(
        self, config: ABLEMConfig | None = None, descriptor: DescriptorBase | None = None
    ) -> None:
        super().__init__(config or ABLEMConfig(), descriptor)

    def _prepare(self, references: DescriptorSet) -> None:
        n_ref = len(references)
        self._data = as_rows(references.data)  # a large map's rows stay on disk
        # Diagonal running sums of the last l + 1 steps (float64: exact enough forever, since
        # A[i] sums at most i + 1 distances).
        self._diag = np.zeros((self.config.length + 1, n_ref), np.float64)
        # Mean of each of the last l distance columns: the neutral value of a missing pair.
        self._column_mean = np.zeros(self.config.length, np.float64)

    def sequence_distances(self, column: np.ndarray, query_index: int) -> np.ndarray:
        """Push one per-frame distance column; ``(n_ref,) float64`` sequence distances."""
        l_seq = self.config.length
        ring = l_seq + 1
        prev = self._diag[(query_index - 1) % ring]
        cur = self._diag[query_index % ring]
        cur[0] = column[0]
        if query_index == 0:
            cur[1:] = column[1:]
        else:
            np.add(column[1:], prev[:-1], out=cur[1:])
        total = cur.copy()
        if query_index >= l_seq and l_seq < total.shape[0]:
            total[l_seq:] -= self._diag[(query_index - l_seq) % ring][:-l_seq]
        n_frames = min(l_seq, query_index + 1)
        self._column_mean[query_index % l_seq] = column.mean()
        if n_frames > 1:
            # means[k] = mean of query column j - k; rows i < n_frames - 1 miss k = i+1 .. L-1.
            back = (query_index - np.arange(n_frames)) % l_seq
            missing = np.cumsum(self._column_mean[back][::-1])[::-1]  # missing[k] = sum k..L-1
            short = min(n_frames - 1, total.shape[0])
            total[:short] += missing[1 : short + 1]
        return total / n_frames

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        refs = self.references  # raises before reset()
        cfg = self.config
        column = distances(self.descriptor, query, self._data).astype(np.float64)
        seq = self.sequence_distances(column, query_index)
        cand, best, d_best, score = rank(seq, cfg, self.descriptor.metric)
        frames = refs.frame_index
        state = "matched" if query_index + 1 >= cfg.length else "warmup"
        if cfg.threshold is not None and d_best > cfg.threshold:
            return Match(-1, math.nan, "rejected", query_index, frames[cand], d_best)
        return Match(int(frames[best]), score, state, query_index, frames[cand], d_best)
