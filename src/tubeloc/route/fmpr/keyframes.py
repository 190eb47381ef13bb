"""FMPR potential key frames and their evaluation (``fmpr.md`` §4–§5, eq. 3.4–3.8).

* :func:`average_d_ref` (eq. 3.4), :func:`keyframe_spacing` (eq. 3.5);
* :func:`potential_keyframes` — reference frames with ``d_r > ceil(AVG d_ref)``, sorted by ``d_r``
  descending, taken greedily at least ``L_key`` apart in accumulated APD;
* :func:`candidate_distances` — ``d_{p,i}``: whole-frame APD with the search window between every
  potential key frame and every reference frame (one vectorized ``l1_distances`` call);
* :func:`theta` (eq. 3.6–3.8) — ``θ_p = VAR d_p / AVG d_p`` over the frames outside ``p``'s own
  neighbourhood (our choice, see :func:`neighbourhood_mask`);
* :func:`kmeans_two` — 1-D k-means with k = 2 (initial centres: min and max), the split of §5;
* :func:`apd_scales` — per key frame, the APD of "the same place" (its immediate neighbours) and
  of "another place" (``AVG d_p``): the route's own scale for the SS bounds of eq. 3.21 (our
  addition; the source's fixed 70 / 120 saturate on routes whose APDs lie lower).
"""

from __future__ import annotations

import math

import numpy as np

from tubeloc.describe.base import l1_distances

__all__ = [
    "apd_scales",
    "average_d_ref",
    "candidate_distances",
    "keyframe_spacing",
    "kmeans_two",
    "neighbourhood_mask",
    "potential_keyframes",
    "theta",
]


def average_d_ref(d_ref: np.ndarray) -> float:
    """``AVG d_ref = Σ_r d_r / R`` over the reference frames (eq. 3.4); NaN entries (the first
    frame of the route has no ``d``) are left out. NaN when none is finite."""
    values = np.asarray(d_ref, np.float64)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def keyframe_spacing(l_expected: float, fps: float, avg_d_ref: float) -> float:
    """``L_key = L_expected · f · AVG d_ref`` (eq. 3.5, not rounded): the accumulated APD the
    vehicle covers in ``L_expected`` seconds at the average change per frame."""
    return float(l_expected) * float(fps) * float(avg_d_ref)


def potential_keyframes(
    d_ref: np.ndarray, accumulated: np.ndarray, avg_d_ref: float, l_key: float
) -> np.ndarray:
    """Potential key frames (§4).

    Candidates are reference rows with ``d_r > ceil(AVG d_ref)`` (the ceiling of the 0..255 APD
    average, as the source writes it), sorted by ``d_r`` descending (stable: the earlier frame
    first on ties). Taken greedily in that order; a candidate closer than ``L_key`` in accumulated
    APD to one already taken (``|acc_c − acc_k| < L_key``) is skipped.

    Args:
        d_ref: ``(n_ref,)`` ``d_r`` per reference row (NaN never qualifies).
        accumulated: ``(n_ref,)`` running sum of ``d_r`` (distance along the route).
        avg_d_ref: eq. 3.4.
        l_key: eq. 3.5 (0 = no spacing).

    Returns:
        ``(n_cand,) int64`` reference rows in §4 order (``d_r`` descending).
    """
    d = np.asarray(d_ref, np.float64)
    acc = np.asarray(accumulated, np.float64)
    if d.shape != acc.shape or d.ndim != 1:
        raise ValueError(f"d_ref and accumulated must be equal 1-D, got {d.shape}, {acc.shape}")
    if not math.isfinite(avg_d_ref):
        return np.zeros(0, np.int64)
    above = np.flatnonzero(np.nan_to_num(d, nan=-np.inf) > math.ceil(avg_d_ref))
    order = above[np.argsort(-d[above], kind="stable")]
    taken: list[int] = []
    taken_acc = np.zeros(0)
    for row in order.tolist():  # greedy: each pick depends on the previous ones
        if taken and np.min(np.abs(taken_acc - acc[row])) < l_key:
            continue
        taken.append(row)
        taken_acc = np.append(taken_acc, acc[row])
    return np.asarray(taken, np.int64)


def candidate_distances(candidate_queries: np.ndarray, references: np.ndarray) -> np.ndarray:
    """``d_{p,i}``: whole-frame APD with the search window (eq. 3.1–3.3) for every pair.

    Args:
        candidate_queries: ``(n_cand, n_shift, dim) uint8`` each potential key frame described at
            every query shift (:meth:`LowResDescriptor.describe_query`).
        references: ``(n_ref, dim) uint8`` the reference descriptors (zero shift).

    Returns:
        ``(n_cand, n_ref) float32``, the minimum over the shifts, 0..255.
    """
    q = np.asarray(candidate_queries)
    if q.ndim != 3:
        raise ValueError(f"candidate_queries must be (n_cand, n_shift, dim), got shape {q.shape}")
    n_cand, n_shift, dim = q.shape
    if n_cand == 0:
        return np.zeros((0, len(references)), np.float32)
    flat = l1_distances(q.reshape(n_cand * n_shift, dim), references)
    return flat.reshape(n_cand, n_shift, -1).min(axis=1)


def neighbourhood_mask(rows: np.ndarray, n_ref: int, radius: int) -> np.ndarray:
    """``(n_rows, n_ref) bool``: True where reference ``i`` lies *outside* ``|i − row| <= radius``.

    The frames right around a candidate show the same place; they would dominate ``VAR d_p``
    (our choice, ``fmpr.md`` §5). ``radius = 0`` excludes only the candidate itself.
    """
    if radius < 0:
        raise ValueError(f"neighbourhood radius must be >= 0, got {radius}")
    r = np.asarray(rows, np.int64)
    return np.abs(np.arange(n_ref)[None, :] - r[:, None]) > radius


def theta(distances: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``θ_p = VAR d_p / AVG d_p`` (eq. 3.6–3.8) per row of ``distances``.

    ``AVG d_p = Σ_i d_{p,i} / F``, ``VAR d_p = Σ_i (d_{p,i} − AVG d_p)² / (F − 1)`` over the ``F``
    frames where ``mask`` is True. Small ``θ`` = far from everything and uniformly so (a good key
    frame).

    Args:
        distances: ``(n_cand, n_ref)`` ``d_{p,i}``.
        mask: ``(n_cand, n_ref) bool`` frames to use (default all).

    Returns:
        ``(n_cand,) float64``; NaN where ``F < 2`` or ``AVG d_p = 0``.
    """
    d = np.asarray(distances, np.float64)
    if d.ndim != 2:
        raise ValueError(f"distances must be (n_cand, n_ref), got shape {d.shape}")
    m = np.ones(d.shape, bool) if mask is None else np.asarray(mask, bool)
    if m.shape != d.shape:
        raise ValueError(f"mask shape {m.shape} differs from distances {d.shape}")
    count = m.sum(axis=1).astype(np.float64)
    total = np.where(m, d, 0.0).sum(axis=1)
    avg = np.divide(total, count, out=np.full(count.shape, np.nan), where=count > 0)
    dev = np.where(m, d - avg[:, None], 0.0)
    var = np.divide(
        (dev * dev).sum(axis=1), count - 1, out=np.full(count.shape, np.nan), where=count > 1
    )
    ok = (count > 1) & (avg > 0)
    return np.divide(var, avg, out=np.full(count.shape, np.nan), where=ok)


def kmeans_two(values: np.ndarray, max_iter: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """k-means with k = 2 on 1-D values, initialised at their min and max (deterministic).

    Lloyd iterations until the assignment no longer changes. A value equally far from both
    centres goes to the lower one; when all values are equal every value is in the lower cluster.

    Args:
        values: ``(n,)`` finite values (``n >= 1``).

    Returns:
        ``low (n,) bool`` membership of the cluster with the smaller centre, and ``centres (2,)
        float64`` ``[low, high]`` (the high centre equals the low one when that cluster is empty).

    Raises:
        ValueError: on an empty or non-finite input.
    """
    x = np.asarray(values, np.float64).ravel()
    if x.size == 0 or not np.isfinite(x).all():
        raise ValueError("kmeans_two needs at least one value, all finite")
    centres = np.array([x.min(), x.max()])
    low = np.ones(x.size, bool)
    for _ in range(max_iter):
        new_low = np.abs(x - centres[0]) <= np.abs(x - centres[1])
        if new_low.all():
            low = new_low
            centres = np.array([x.mean(), x.mean()])
            break
        centres = np.array([x[new_low].mean(), x[~new_low].mean()])
        if np.array_equal(new_low, low):
            break
        low = new_low
    return low, centres


def apd_scales(
    distances: np.ndarray, rows: np.ndarray, near_radius: int, far_radius: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``distances``: the mean APD to the frames right around it and far from it.

    ``near`` = mean ``d_{p,i}`` over ``1 <= |i − p| <= near_radius`` (the same place seen one or
    two frames apart: how low an APD to ``p`` gets on this route); ``far`` = ``AVG d_p`` over
    ``|i − p| > far_radius`` (eq. 3.6 with :func:`neighbourhood_mask`: another place). Our
    addition, for per-key-frame SS bounds (eq. 3.21).

    Args:
        distances: ``(n, n_ref)`` ``d_{p,i}`` (:func:`candidate_distances`).
        rows: ``(n,)`` the reference row ``p`` of each distance row.
        near_radius: >= 1; far_radius: >= 0.

    Returns:
        ``near (n,) float64`` and ``far (n,) float64``; NaN where no frame qualifies.
    """
    d = np.asarray(distances, np.float64)
    r = np.asarray(rows, np.int64)
    if d.ndim != 2 or d.shape[0] != r.shape[0]:
        raise ValueError(f"distances must be (len(rows), n_ref), got {d.shape} for {r.shape}")
    if near_radius < 1 or far_radius < 0:
        raise ValueError(f"need near_radius >= 1, far_radius >= 0, got {near_radius}, {far_radius}")
    offset = np.abs(np.arange(d.shape[1])[None, :] - r[:, None])
    out = []
    for mask in ((offset >= 1) & (offset <= near_radius), offset > far_radius):
        count = mask.sum(axis=1)
        total = np.where(mask, d, 0.0).sum(axis=1)
        out.append(np.divide(total, count, out=np.full(len(r), np.nan), where=count > 0))
    return out[0], out[1]
