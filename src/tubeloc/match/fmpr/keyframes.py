"""Two-stage key-frame recognition (``fmpr.md`` §7): SS, the decision, patches, the peak.

* :func:`similarity_score` — stage 1, ``SS`` of eq. 3.21;
* :func:`keyframe_decision` — eq. 3.22: matched / unmatched / stage 2;
* :func:`shift_weights`, :func:`patch_confidence` — stage 2, ``w_k`` and ``WCL``
  (eq. 3.17–3.20);
* :class:`PeakDetector` — the global MCL peak with a look-ahead;
* :func:`verify_keyframe` — our verification of a confirmed peak before it moves the track;
* :class:`KeyFrameState` — what the matcher keeps of each key frame of the map.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError

__all__ = [
    "KeyFrameState",
    "PeakDetector",
    "keyframe_decision",
    "patch_confidence",
    "shift_weights",
    "similarity_score",
    "verify_keyframe",
]


def similarity_score(apd: float, lower: float = 70.0, upper: float = 120.0) -> float:
    """Stage-1 similarity ``SS`` of eq. 3.21: 1 up to ``lower``, linear to 0 at ``upper``.

    ``SS = 1`` if ``apd ≤ lower``; ``(upper − apd) / (upper − lower)`` if ``lower < apd ≤
    upper``; 0 above (the spec's reading: the source swaps the two names in its text).
    """
    if apd <= lower:
        return 1.0
    if apd > upper:
        return 0.0
    return (upper - apd) / (upper - lower)


def keyframe_decision(ss: float, t_matched: float, t_unmatched: float) -> str:
    """Eq. 3.22: ``"matched"`` (SS > T_matched), ``"unmatched"`` (SS < T_unmatched) or
    ``"patches"`` (in between: stage 2 decides)."""
    if ss > t_matched:
        return "matched"
    if ss < t_unmatched:
        return "unmatched"
    return "patches"


def shift_weights(shifts: np.ndarray) -> np.ndarray:
    """``w_k`` of eq. 3.19 for every offline shift: ``1 − d(Δu, Δv) / d_max``.

    Args:
        shifts: ``(n_shift, 2)`` offline patch shifts (px); ``d`` is the Euclidean length,
            ``d_max`` the longest one (the corner of the grid, ``24·√2`` for ±24 px).

    Returns:
        ``(n_shift,) float64`` in [0, 1]; 1 at the zero shift, 0 at the corners.
    """
    d = np.hypot(shifts[:, 0].astype(np.float64), shifts[:, 1].astype(np.float64))
    d_max = float(d.max()) if d.size else 0.0
    return 1.0 - d / d_max if d_max > 0 else np.ones(len(shifts))


def patch_confidence(
    query_vectors: list[np.ndarray], shifted: list[np.ndarray], weights: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Stage 2 of §7: ``WCL`` of one key frame (eq. 3.17–3.20).

    For patch ``k`` the query's unit HOG vector at the patch's place is compared with the
    ``n_shift`` stored shifted versions by cosine similarity (a dot product of unit vectors);
    the best version gives ``c_k`` and its shift's weight ``w_k`` (eq. 3.19);
    ``WCL = Σ_k c_k · w_k / K`` (eq. 3.20).

    Args:
        query_vectors: K ``(dim_k,) float32`` unit vectors (:func:`patch_vector` of the query).
        shifted: K ``(n_shift, dim_k) float32`` stored versions (``Patch.shifted``).
        weights: ``(n_shift,)`` ``w`` per shift (:func:`shift_weights`).

    Returns:
        ``(WCL, best (K,) int64 shift rows, c (K,) float64)``; WCL = 0 for K = 0.
    """
    k = len(query_vectors)
    best = np.zeros(k, np.int64)
    sims = np.zeros(k, np.float64)
    total = 0.0
    for i, (q, versions) in enumerate(zip(query_vectors, shifted, strict=True)):
        cos = versions @ q
        j = int(np.argmax(cos))
        best[i] = j
        sims[i] = float(cos[j])
        total += float(sims[i]) * float(weights[j])
    return (total / k if k else 0.0), best, sims


class PeakDetector:
    """Online global-peak detection of one key frame's MCL curve (§7).

    A value above ``threshold`` that beats the best so far becomes the peak; the peak is
    reported (:meth:`update` returns it) once ``lookahead`` further updates did not beat it, so
    a first local maximum followed by a higher one within the look-ahead is not reported.
    Equal MCL values (a plateau, e.g. ``MCL = SS = 1`` on many frames near the key frame, when
    stage 1 alone matches) are ranked by ``tiebreak`` (the matcher passes ``−apd``: the frame
    most similar to the key frame is where the vehicle passed it); a plateau with equal
    tie-breaks too is reported at its middle frame. ``lookahead = 0`` reports the first value
    above the threshold. The ``payload`` given with the value that became the peak (the
    matcher passes the query descriptor, for the verification) is kept in :attr:`payload`,
    its clock in :attr:`payload_clock`.
    """

    def __init__(self, threshold: float, lookahead: int) -> None:
        self.threshold = threshold
        self.lookahead = lookahead
        self.best = (-math.inf, -math.inf)  # (MCL, tie-break)
        self.first = (-1, -1)  # (clock, query) where the peak (plateau) starts
        self.last = (-1, -1)  # ... and ends
        self.since = 0
        self.payload: Any = None
        self.payload_clock = -1

    def update(
        self, mcl: float, clock: int, query: int, tiebreak: float = 0.0, payload: Any = None
    ) -> tuple[float, int, int] | None:
        """Feed one MCL value; ``(peak MCL, its clock, its query index)`` when confirmed."""
        eps = 1e-9
        value, key = self.best
        equal = abs(mcl - value) <= eps
        if mcl > self.threshold and (mcl > value + eps or (equal and tiebreak > key + eps)):
            self.best = (mcl, tiebreak)
            self.first = self.last = (clock, query)
            self.since = 0
            self.payload = payload.copy() if isinstance(payload, np.ndarray) else payload
            self.payload_clock = clock
        elif equal and abs(tiebreak - key) <= eps and self.since == 0:
            self.last = (clock, query)  # an exact plateau goes on
        elif value > -math.inf:
            self.since += 1
        if self.best[0] > -math.inf and self.since >= self.lookahead:
            clock_mid = (self.first[0] + self.last[0]) // 2
            query_mid = (self.first[1] + self.last[1]) // 2
            return self.best[0], clock_mid, query_mid
        return None


def verify_keyframe(
    apd: np.ndarray, first_row: int, keyframe_row: int, tolerance: int, margin: float
) -> tuple[bool, int, float]:
    """The verification of a recognized key frame (our addition to §7).

    Args:
        apd: ``(m,)`` APD of the query frame at the MCL peak to the reference rows
            ``first_row .. first_row + m − 1`` (a window around the key frame and the track).
        first_row: the window's first reference row.
        keyframe_row: the key frame's reference row (inside the window).
        tolerance: rows either side of the key frame that count as "the key frame's place".
        margin: how much lower (APD units) the best row must be than every row farther than
            ``tolerance`` from the key frame.

    Returns:
        ``(accepted, best row, gap)``: accepted when the window's best row lies within
        ``tolerance`` of the key frame and ``gap`` = (best APD farther away) − (best APD near
        the key frame) ``>= margin``; ``gap = inf`` when no row is farther away.
    """
    rows = first_row + np.arange(apd.shape[0])
    near = np.abs(rows - keyframe_row) <= tolerance
    if not near.any():
        raise ValueError(f"key-frame row {keyframe_row} is outside the window")
    j = int(np.argmin(apd))
    best_near = float(apd[near].min())
    gap = float(apd[~near].min()) - best_near if (~near).any() else math.inf
    accepted = bool(near[j]) and gap >= margin
    return accepted, int(first_row + j), gap


class KeyFrameState:
    """What the matcher keeps of one key frame of the map (its row, patches, APD scale)."""

    def __init__(self, kf: Any, n_shift: int) -> None:
        self.id = int(kf.id)
        self.row = int(kf.ref_row)
        self.bboxes = [p.bbox_px for p in kf.patches]
        self.shifted = [np.ascontiguousarray(p.shifted, np.float32) for p in kf.patches]
        near = float(getattr(kf, "apd_near", math.nan))
        far = float(getattr(kf, "apd_far", math.nan))
        known = math.isfinite(near) and math.isfinite(far) and near < far
        self.scale = (near, far) if known else None
        for p, s in zip(kf.patches, self.shifted, strict=True):
            if s.shape[0] != n_shift:
                raise ConfigError(
                    f"key frame {kf.id} patch {p.id} stores {s.shape[0]} shifted versions, the "
                    f"map's shift grid has {n_shift}"
                )
