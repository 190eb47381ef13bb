"""A toy matcher, written the way a real one is added: this one file.

Importing it registers ``toy`` in ``MATCHERS`` (the decorator below is the registration line);
nothing else in tubeloc is touched, and :mod:`test_toy_matcher` runs it through
``create_matcher``, ``match_all``, :func:`tubeloc.eval.run.evaluate`, ``tubeloc eval --methods
toy`` and ``tubeloc list``. A real matcher lives in ``src/tubeloc/match/<name>.py`` plus one
import line in ``match/__init__.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.describe.base import DescriptorBase, similarity_from_distance
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase, top_k
from tubeloc.route.routemap import DescriptorSet


@dataclass(frozen=True)
class ToyConfig:
    """Settings of the ``toy`` matcher."""

    descriptor: str = "sad"  # descriptor it runs on (registered name); SeqSLAM's thumbnail
    window: int = 5  # rows ± the previous answer searched after the first frame; toy choice
    top_k: int = 5  # candidates returned for Recall@K

    def __post_init__(self) -> None:
        require_at_least(self, window=0, top_k=1)


@MATCHERS.register("toy", config=ToyConfig)
class ToyMatcher(MatcherBase):
    """Nearest neighbour near the previous answer (a full search on the first frame)."""

    def __init__(self, config: ToyConfig | None = None, descriptor: DescriptorBase | None = None):
        super().__init__(config or ToyConfig(), descriptor)
        self._last = -1

    def _prepare(self, references: DescriptorSet) -> None:
        self._data = np.ascontiguousarray(references.data)
        self._last = -1

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        d = self.descriptor.distances(query, self._data)
        if self._last >= 0:  # only the rows near the previous answer compete
            far = np.abs(np.arange(len(d)) - self._last) > self.config.window
            d = np.where(far, np.inf, d)
        cand = top_k(d, self.config.top_k)
        best = int(cand[0])
        self._last = best
        score = float(similarity_from_distance(d[best], self.descriptor.metric))
        frames = self.references.frame_index
        return Match(int(frames[best]), score, "matched", query_index, frames[cand], float(d[best]))
