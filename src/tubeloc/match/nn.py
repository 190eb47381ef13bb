"""Single nearest neighbour: linear full search over the reference set (``baselines.md``).

The baseline for "what does temporal information add": each query frame is matched on its own
to the reference with the smallest descriptor distance (any registered descriptor; the distance
is the descriptor's metric, the minimum over its query shifts). Cost per step: one distance row
against all ``n_ref`` references, O(n_ref · dim), plus an O(n_ref) ``argpartition`` for the
candidates.

Score (higher = more confident), option ``score``:

* ``"ratio"`` (default): uniqueness ``1 − d_best / d_second``, where ``d_second`` is the smallest
  distance among references *outside* ``|row − best| ≤ ratio_window // 2`` (the neighbours of the
  best show the same place and would make every match look ambiguous). Rows of the reference
  set, not original frame indices. ``d_second = 0`` gives 0; no reference outside the window
  gives 1.
* ``"similarity"``: :func:`tubeloc.describe.base.similarity_from_distance` of ``d_best``.

Large maps (issue 14): from ``index_threshold`` references on (``index = "auto"``) the full
search becomes a candidate retrieval from a faiss index (:mod:`tubeloc.route.index`, IVF-PQ on a
PCA proxy) whose ``index_shortlist`` rows per query shift are re-ranked by the exact distance;
the ratio's second best is then the best shortlisted row outside the window. Below the threshold
(every map of the quality benchmarks) the linear search runs as before.

The default ``ratio`` was chosen by PR AUC: with ``lowres`` at tolerance 2 it beat
``similarity`` on all four GardensPoint / Corridor pairings (AUC (B) 0.707 / 0.561 / 0.134 /
0.714 against 0.686 / 0.537 / 0.094 / 0.656; the same order under convention C); with ``sad``
likewise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.describe.base import DescriptorBase, similarity_from_distance
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase
from tubeloc.match.scores import rank
from tubeloc.route.index import IndexConfig, IndexKind, index_for, shortlist_distances
from tubeloc.route.routemap import DescriptorSet
from tubeloc.route.rows import as_rows, distances


@dataclass(frozen=True)
class NNConfig:
    """Settings of the ``nn`` matcher."""

    # Descriptor it runs on (registered name); "lowres", FMPR's own (measured: results §8.5).
    descriptor: str = "lowres"
    # Confidence: "ratio" (uniqueness against the best outside the window) or "similarity".
    score: Literal["ratio", "similarity"] = "ratio"
    # Rows around the best the second-best search skips (|row - best| <= window // 2); ours, 10.
    ratio_window: int = 10
    # Candidates returned for Recall@K.
    top_k: int = 10
    # Candidate index of the full search: off, auto (ivfpq from index_threshold refs), flat, hnsw.
    index: IndexKind = "auto"
    # References from which index=auto uses the approximate index; ours (benchmarks/map_scale.py).
    index_threshold: int = 100_000
    # The same for a map whose rows are read on demand (a linear pass reads the file); §15.
    index_threshold_on_demand: int = 10_000
    # Rows the index shortlists per query shift for the exact re-ranking; ours.
    index_shortlist: int = 64

    def __post_init__(self) -> None:
        require_at_least(
            self, ratio_window=0, top_k=1, index_threshold=0, index_threshold_on_demand=0,
            index_shortlist=1,
        )  # fmt: skip


@MATCHERS.register("nn", config=NNConfig)
class NNMatcher(MatcherBase):
    """Single nearest neighbour over all references (no temporal logic)."""

    def __init__(self, config: NNConfig | None = None, descriptor: DescriptorBase | None = None):
        super().__init__(config or NNConfig(), descriptor)

    def _prepare(self, references: DescriptorSet) -> None:
        self._data = as_rows(references.data)  # a large map's rows stay on disk
        cfg = self.config
        self._index = index_for(
            self._route_map,
            references.key,
            self.descriptor.metric,
            IndexConfig(
                cfg.index,
                cfg.index_threshold,
                cfg.index_threshold_on_demand,
                shortlist=cfg.index_shortlist,
            ),
        )

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        frames = self.references.frame_index  # raises before reset()
        if self._index is not None:
            return self._match_indexed(query, query_index)
        d = distances(self.descriptor, query, self._data)
        cand, best, d_best, score = rank(d, self.config, self.descriptor.metric)
        return Match(int(frames[best]), score, "matched", query_index, frames[cand], d_best)

    def _match_indexed(self, query: np.ndarray, query_index: int) -> Match:
        cfg = self.config
        assert self._index is not None
        rows, d = shortlist_distances(self.descriptor, query, self._data, self._index.search(query))
        best, d_best = int(rows[0]), float(d[0])
        if cfg.score == "ratio":
            outside = np.abs(rows - best) > cfg.ratio_window // 2
            second = float(d[outside][0]) if outside.any() else np.inf
            score = 1.0 if not np.isfinite(second) else (
                0.0 if second <= 0 else float(np.clip(1.0 - d_best / second, 0.0, 1.0))
            )  # fmt: skip
        else:
            score = float(similarity_from_distance(d_best, self.descriptor.metric))
        frames = self.references.frame_index
        return Match(
            int(frames[best]), score, "matched", query_index, frames[rows[: cfg.top_k]], d_best
        )
