"""The descriptor protocol and the vectorized distance functions all matchers share.

A descriptor turns one luma frame (``uint8``, shape ``(h, w)``, any size: each descriptor resizes to
its own input size) into a fixed-length vector. It declares the *metric* its vectors are compared
with; every distance here is "lower = more similar":

* ``"l1"``: average absolute difference (APD, ``fmpr.md`` eq. 3.1), on ``uint8`` or ``float32``
  vectors; returned as a mean over the ``dim`` values (so 0..255 for 8-bit images).
* ``"cosine"``: ``1 - cos`` on L2-normalized ``float32`` vectors (``fmpr.md`` eq. 3.11), in 0..2.
* ``"hamming"``: normalized Hamming distance of bit-packed ``uint8`` vectors, in 0..1.

Reference frames are stored with :meth:`Descriptor.describe` (one vector each). Query frames may be
described at several shifts (:meth:`Descriptor.describe_query`, shape ``(n_shift, dim)``): the
distance to a reference is the minimum over the shifts (the search window of ``fmpr.md`` 3.2–3.3,
applied on the query side so references are stored once).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from tubeloc.config import config_to_dict

Metric = Literal["l1", "cosine", "hamming"]


@runtime_checkable
class Descriptor(Protocol):
    """What every registered descriptor provides.

    Attributes:
        name: registry name.
        config: the frozen config dataclass it was built with.
        metric: how its vectors are compared (see module docstring).
        dim: length of one stored vector (bytes for ``"hamming"``).
        dtype: dtype of stored vectors.
    """

    name: str
    config: Any
    metric: Metric
    dim: int
    dtype: np.dtype

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """Reference descriptor of one luma frame ``(h, w) uint8`` → ``(dim,)`` of ``dtype``."""
        ...

    def describe_query(self, frame: np.ndarray) -> np.ndarray:
        """Query descriptor(s) of one frame → ``(n_shift, dim)`` (1 shift without a search)."""
        ...

    def distances(self, query: np.ndarray, references: np.ndarray) -> np.ndarray:
        """Distance of a query ``(n_shift, dim)`` (or ``(dim,)``) to ``references (n_ref, dim)``.

        Returns ``(n_ref,) float32``, the minimum over the query's shifts.
        """
        ...


class DescriptorBase:
    """Shared plumbing: batch description, distance dispatch by metric, identity key."""

    name: ClassVar[str] = ""
    metric: ClassVar[Metric] = "l1"

    def __init__(self, config: Any) -> None:
        self.config = config
        self.dim = 0
        self.dtype: np.dtype[Any] = np.dtype(np.float32)

    # --- identity -------------------------------------------------------------------------
    @property
    def key(self) -> str:
        """``name:hash`` of the config: maps built with other settings are not mixed up."""
        return descriptor_key(self.name, config_to_dict(self.config))

    # --- description ----------------------------------------------------------------------
    def describe(self, frame: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe_query(self, frame: np.ndarray) -> np.ndarray:
        return self.describe(frame)[None, :]

    def describe_batch(self, frames: Iterable[np.ndarray]) -> np.ndarray:
        """Reference descriptors of many frames → ``(n, dim)``."""
        rows = [self.describe(f) for f in frames]
        if not rows:
            return np.zeros((0, self.dim), self.dtype)
        return np.stack(rows)

    # --- comparison -----------------------------------------------------------------------
    def distances(self, query: np.ndarray, references: np.ndarray) -> np.ndarray:
        return pairwise_distances(query, references, self.metric).min(axis=0)

    def distance_matrix(self, queries: np.ndarray, references: np.ndarray) -> np.ndarray:
        """``(n_query, n_ref)`` distances between single-shift descriptors (no shift search)."""
        return pairwise_distances(queries, references, self.metric)


def descriptor_key(name: str, config: dict[str, Any]) -> str:
    digest = hashlib.sha1(json.dumps(config, sort_keys=True).encode()).hexdigest()[:10]
    return f"{name}:{digest}"


# ---- vectorized distances -------------------------------------------------------------------

_CHUNK_BYTES = 64 << 20  # bound on temporaries when a distance matrix is formed in pieces
_L1_BLOCK_BYTES = 384 << 10  # reference block for uint8 L1: stays in L2 cache (measured best)


def l1_distances(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Mean absolute difference ``(n_q, n_ref)`` between rows (APD, eq. 3.1).

    ``uint8`` inputs go through OpenCV's SIMD ``absdiff`` + row sums in chunks (exact integer
    sums, ~8x faster than numpy int16); other dtypes through chunked numpy.
    """
    q = np.atleast_2d(queries)
    r = np.atleast_2d(references)
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"dimension mismatch: query {q.shape[1]} vs reference {r.shape[1]}")
    dim = q.shape[1]
    if r.shape[0] == 0 or q.shape[0] == 0:
        return np.zeros((q.shape[0], r.shape[0]), np.float32)
    if q.dtype == np.uint8 and r.dtype == np.uint8:
        return _l1_uint8(q, r) / np.float32(dim)
    qf = q.astype(np.float32, copy=False)
    rf = r.astype(np.float32, copy=False)
    out = np.empty((q.shape[0], r.shape[0]), np.float32)
    step = max(1, _CHUNK_BYTES // max(1, 4 * dim * q.shape[0]))
    for start in range(0, r.shape[0], step):
        block = rf[start : start + step]
        out[:, start : start + step] = np.abs(qf[:, None, :] - block[None, :, :]).mean(axis=2)
    return out


def cosine_distances(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """``1 - cos`` between rows ``(n_q, n_ref)``; inputs need not be normalized."""
    q = np.atleast_2d(queries).astype(np.float32, copy=False)
    r = np.atleast_2d(references).astype(np.float32, copy=False)
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"dimension mismatch: query {q.shape[1]} vs reference {r.shape[1]}")
    qn = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    rn = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
    return (1.0 - qn @ rn.T).astype(np.float32, copy=False)


def hamming_distances(queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Normalized Hamming distance ``(n_q, n_ref)`` between bit-packed ``uint8`` rows, in 0..1.

    Counts differing bits with ``np.bitwise_count`` (popcount) on XOR, divided by ``8 * dim``.
    """
    q = np.atleast_2d(queries)
    r = np.atleast_2d(references)
    if q.dtype != np.uint8 or r.dtype != np.uint8:
        raise ValueError(f"hamming needs bit-packed uint8, got {q.dtype} and {r.dtype}")
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"dimension mismatch: query {q.shape[1]} vs reference {r.shape[1]}")
    if r.shape[0] == 0 or q.shape[0] == 0:
        return np.zeros((q.shape[0], r.shape[0]), np.float32)
    out = np.empty((q.shape[0], r.shape[0]), np.float32)
    step = max(1, _CHUNK_BYTES // max(1, q.shape[1] * q.shape[0]))
    for start in range(0, r.shape[0], step):
        block = r[start : start + step]
        bits = np.bitwise_count(q[:, None, :] ^ block[None, :, :]).sum(axis=2, dtype=np.int32)
        out[:, start : start + step] = bits
    return out / np.float32(8 * q.shape[1])


def _l1_uint8(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Exact L1 sums of uint8 rows: references in cache-sized blocks, every query row (shift)
    compared with a block while it is in cache (one pass over the references)."""
    import cv2

    out = np.empty((q.shape[0], r.shape[0]), np.float32)
    dim = q.shape[1]
    chunk = max(16, min(r.shape[0], _L1_BLOCK_BYTES // max(1, dim)))
    r = np.ascontiguousarray(r)
    tiles = [np.broadcast_to(q[i], (chunk, dim)).copy() for i in range(q.shape[0])]
    for start in range(0, r.shape[0], chunk):
        block = r[start : start + chunk]
        b = block.shape[0]
        for i, tile in enumerate(tiles):
            sums = cv2.reduce(cv2.absdiff(block, tile[:b]), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)
            out[i, start : start + b] = sums[:, 0]
    return out


_METRICS = {"l1": l1_distances, "cosine": cosine_distances, "hamming": hamming_distances}


def pairwise_distances(queries: np.ndarray, references: np.ndarray, metric: Metric) -> np.ndarray:
    """Dispatch to the distance of ``metric`` → ``(n_q, n_ref) float32``."""
    try:
        fn = _METRICS[metric]
    except KeyError:
        raise ValueError(f"unknown metric {metric!r} (valid: {', '.join(_METRICS)})") from None
    return fn(queries, references)


def similarity_from_distance(distance: np.ndarray | float, metric: Metric) -> np.ndarray:
    """Map a distance to a similarity in [0, 1] (higher = more similar), for scores and plots."""
    d = np.asarray(distance, dtype=np.float32)
    if metric == "l1":
        return 1.0 - np.clip(d / 255.0, 0.0, 1.0)
    if metric == "cosine":
        return 1.0 - np.clip(d / 2.0, 0.0, 1.0)
    return 1.0 - np.clip(d, 0.0, 1.0)


def describe_in_chunks(
    frames: Any, size: int, describe: Callable[[list[np.ndarray]], np.ndarray], dim: int
) -> np.ndarray:
    """``describe`` over ``frames`` in lists of ``size`` frames; rows concatenated.

    For descriptors whose engine takes a batch (ONNX Runtime, torch): ``(n, dim) float32``,
    ``(0, dim)`` for no frames.
    """
    rows: list[np.ndarray] = []
    chunk: list[np.ndarray] = []
    for frame in frames:
        chunk.append(frame)
        if len(chunk) == size:
            rows.append(describe(chunk))
            chunk = []
    if chunk:
        rows.append(describe(chunk))
    return np.concatenate(rows) if rows else np.zeros((0, dim), np.float32)
