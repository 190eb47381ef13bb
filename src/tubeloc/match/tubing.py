"""Dynamic tubing: unknown-start initialization and efficient recognition (``deep.md`` §3–§4).

Source: the MPhil thesis behind ``deep.md`` (section "temporal-correlation tubing", eqs.
3.28–3.36). One streaming matcher over *any* registered descriptor; states:

* ``"initializing"``: the first attempt from the unknown start has not yet declared confidence;
* ``"tracking"``: initialized; the search is local (§4). The frame where an (re)initialization
  declares confidence is the first ``"tracking"`` frame;
* ``"reinitializing"``: the ratio test of the tracking failed; a new attempt (§3) runs.

Similarity. ``C(a, b) = a · b`` of L2-normalized descriptors (§3). Descriptors are embedded as
float32 rows (:func:`embed`): ``cosine`` descriptors as they are, ``hamming`` ones unpacked to
±1 bits (so ``C = 1 − 2 · hamming``), ``l1`` ones as float. With ``center = "mean"`` (our
choice, not published) the mean reference descriptor is subtracted before normalizing: without
it every pair of frames of one route has a cosine near 1 (non-negative features), and ratios of
two scores rarely fall below the source's thresholds (measured: docs/results.md §8.7).
``center = "none"`` is the source's plain cosine. ``center = "domain"`` (also ours) centres the
references on their mean and each query on a running mean of the drive's own queries (started
at the reference mean with the weight of ``domain_prior`` frames; ``domain_window`` caps the
weight of the past, an exponential moving average): a condition that shifts every descriptor of
the drive the same way (night, another season) is removed as the map's own mean is.
A query described at several shifts (``describe_query`` of ``lowres``) is compared with a
reference by the best of its shifts; its middle row (``lowres``' zero shift) stands for the query
in the query–query factors.

Initialization (§3, :meth:`TubingMatcher._start_attempt` and :meth:`TubingMatcher._advance`).
First query of an attempt: one full search (one matrix–vector product) ``d* = argmax_d C(q_0,
p_d)``, ``S_{0,0}``; ``S_{1,0}`` = best outside the window ``|d − d*| ≤ W // 2``. Ratio test
(:func:`ratio_value`): **our reading** ``S_{1,0} / S_{0,0} < th_init`` (the source prints
``S0/S1``, which cannot fall below 0.8 when the best is confident; ``ratio = "literal"`` applies
the printed direction). Confident: initialized with one frame. Otherwise the top
``K = ceil(T% · D)`` rows become the candidates ``i_k`` with ``S_{k,0}`` (no novelty factor on the
attempt's first frame: there is no previous query in it). Every following query ``t``::

    i_k* = argmax_{i ∈ [i_k − α, i_k + β] ∩ [0, D)} C(q_t, p_i)              (3.28)
    S_{k,t} = C(q_t, p_{i_k*}) · (1 − C(q_t, q_{t−1}))                        (3.29)
    WSS_{k,t} = S_{k,t} + Σ_{a} S_{k,a} · F_{k,a,t}                            (3.30–3.31)

with the fading factor ``F = C(q_t, q_a)`` (**our reading**: query against query, the stated
intent) or, with ``fade = "literal"``, ``F = C(q_t, p_{i_{k,a}})``, the reference candidate ``k``
stood on at frame ``a`` (the printed ``p_a``; read with ``a`` as a database index it would not
depend on the candidate at all). Then ``i_k ← i_k*``, ``k* = argmax_k WSS``; the test: the best
WSS of the candidates outside ``W`` around ``i_{k*}`` over the best, ``< th_init`` → initialized
at ``i_{k*}``; the frames used are the *tube size*. Candidates that land on the same reference
are merged, keeping the one with the highest WSS (``merge``, our choice: they can no longer be
told apart by position and only cost time; ``False`` keeps all ``K``).

Recognition (§4). From the initialized match ``k*`` at query ``v`` the tube is reset: one
track starts at ``k*`` with its similarity as first score; each following frame it searches
``[j − α, j + β]`` (3.32) and every *other* row ``j_u`` of the search space around the current
match carries a candidate too (``refill``, our reading of "every position of the search space
carries its own small search"): rows no candidate occupies get a fresh one, scored by this
frame alone, which then moves with its own window and accumulates like the track, from ``v``,
exactly as in §3 (3.33–3.36). The reported match is the best accumulated candidate; the ratio
test (best WSS outside ``W`` over the best) runs each frame against ``th_recg``, and failing it
starts a re-initialization (§3) at that frame. While the track is right its accumulated evidence
outweighs any single frame (a small ratio); after a jump its old evidence fades (the new views
differ from the old ones, ``C(q_t, q_a)`` drops) and the ratio rises towards 1. Seeding the
whole search space with the similarity of frame ``v`` (a literal "candidates = search space")
made the ratio of neighbouring rows ≈ 1 right after every initialization, so the tracking
re-initialized at once; measured on the tiny synthetic street, not kept.

Per frame in tracking: one product over the union of the candidates' windows (~α + β + 1 + 2 ·
(α + β) rows) and one over the tube's past queries (≤ ``max_tube``); no Python loop over
references. Evidence older than ``max_tube`` frames is dropped (not published; bounds the cost).

Every frame is answered (recall 1). ``Match.score`` = ``1 − S_second / S_best`` clipped to
[0, 1] (``score = "ratio"``, the same value whatever ``ratio`` decides with) or the best WSS
(``"wss"``); ``Match.extra`` carries ``tube`` (frames in the current tube) and ``ratio`` (the
decision value of the ratio test: below the threshold = confident); ``Match.candidates`` are the
best distinct candidate rows by WSS. ``self.timing`` (ms, last step): ``extract``, ``match``
and inside it ``full`` (the first query's full search of an attempt) and ``local`` (the
local searches and the accumulation).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.describe.base import DescriptorBase, Metric
from tubeloc.match import MATCHERS
from tubeloc.match.base import Match, MatcherBase
from tubeloc.route.index import IndexConfig, IndexKind, index_for
from tubeloc.route.routemap import DescriptorSet
from tubeloc.route.rows import MappedRows, column_mean, is_lazy, matmul_rows

__all__ = [
    "STATE_INITIALIZING",
    "STATE_REINITIALIZING",
    "STATE_TRACKING",
    "TubingConfig",
    "TubingMatcher",
    "as_float",
    "embed",
    "ratio_value",
    "window_argmax",
]

STATE_INITIALIZING = "initializing"
STATE_TRACKING = "tracking"
STATE_REINITIALIZING = "reinitializing"


@dataclass(frozen=True)
class TubingConfig:
    """Settings of the ``tubing`` matcher (``deep.md`` §3–§4; our additions marked)."""

    # Descriptor it runs on (registered name); measured: lowres (the source: calc); results §9.
    descriptor: str = "lowres"
    # T%: percent of the database kept as candidates after an unsure first query; source: 10 (§3).
    top_percent: float = 10.0
    # alpha: rows searched behind a candidate (the vehicle may be slower); source: 5 (§3, §4).
    alpha: int = 5
    # beta: rows searched ahead of a candidate; source: 10 (§3, §4).
    beta: int = 10
    # W: rows around the best the ratio test's second best skips (<= W // 2 away); source: 3 (§3).
    window: int = 3
    # th_init: ratio-test threshold of the initialization; source: 0.8 (§3).
    th_init: float = 0.8
    # th_recg: ratio-test threshold of the recognition (tracking); source: 0.75 (§4).
    th_recg: float = 0.75
    # Ratio test: "ours" second / best < th (deep.md's reading), "literal" as the source prints.
    ratio: Literal["ours", "literal"] = "ours"
    # Fading factor of eq. 3.30-3.31: "ours" C(q_t, q_a) (the stated intent), "literal" C(q_t, p_a).
    fade: Literal["ours", "literal"] = "ours"
    # Centring before L2-normalizing (module docstring); "none" = source, measured: results §8.7.
    center: Literal["mean", "none", "domain"] = "domain"
    # "domain": frames of weight the reference mean starts the query mean with; ours, results §8.7.
    domain_prior: float = 10.0
    # "domain": > 0 = moving average over ~this many frames, 0 = whole drive; ours, results §8.7.
    domain_window: int = 0
    # Past query frames the tube keeps; ours, bounds the cost (source's mean tube: 27.3 frames).
    max_tube: int = 100
    # Merge candidates that land on the same reference row (keep the highest WSS); our choice.
    merge: bool = True
    # Tracking: a fresh candidate on every free row of the search space (False: reset's); ours, §4.
    refill: bool = True
    # Match.score: "ratio" = 1 - second/best (clipped to 0..1) or "wss" = the best WSS.
    score: Literal["ratio", "wss"] = "ratio"
    # Candidates returned for Recall@K.
    top_k: int = 10
    # Index of the first query's full search: off, auto (ivfpq from index_threshold), flat, hnsw.
    index: IndexKind = "auto"
    # References from which index=auto uses the approximate index; ours (issue 14).
    index_threshold: int = 100_000
    # The same for a map whose rows are read on demand (a linear pass reads the file); §15.
    index_threshold_on_demand: int = 10_000
    # Rows the index shortlists for the first query (ratio test and the top-K tube); ours.
    index_shortlist: int = 1000

    def __post_init__(self) -> None:
        require_at_least(
            self, alpha=0, beta=0, window=0, max_tube=1, top_k=1, domain_prior=0, domain_window=0,
            index_threshold=0, index_threshold_on_demand=0, index_shortlist=1,
        )  # fmt: skip
        if self.center not in ("mean", "none", "domain"):
            raise ValueError(f"center must be 'mean', 'none' or 'domain', got {self.center!r}")
        if not 0.0 < self.top_percent <= 100.0:
            raise ValueError(f"top_percent must be in (0, 100], got {self.top_percent}")
        for name in ("th_init", "th_recg"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


def embed(vectors: np.ndarray, metric: Metric, mean: np.ndarray | None = None) -> np.ndarray:
    """Descriptor rows → float32 rows of unit L2 norm, so that ``C = a · b`` (``deep.md`` §3).

    Args:
        vectors: ``(n, dim)`` descriptors of any dtype; ``hamming`` ones bit-packed ``uint8``
            (unpacked to ±1, so the dot product of two rows is ``1 − 2 · hamming``).
        metric: the descriptor's metric.
        mean: optional ``(dim',) float32`` vector subtracted before normalizing (``center``).

    Returns:
        ``(n, dim') float32``; an all-zero row stays zero.
    """
    x = as_float(vectors, metric)
    if mean is not None:
        x -= mean
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    np.divide(x, norm, out=x, where=norm > 0)
    return x


def as_float(vectors: np.ndarray, metric: Metric) -> np.ndarray:
    """``(n, dim')`` float32 copy of descriptor rows (``hamming``: bits unpacked to ±1)."""
    v = np.atleast_2d(vectors)
    if metric == "hamming":
        return np.unpackbits(v, axis=1).astype(np.float32) * 2.0 - 1.0
    return v.astype(np.float32, copy=True)


def ratio_value(
    values: np.ndarray,
    rows: np.ndarray,
    best: int,
    window: int,
    mode: Literal["ours", "literal"] = "ours",
) -> tuple[float, float]:
    """The ratio test of ``deep.md`` §3 (first query, WSS) and §4 (eq. 3.32).

    Args:
        values: ``(n,)`` scores (similarities or WSS) of the candidates.
        rows: ``(n,) int`` their reference rows.
        best: index into ``values`` of the best candidate.
        window: ``W``; candidates with ``|rows − rows[best]| ≤ W // 2`` are not "second".
        mode: ``"ours"`` (second / best) or ``"literal"`` (best / second).

    Returns:
        ``(decision value, second / best)``: confident when the first is below the threshold.
        No candidate outside the window: ``(0, 0)`` (nothing competes). A best score ≤ 0 with a
        competitor: ``(inf, inf)`` in our direction; the literal direction divides as printed
        (a second score of 0 gives ``inf``).
    """
    outside = np.abs(rows - rows[best]) > window // 2
    if not outside.any():
        return 0.0, 0.0
    b = float(values[best])
    s = float(values[outside].max())
    ours = s / b if b > 0 else math.inf
    if mode == "ours":
        return ours, ours
    literal = b / s if s != 0 else math.inf
    return literal, ours


def _clip_rows(rows: np.ndarray, n: int) -> np.ndarray:
    """Rows clipped to ``0 .. n − 1`` (``np.clip`` with scalar bounds is slower on tiny arrays)."""
    return np.minimum(np.maximum(rows, 0, out=rows), n - 1, out=rows)


def window_argmax(
    sims: np.ndarray, centers: np.ndarray, alpha: int, beta: int
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3.28 / 3.32 for many candidates at once: best row in ``[c − α, c + β]`` of each.

    Args:
        sims: ``(D,)`` similarities of the current query to every reference (only the rows the
            windows touch need to be valid).
        centers: ``(K,) int64`` candidate rows.
        alpha, beta: window behind / ahead; clipped to ``0 .. D − 1`` (ties: lowest row).

    Returns:
        ``(rows (K,) int64, values (K,) float32)``.
    """
    n = sims.shape[0]
    idx = _clip_rows(centers[:, None] + np.arange(-alpha, beta + 1), n)
    vals = sims[idx]
    a = np.argmax(vals, axis=1)
    k = np.arange(centers.shape[0])
    return idx[k, a], vals[k, a]


# Up to this many references a local search scatters into a dense (D,) array (one memset, fast
# indexing); beyond, it is looked up sparsely so the cost per frame stays flat in the map size.
_DENSE_MAX = 20_000


class _Sparse:
    """Similarities known on sorted ``rows`` only (local search on large maps)."""

    def __init__(self, rows: np.ndarray, vals: np.ndarray) -> None:
        self.rows = rows
        self.vals = vals

    def values(self, wanted: np.ndarray) -> np.ndarray:
        """Values at ``wanted`` rows (every one of them must be in ``rows``)."""
        return self.vals[np.searchsorted(self.rows, wanted)]

    def window_argmax(
        self, centers: np.ndarray, alpha: int, beta: int, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:func:`window_argmax` on the known rows of a database of ``n`` references."""
        idx = _clip_rows(centers[:, None] + np.arange(-alpha, beta + 1), n)
        vals = self.values(idx)
        a = np.argmax(vals, axis=1)
        k = np.arange(centers.shape[0])
        return idx[k, a], vals[k, a]


def _embedding_salt(metric: str, mean: np.ndarray | None) -> bytes:
    """What the embedded references depend on besides the stored descriptors (the index's
    fingerprint: :func:`tubeloc.route.index.fingerprint`)."""
    centre = b"" if mean is None else np.ascontiguousarray(mean, "<f4").tobytes()
    return b"tubing-embed-1/" + metric.encode() + b"/" + centre


@MATCHERS.register("tubing", config=TubingConfig)
class TubingMatcher(MatcherBase):
    """Dynamic tubing: initialization from an unknown start, local recognition, re-init."""

    def __init__(
        self, config: TubingConfig | None = None, descriptor: DescriptorBase | None = None
    ):
        super().__init__(config or TubingConfig(), descriptor)
        self.timing.update({"full": 0.0, "local": 0.0})

    # ---- setup ----------------------------------------------------------------------------
    def _prepare(self, references: DescriptorSet) -> None:
        metric = self.descriptor.metric
        self._mean: np.ndarray | None = None
        # center = "domain": the running query mean and the weight it carries (in frames)
        self._qmean: np.ndarray | None = None
        self._qweight = float(self.config.domain_prior)
        if self.config.center in ("mean", "domain"):
            mean = column_mean(references.data, lambda b: as_float(b, metric))
            mean = mean.astype(np.float32)
            self._mean = mean
            if self.config.center == "domain":
                self._qmean = mean.copy()
        self._P: Any
        if is_lazy(references.data):  # a large map: embedded rows on demand, never all of them
            dim = references.data.shape[1] * (8 if metric == "hamming" else 1)
            center = self._mean
            self._P = MappedRows(
                references.data, lambda b: embed(b, metric, center), dim, np.float32
            )
        else:
            self._P = np.ascontiguousarray(embed(references.data, metric, self._mean))
        self._n = self._P.shape[0]
        cfg = self.config
        self._index = index_for(
            self._route_map, references.key, "cosine",
            IndexConfig(
                cfg.index, cfg.index_threshold, cfg.index_threshold_on_demand,
                shortlist=cfg.index_shortlist,
            ),
            data=self._P, tag=f"tubing-{cfg.center}",
            basis=(references.data, _embedding_salt(metric, self._mean)),
        )  # fmt: skip
        self._k = max(1, min(self._n, math.ceil(self.config.top_percent / 100.0 * self._n)))
        self._offsets = np.arange(-self.config.alpha, self.config.beta + 1)
        self._attempt_state = STATE_INITIALIZING
        self._tracking = False
        self._clear_tube()

    def _clear_tube(self) -> None:
        m = self.config.max_tube
        dim = self._P.shape[1]
        self._qring = np.zeros((m, dim), np.float32)  # past query vectors of the tube
        self._qvalid = np.zeros(m, bool)
        self._cursor = 0  # ring slot the next frame goes to
        self._tube = 0  # frames in the current tube
        self._pos = np.zeros(0, np.int64)  # (K,) candidate rows
        self._hist = np.zeros((0, m), np.float32)  # (K, M) S_{k,a} per ring slot
        self._hpos = np.zeros((0, m), np.int64)  # (K, M) candidate rows per ring slot
        self._prev: np.ndarray | None = None  # q_{t-1} of the tube

    # ---- similarities ---------------------------------------------------------------------
    def _embed_query(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(n_shift, dim')`` unit rows and the row that stands for the query (middle shift)."""
        dim = query.shape[-1] * (8 if self.descriptor.metric == "hamming" else 1)
        if dim != self._P.shape[1]:
            raise ValueError(
                f"{self.name}: dimension mismatch: query {query.shape[-1]} vs reference "
                f"{self._P.shape[1] // (8 if self.descriptor.metric == 'hamming' else 1)}"
            )
        if self.config.center != "domain":
            qs = embed(query, self.descriptor.metric, self._mean)
            return qs, qs[qs.shape[0] // 2]
        raw = as_float(query, self.descriptor.metric)
        assert self._qmean is not None
        cap = self.config.domain_window
        self._qweight = self._qweight + 1.0 if cap <= 0 else min(self._qweight + 1.0, float(cap))
        self._qmean += (raw[raw.shape[0] // 2] - self._qmean) / np.float32(self._qweight)
        qs = embed(raw, "cosine", self._qmean)
        return qs, qs[qs.shape[0] // 2]

    def _sims_full(self, qs: np.ndarray) -> np.ndarray:
        """Full search: ``(D,) float32`` = max over shifts of ``P @ q`` (one product)."""
        if qs.shape[0] == 1:
            return matmul_rows(self._P, qs[0])
        return matmul_rows(self._P, qs.T).max(axis=1)

    def _sims_rows(self, qs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """``(R,) float32`` similarities of the query to the references ``rows`` only."""
        block = self._P[rows]
        return block @ qs[0] if qs.shape[0] == 1 else (block @ qs.T).max(axis=1)

    # ---- the tube -------------------------------------------------------------------------
    def _push(self, q0: np.ndarray, s: np.ndarray, rows: np.ndarray) -> None:
        """Store this frame's query and the candidates' ``S`` and rows in the ring slot."""
        c = self._cursor
        self._qring[c] = q0
        self._qvalid[c] = True
        self._hist[:, c] = s
        self._hpos[:, c] = rows
        self._cursor = (c + 1) % self.config.max_tube
        self._tube += 1
        self._prev = q0

    def _seed(self, q0: np.ndarray, rows: np.ndarray, s: np.ndarray) -> None:
        """Reset the tube with candidates ``rows`` scored ``s`` on this (first) frame."""
        self._clear_tube()
        m = self.config.max_tube
        self._pos = rows.astype(np.int64)
        self._hist = np.zeros((rows.shape[0], m), np.float32)
        self._hpos = np.zeros((rows.shape[0], m), np.int64)
        self._push(q0, s, rows)

    def _advance(
        self, qs: np.ndarray, q0: np.ndarray, sims: np.ndarray | None
    ) -> tuple[np.ndarray, float]:
        """Eqs. 3.28–3.31 for every candidate; returns ``(WSS (K,), novelty)``.

        ``sims`` = the full search of this frame when already computed, else the product runs
        over the rows the windows (and, for the literal fade, the tube's rows) touch.
        """
        cfg = self.config
        valid = self._qvalid
        if sims is None:  # local: a product over the rows the windows (and the tube) touch
            need = _clip_rows(self._pos[:, None] + self._offsets, self._n).ravel()
            if cfg.fade == "literal":
                need = np.concatenate([need, self._hpos[:, valid].ravel()])
            rows = np.unique(need)
            if rows.shape[0] * 2 > self._n:
                sims = self._sims_full(qs)
            else:
                sims = np.zeros(self._n, np.float32) if self._n <= _DENSE_MAX else None
                local = self._sims_rows(qs, rows)
                if sims is not None:
                    sims[rows] = local
        if sims is None:
            lookup = _Sparse(rows, local)
            new_pos, c_best = lookup.window_argmax(self._pos, cfg.alpha, cfg.beta, self._n)
        else:
            new_pos, c_best = window_argmax(sims, self._pos, cfg.alpha, cfg.beta)  # 3.28
        novelty = 1.0 - float(q0 @ self._prev) if self._prev is not None else 1.0
        s = c_best * np.float32(novelty)  # 3.29
        if cfg.fade == "ours":
            fade = np.where(valid, self._qring @ q0, np.float32(0.0))
            past = self._hist @ fade
        else:
            at = sims[self._hpos] if sims is not None else lookup.values(self._hpos)
            fade_k = np.where(valid[None, :], at, np.float32(0.0))
            past = np.einsum("km,km->k", self._hist, fade_k)
        wss = (s + past).astype(np.float32)  # 3.30-3.31
        self._pos = new_pos
        self._push(q0, s, new_pos)
        return wss, novelty

    def _merge(self, wss: np.ndarray) -> np.ndarray:
        """Keep one candidate per reference row (the highest WSS); returns the kept WSS."""
        order = np.argsort(-wss, kind="stable")
        _, first = np.unique(self._pos[order], return_index=True)
        keep = order[first]
        self._pos = self._pos[keep]
        self._hist = self._hist[keep]
        self._hpos = self._hpos[keep]
        return wss[keep]

    def _refill(self, qs: np.ndarray, wss: np.ndarray, center: int, novelty: float) -> np.ndarray:
        """Fresh candidates on the unoccupied rows of ``[center − α, center + β]``."""
        cfg = self.config
        lo, hi = max(0, center - cfg.alpha), min(self._n, center + cfg.beta + 1)
        free = np.ones(hi - lo, bool)
        inside = self._pos[(self._pos >= lo) & (self._pos < hi)]
        free[inside - lo] = False
        rows = np.nonzero(free)[0] + lo
        if rows.size == 0:
            return wss
        s = self._sims_rows(qs, rows) * np.float32(novelty)
        slot = (self._cursor - 1) % cfg.max_tube  # this frame's slot, already pushed
        hist = np.zeros((rows.size, cfg.max_tube), np.float32)
        hist[:, slot] = s
        hpos = np.zeros((rows.size, cfg.max_tube), np.int64)
        hpos[:, slot] = rows
        self._pos = np.concatenate([self._pos, rows])
        self._hist = np.concatenate([self._hist, hist])
        self._hpos = np.concatenate([self._hpos, hpos])
        return np.concatenate([wss, s]).astype(np.float32)

    # ---- the matcher ----------------------------------------------------------------------
    def _start_attempt(self, qs: np.ndarray, q0: np.ndarray) -> tuple[int, np.ndarray, float]:
        """First query of an attempt: full search and ratio test; seeds the top-K tube.

        Returns ``(best row, candidate scores for ranking, decision value)``.
        """
        cfg = self.config
        if self._index is not None:
            return self._start_attempt_indexed(qs, q0)
        t0 = time.perf_counter()
        sims = self._sims_full(qs)
        self.timing["full"] += (time.perf_counter() - t0) * 1e3
        rows_all = np.arange(self._n)
        best = int(np.argmax(sims))
        decision, ours = ratio_value(sims, rows_all, best, cfg.window, cfg.ratio)
        if self._k < self._n:
            top = np.argpartition(-sims, self._k - 1)[: self._k]
        else:
            top = rows_all
        top = top[np.argsort(-sims[top], kind="stable")]
        self._seed(q0, top, sims[top])
        self._last_ours = ours
        return best, sims[top], decision

    def _start_attempt_indexed(
        self, qs: np.ndarray, q0: np.ndarray
    ) -> tuple[int, np.ndarray, float]:
        """:meth:`_start_attempt` over the index's shortlist (exact similarities of those rows;
        the ratio test's second best and the tube's top K come from the shortlist)."""
        cfg = self.config
        assert self._index is not None
        t0 = time.perf_counter()
        rows = np.unique(self._index.search(qs))
        rows = rows[rows >= 0]
        sims = self._sims_rows(qs, rows)
        order = np.lexsort((rows, -sims))
        rows, sims = rows[order], sims[order]
        self.timing["full"] += (time.perf_counter() - t0) * 1e3
        decision, ours = ratio_value(sims, rows, 0, cfg.window, cfg.ratio)
        k = min(self._k, rows.size)
        self._seed(q0, rows[:k], sims[:k])
        self._last_ours = ours
        return int(rows[0]), sims[:k], decision

    def _initialized(self, qs: np.ndarray, q0: np.ndarray, row: int) -> None:
        """Reset the tube for recognition (§4): one track from the initial match ``row``.

        The other rows of its search space ``[row − α, row + β]`` join as fresh candidates
        from the next frame on (``refill``), scored by that frame alone.
        """
        rows = np.array([row], np.int64)
        self._seed(q0, rows, self._sims_rows(qs, rows))
        self._tracking = True

    def _answer(
        self, row: int, wss_best: float, cand_rows: np.ndarray, state: str, decision: float
    ) -> Match:
        frames = self.references.frame_index
        ours = self._last_ours
        score = float(np.clip(1.0 - ours, 0.0, 1.0)) if self.config.score == "ratio" else wss_best
        return Match(
            int(frames[row]),
            score,
            state,
            self._query_count,
            frames[cand_rows[: self.config.top_k]],
            math.nan,
            {"tube": float(self._tube), "ratio": float(decision)},
        )

    def _ranked(self, wss: np.ndarray) -> tuple[int, np.ndarray]:
        """Best candidate index and the distinct candidate rows by WSS, best first."""
        order = np.argsort(-wss, kind="stable")
        rows = self._pos[order]
        _, first = np.unique(rows, return_index=True)
        return int(order[0]), rows[np.sort(first)]

    def _match(self, query: np.ndarray, query_index: int, frame: Any = None) -> Match:
        cfg = self.config
        self.references  # noqa: B018  (raises before reset())
        self.timing["full"] = 0.0
        self.timing["local"] = 0.0
        qs, q0 = self._embed_query(query)
        if self._tube == 0:  # the journey's first frame, or right after a failed ratio test
            return self._first_frame(qs, q0)
        t0 = time.perf_counter()
        wss, novelty = self._advance(qs, q0, None)
        if cfg.merge:
            wss = self._merge(wss)
        best, _ = self._ranked(wss)
        row = int(self._pos[best])
        if self._tracking and cfg.refill:
            wss = self._refill(qs, wss, row, novelty)
            best = int(np.argmax(wss))
            row = int(self._pos[best])
        decision, ours = ratio_value(wss, self._pos, best, cfg.window, cfg.ratio)
        self._last_ours = ours
        _, cand_rows = self._ranked(wss)
        self.timing["local"] = (time.perf_counter() - t0) * 1e3
        if self._tracking:
            if decision < cfg.th_recg:
                return self._answer(row, float(wss[best]), cand_rows, STATE_TRACKING, decision)
            # Lost: re-initialize (§3) from this frame.
            self._tracking = False
            self._attempt_state = STATE_REINITIALIZING
            self._clear_tube()
            return self._first_frame(qs, q0)
        if decision < cfg.th_init:
            answer = self._answer(row, float(wss[best]), cand_rows, STATE_TRACKING, decision)
            self._initialized(qs, q0, row)
            return answer
        return self._answer(row, float(wss[best]), cand_rows, self._attempt_state, decision)

    def _first_frame(self, qs: np.ndarray, q0: np.ndarray) -> Match:
        cfg = self.config
        best, cand_scores, decision = self._start_attempt(qs, q0)
        cand_rows = self._pos
        if decision < cfg.th_init:
            answer = self._answer(best, float(cand_scores[0]), cand_rows, STATE_TRACKING, decision)
            self._initialized(qs, q0, best)
            return answer
        return self._answer(best, float(cand_scores[0]), cand_rows, self._attempt_state, decision)
