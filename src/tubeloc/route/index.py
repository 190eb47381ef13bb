"""Candidate retrieval for the global searches of large maps (issue 14): a faiss vector index.

A global search (nn's full search) compares a query with every reference: O(n_ref · dim) per
frame, 370 ms at 10^5 lowres references. :class:`CandidateIndex` returns a *shortlist* of rows
instead, which the caller re-ranks with the descriptor's own exact distance
(:func:`shortlist_distances`), so what is ranked is always the true distance; only which rows
are looked at is approximate.

* The index holds a proxy of the descriptors in float32 under L2: ``cosine`` rows are
  normalised (L2 on unit rows orders like cosine), ``hamming`` rows are unpacked to bits (L2² on
  bits is the Hamming distance), ``l1`` rows (``lowres``, ``sad``) are kept as they are (L2 is
  a proxy of L1; the exact re-ranking restores the order). With ``reduce > 0`` a PCA to that
  many dimensions comes first (randomized, on a sample of at most 20 000 rows; numpy, kept
  beside the faiss index: faiss's own PCA took 100 s on 3 072 dimensions here).
* ``flat`` is exact search of the proxy; ``hnsw`` (graph) and ``ivfpq`` (inverted lists of
  product-quantized codes) are approximate; ``auto`` keeps the caller's linear search below
  ``threshold`` rows and takes ``ivfpq`` above (measured at 10^5: recall@10 1.000 against
  HNSW's 0.969 at the same 0.17 ms, an index 19x smaller; docs/results.md §12.2).
* The index is kept in the map's ``arrays`` (``index/<descriptor key>/<kind>/faiss``, a
  serialized faiss index, ``.../mean`` and ``.../projection`` of the PCA, and
  ``.../fingerprint``), so it is written in the same transaction as the map
  and a crash never leaves a map and an index that disagree; an index whose fingerprint does
  not match its descriptor set is not used (rebuilt in memory, with a log line).

faiss is an optional dependency (extra ``maps``); without it :func:`available` is False and the
matchers keep their linear search.
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tubeloc.config import require_at_least
from tubeloc.errors import ConfigError
from tubeloc.route.rows import is_lazy, iter_bytes

log = logging.getLogger(__name__)

IndexKind = Literal["off", "auto", "flat", "hnsw", "ivfpq"]
_PCA_SAMPLE = 20_000
# Rows transformed at a time while adding (bounded temporaries), and while training on more
# than _TRAIN_ONE_CALL rows (BLAS may round a row's projection differently in another block
# size, so smaller training sets are still transformed in one call, bit for bit as before).
_ADD_ROWS = 65536
_TRAIN_ONE_CALL = 131072


def available() -> bool:
    """Whether faiss can be imported (``pip install tubeloc[maps]``)."""
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class IndexConfig:
    """Settings of the candidate index of a global search."""

    # off: linear search; auto: linear below threshold, ivfpq above; flat, hnsw, ivfpq: always.
    kind: IndexKind = "auto"
    # References from which "auto" uses the approximate index (below: today's linear search).
    threshold: int = 100_000
    # The same when the rows are read on demand (a linear pass reads the map file); results §15.
    threshold_on_demand: int = 10_000
    # PCA dimensions of the indexed proxy (0: the descriptor's own dimension).
    reduce: int = 64
    # Rows the index returns per query shift; they are re-ranked by the exact distance.
    shortlist: int = 64
    # HNSW: neighbours per node.
    hnsw_m: int = 32
    # HNSW: candidate list while building.
    ef_construction: int = 64
    # HNSW: candidate list while searching (at least the shortlist).
    ef_search: int = 128
    # IVF-PQ: inverted lists (0: 4 * sqrt(n)).
    ivf_lists: int = 0
    # IVF-PQ: lists visited per query.
    nprobe: int = 16
    # IVF-PQ: bytes per code (lowered to a divisor of the dimension).
    pq_bytes: int = 16

    def __post_init__(self) -> None:
        require_at_least(
            self, threshold=0, threshold_on_demand=0, reduce=0, shortlist=1, hnsw_m=2,
            ef_construction=1, ef_search=1, ivf_lists=0, nprobe=1, pq_bytes=1,
        )  # fmt: skip

    def resolved(self, n: int, on_demand: bool = False) -> str:
        """The index kind used for ``n`` references (``"off"``: linear search); ``on_demand``:
        the rows are read from the map file on demand (a map too large to load, see
        :class:`~tubeloc.route.rows.StoredRows`), where one linear pass reads them all — 0.9 s
        per query at 10^5 rows against 32 ms loaded (results §15) — so ``"auto"`` switches at
        ``threshold_on_demand`` instead."""
        if self.kind == "auto":
            limit = min(self.threshold, self.threshold_on_demand) if on_demand else self.threshold
            return "ivfpq" if n >= limit else "off"
        return self.kind


def fingerprint(data: np.ndarray, salt: bytes = b"") -> np.ndarray:
    """``(3,) int64``: rows, columns and CRC-32 of the descriptor bytes (which set an index
    was built from), continued over ``salt`` when given (what else the indexed rows depend
    on, e.g. tubing's centring mean: its index is fingerprinted by the stored descriptors and
    that, not by the float32 embedding, which a large map never holds whole). Rows read on
    demand from a map file use the CRC-32 the file stores beside them (written in the same
    transaction; maps written before it are read once)."""
    known = getattr(data, "crc32", None) if is_lazy(data) else None
    crc = 0
    if known is not None:  # stored with the rows (a map read on demand): no pass over them
        crc = int(known)
    else:
        for part in iter_bytes(data, 64 << 20):  # no copy of an array; a row source in pieces
            crc = zlib.crc32(part.data, crc)
    if salt:
        crc = zlib.crc32(salt, crc)
    return np.array([data.shape[0], data.shape[1], crc], np.int64)


def proxy(data: np.ndarray, metric: str) -> np.ndarray:
    """The float32 rows the index holds (module docstring)."""
    if metric == "hamming":
        return np.unpackbits(np.ascontiguousarray(data, np.uint8), axis=1).astype(np.float32)
    x = np.ascontiguousarray(data, np.float32)
    if metric == "cosine":
        norm = np.linalg.norm(x, axis=1, keepdims=True)
        x = x / np.maximum(norm, np.float32(1e-12))
    return x


class CandidateIndex:
    """A faiss index over the proxy of one descriptor set (module docstring)."""

    def __init__(
        self,
        index: Any,
        kind: str,
        metric: str,
        config: IndexConfig,
        mean: np.ndarray | None = None,
        projection: np.ndarray | None = None,
    ) -> None:
        self.index = index
        self.kind = kind
        self.metric = metric
        self.config = config
        self.mean = mean  # (dim,) float32, with projection (dim, reduce): the PCA; None: none
        self.projection = projection

    def transform(self, data: np.ndarray) -> np.ndarray:
        """The rows the faiss index holds: the proxy, PCA-reduced when there is one."""
        x = proxy(data, self.metric)
        if self.projection is None or self.mean is None:
            return x
        return np.ascontiguousarray((x - self.mean) @ self.projection, np.float32)

    @classmethod
    def build(cls, data: np.ndarray, metric: str, config: IndexConfig) -> CandidateIndex:
        """Index ``data (n, dim)``; ``config.resolved(n)`` must not be ``"off"``."""
        import faiss

        kind = config.resolved(data.shape[0], is_lazy(data))
        if kind == "off":
            raise ValueError("CandidateIndex.build: the config resolves to the linear search")
        n, d = data.shape[0], proxy(data[:1], metric).shape[1]
        rng = np.random.default_rng(0)
        sample = proxy(data[np.sort(rng.choice(n, min(n, _PCA_SAMPLE), replace=False))], metric)
        out_d = d if not config.reduce or config.reduce >= d else config.reduce
        mean = projection = None
        if out_d != d:
            mean, projection = _pca(sample, out_d, rng)
        inner: Any
        if kind == "flat":
            inner = faiss.IndexFlatL2(out_d)
        elif kind == "hnsw":
            inner = faiss.IndexHNSWFlat(out_d, config.hnsw_m)
            inner.hnsw.efConstruction = config.ef_construction
        elif kind == "ivfpq":
            lists = config.ivf_lists or max(1, int(4 * np.sqrt(n)))
            m = config.pq_bytes
            while out_d % m:
                m -= 1
            quant = faiss.IndexFlatL2(out_d)
            nbits = int(min(8, max(1, np.floor(np.log2(max(2, n // 39))))))  # ~39 points each
            inner = faiss.IndexIVFPQ(quant, out_d, min(lists, max(1, n // 39)), m, nbits)
        else:
            raise ConfigError(f"index kind {kind!r}: expected one of off, auto, flat, hnsw, ivfpq")
        out = cls(inner, kind, metric, config, mean, projection)
        if not inner.is_trained:
            lists_used = int(getattr(inner, "nlist", 0))  # k-means wants ~39+ points per list
            m_train = min(n, max(_PCA_SAMPLE, 64 * lists_used))
            train = np.sort(rng.choice(n, m_train, False))
            if m_train <= _TRAIN_ONE_CALL:  # as it always was (maps up to ~2.6 * 10^5 rows)
                inner.train(out.transform(data[train]))
            else:  # the proxy in blocks (10^6 lowres rows: 256 000 training rows, 3 GB whole)
                inner.train(np.concatenate([
                    out.transform(data[train[lo : lo + _ADD_ROWS]])
                    for lo in range(0, m_train, _ADD_ROWS)
                ]))  # fmt: skip
        for lo in range(0, n, _ADD_ROWS):  # bounded temporaries while adding
            inner.add(out.transform(data[lo : lo + _ADD_ROWS]))
        out._tune()
        return out

    def _tune(self) -> None:
        import faiss

        inner: Any = faiss.downcast_index(self.index)
        if self.kind == "hnsw":
            inner.hnsw.efSearch = max(self.config.ef_search, self.config.shortlist)
        elif self.kind == "ivfpq":
            inner.nprobe = self.config.nprobe

    def search(self, queries: np.ndarray, k: int | None = None) -> np.ndarray:
        """``(m, k)`` rows (``-1`` where fewer exist) nearest in the proxy to each query row."""
        q = self.transform(np.atleast_2d(queries))
        _d, rows = self.index.search(q, int(k or self.config.shortlist))
        return rows.astype(np.int64)

    # ---- storage in the map's arrays ---------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """``{"faiss": serialized index, "mean", "projection"}`` (the PCA ones when used)."""
        import faiss

        out = {"faiss": np.asarray(faiss.serialize_index(self.index), np.uint8)}
        if self.mean is not None and self.projection is not None:
            out.update(mean=self.mean, projection=self.projection)
        return out

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, np.ndarray], kind: str, metric: str, config: IndexConfig
    ) -> CandidateIndex:
        import faiss

        index = faiss.deserialize_index(np.ascontiguousarray(arrays["faiss"], np.uint8))
        out = cls(index, kind, metric, config, arrays.get("mean"), arrays.get("projection"))
        out._tune()
        return out


def _pca(sample: np.ndarray, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(d,)`` and the top-``k`` principal directions ``(d, k)`` of ``sample`` (randomized
    range finder with two power iterations: O(m d k), not O(d^3))."""
    mean = sample.mean(axis=0).astype(np.float32)
    x = (sample - mean).astype(np.float32)
    omega = rng.standard_normal((x.shape[1], k + 10)).astype(np.float32)
    y = x @ omega
    for _ in range(2):
        y, _r = np.linalg.qr(x @ (x.T @ y))
    q, _r = np.linalg.qr(y)
    _u, _s, vt = np.linalg.svd(q.T @ x, full_matrices=False)
    return mean, np.ascontiguousarray(vt[:k].T, np.float32)


def shortlist_distances(
    descriptor: Any, query: np.ndarray, data: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The distinct valid ``rows`` (of any shape) sorted by the descriptor's exact distance to
    ``query (n_shift, dim)``: ``(rows (m,), distances (m,))``, nearest first (ties by row)."""
    r = np.unique(rows[rows >= 0])
    d = descriptor.distances(query, data[r])
    order = np.lexsort((r, d))
    return r[order], np.asarray(d, np.float64)[order]


def index_for(
    route: Any,
    key: str,
    metric: str,
    config: IndexConfig,
    data: np.ndarray | None = None,
    tag: str = "",
    basis: tuple[Any, bytes] | None = None,
) -> CandidateIndex | None:
    """The candidate index of descriptor set ``key`` of ``route``: the one stored in the map
    when it was built from these descriptors with this kind, else one built now and kept in
    ``route.arrays`` (so that the next :meth:`RouteMap.save` stores it); ``None`` when the
    config resolves to the linear search. ``data`` (with a ``tag`` naming it): index these rows
    instead of the set's descriptors (tubing indexes its embedded references); ``basis``
    ``(rows, salt)``: what the index's fingerprint is taken of instead of the indexed rows
    (tubing: its stored descriptors and its centring mean)."""
    dset = route.descriptors(key)
    rows = dset.data if data is None else data
    kind = config.resolved(len(rows), is_lazy(rows))
    if kind == "off":
        return None
    if not available():
        raise ConfigError(
            f"a {kind} candidate index needs faiss (pip install 'tubeloc[maps]'), or set "
            f"index=off for the linear search"
        )
    base = f"index/{key}/{kind}" + (f"/{tag}" if tag else "")
    cache: dict[str, CandidateIndex] = route.__dict__.setdefault("_candidate_indexes", {})
    if base in cache:
        return cache[base]
    fp = fingerprint(rows) if basis is None else fingerprint(*basis)
    stored = {n[len(base) + 1 :]: a for n, a in route.arrays.items() if n.startswith(base + "/")}
    if "faiss" in stored and np.array_equal(stored.get("fingerprint", np.zeros(0)), fp):
        index = CandidateIndex.from_arrays(stored, kind, metric, config)
    else:
        if stored:
            log.info("the stored %s index of %s does not match its descriptors: rebuilt", kind, key)
        for n in list(route.arrays):
            if n.startswith(base + "/"):
                del route.arrays[n]
        index = CandidateIndex.build(rows, metric, config)
        for n, a in {**index.to_arrays(), "fingerprint": fp}.items():
            route.arrays[f"{base}/{n}"] = a
    cache[base] = index
    return index
