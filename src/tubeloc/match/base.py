"""The streaming matcher protocol and the batch helper.

A matcher localizes one query frame at a time against a route map::

    matcher.reset(route_map)          # once per journey
    for frame in frames:
        m = matcher.step(frame)        # -> Match(ref_index, score, state, ...)

``Match.ref_index`` is the *original frame index* of the reference traversal (what the user and
the ground truth speak of), ``-1`` when the matcher gives no answer. ``score`` is a confidence,
higher = more confident (PR curves sweep it). ``state`` names what the matcher did
(``"matched"``, ``"tracking"``, ``"stopped"``, ``"warmup"``, ``"rejected"``, ``"pending"``...).

Matchers with a non-causal window (SeqSLAM with ``window = "centred"``) have ``lookahead > 0``:
``step`` then returns the answer for query ``j - lookahead`` (its ``query_index`` says which), a
``"pending"`` match during the first ``lookahead`` frames, and :meth:`Matcher.flush` returns the
answers still owed at the end. Causal matchers (the default everywhere) answer the current frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.route.routemap import DescriptorSet, RouteMap


@dataclass(frozen=True)
class Match:
    """One answer of a matcher.

    Attributes:
        ref_index: original reference frame index, ``-1`` = no answer.
        score: confidence (higher = more confident); NaN when there is no answer.
        state: what the matcher did for this frame.
        query_index: the query frame (0-based count of ``step`` calls) this answers.
        candidates: optional ``(K,) int64`` best reference frame indices, best first (Recall@K).
        distance: the descriptor distance of the answer (lower = more similar), NaN if unknown.
        extra: optional named values a matcher adds to its answer (e.g. ``tubing``'s ``tube``
            size and ratio-test value ``ratio``); ``None`` when it has none.
    """

    ref_index: int
    score: float
    state: str
    query_index: int = -1
    candidates: np.ndarray | None = None
    distance: float = math.nan
    extra: Mapping[str, float] | None = None

    @property
    def answered(self) -> bool:
        return self.ref_index >= 0


@runtime_checkable
class Matcher(Protocol):
    """What every registered matcher provides (see module docstring)."""

    name: str
    config: Any
    lookahead: int

    @property
    def descriptors(self) -> list[DescriptorBase]:
        """The descriptors whose reference sets the route map must hold."""
        ...

    def reset(self, route_map: RouteMap) -> None: ...

    def step(self, frame: np.ndarray) -> Match: ...

    def step_described(self, query: np.ndarray, frame: np.ndarray | None = None) -> Match: ...

    def flush(self) -> list[Match]: ...


class MatcherBase:
    """Plumbing for matchers that run on one descriptor (config key ``descriptor``).

    Subclasses implement :meth:`_prepare` (called by :meth:`reset` with the reference set) and
    :meth:`_match` (one query descriptor ``(n_shift, dim)`` and the frame → :class:`Match`).
    :meth:`step` describes the frame, times both parts (``self.timing`` in ms) and counts query
    indices. :meth:`step_described` skips the description (the eval harness describes each
    query frame once per descriptor and shares it between matchers). The frame reaches
    :meth:`_match` as an explicit argument (``None`` when a caller gave only the descriptor);
    matchers that read it (``uses_frame = True``) refuse a missing frame.
    """

    name: ClassVar[str] = ""
    lookahead: int = 0
    uses_frame: ClassVar[bool] = False  # True: _match reads its frame argument too

    def __init__(self, config: Any, descriptor: DescriptorBase | None = None) -> None:
        self.config = config
        if descriptor is None:
            descriptor = DESCRIPTORS.create(config.descriptor)
        elif descriptor.name != config.descriptor:
            raise ValueError(
                f"{self.name}: config names descriptor {config.descriptor!r}, "
                f"got {descriptor.name!r}"
            )
        self.descriptor = descriptor
        self.timing: dict[str, float] = {"extract": 0.0, "match": 0.0}
        self._query_count = 0
        self._refs: DescriptorSet | None = None

    @property
    def descriptors(self) -> list[DescriptorBase]:
        return [self.descriptor]

    @property
    def references(self) -> DescriptorSet:
        if self._refs is None:
            raise RuntimeError(f"{self.name}: call reset(route_map) before step()")
        return self._refs

    def reset(self, route_map: RouteMap) -> None:
        dset = route_map.descriptors(self.descriptor.key)
        if len(dset) == 0:
            raise ValueError(f"{self.name}: the route map has no reference frames")
        self._refs = dset
        self._route_map = route_map  # for matchers that keep more of the map (a vector index)
        self._query_count = 0
        self._prepare(dset)

    def step(self, frame: np.ndarray) -> Match:
        t0 = time.perf_counter()
        query = self.descriptor.describe_query(frame)
        t1 = time.perf_counter()
        match = self._timed_match(np.atleast_2d(query), frame)
        self.timing["extract"] = (t1 - t0) * 1e3
        return match

    def step_described(self, query: np.ndarray, frame: np.ndarray | None = None) -> Match:
        """Match an already computed query descriptor ``(n_shift, dim)`` or ``(dim,)``.

        ``frame`` (the luma frame the descriptor came from) is passed on to :meth:`_match`;
        matchers that look at more than their descriptor (``uses_frame = True``, e.g. FMPR's
        motion region and key-frame patches) need it.
        """
        if self.uses_frame and frame is None:
            raise ValueError(f"{self.name} needs the frame too: step_described(query, frame)")
        match = self._timed_match(np.atleast_2d(query), frame)
        self.timing["extract"] = 0.0
        return match

    def _timed_match(self, query: np.ndarray, frame: Any) -> Match:
        """:meth:`_match` for the next query index, timed into ``timing["match"]``."""
        t0 = time.perf_counter()
        match = self._match(query, self._query_count, frame)
        self.timing["match"] = (time.perf_counter() - t0) * 1e3
        self._query_count += 1
        return match

    def flush(self) -> list[Match]:
        return []

    # ---- to implement ----------------------------------------------------------------------
    def _prepare(self, references: DescriptorSet) -> None:
        """Precompute whatever the matcher needs from the reference set."""

    def _match(
        self, query: np.ndarray, query_index: int, frame: Any = None
    ) -> Match:  # pragma: no cover
        """One query: ``query (n_shift, dim)``, its 0-based index and its frame (or ``None``)."""
        raise NotImplementedError


def top_k(distances: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` smallest values of a 1-D array, sorted ascending (``argpartition``)."""
    n = distances.shape[0]
    k = min(k, n)
    if k <= 0:
        return np.zeros(0, np.int64)
    if k < n:
        part = np.argpartition(distances, k - 1)[:k]
    else:
        part = np.arange(n)
    return part[np.argsort(distances[part], kind="stable")]


def run_matcher(
    matcher: Matcher, route_map: RouteMap, frames: Iterable[np.ndarray]
) -> Iterator[Match]:
    """Stream ``frames`` through ``matcher``; yield answers in query order as they are known.

    "pending" placeholders of look-ahead matchers are not yielded; the answers still owed at the
    end come from ``flush()``.
    """
    matcher.reset(route_map)
    for frame in frames:
        m = matcher.step(frame)
        if m.state != "pending":
            yield m
    yield from matcher.flush()


def match_all(matcher: Matcher, route_map: RouteMap, frames: Iterable[np.ndarray]) -> list[Match]:
    """Batch helper: every answer, ordered by ``query_index``."""
    out = sorted(run_matcher(matcher, route_map, frames), key=lambda m: m.query_index)
    return out


def overrides_for(overrides: Mapping[str, Mapping[str, Any]], name: str) -> dict[str, Any]:
    return dict(overrides.get(name, {}))
