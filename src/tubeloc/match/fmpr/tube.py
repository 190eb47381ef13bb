"""The tube of frames (``fmpr.md`` §8.2–§8.4): line fit, search range, APD, combination.

* :func:`fit_tube` / :class:`TubeFit` — the least-SSE line through the tube's points among a
  set of slopes (§8.2);
* :func:`adaptive_zeta` — the search range widened by the fit's prediction interval (ours);
* :func:`apd_rows` — whole-frame APD with search window against a few reference rows
  (eq. 3.1–3.3), the cost of one tracked frame;
* :func:`combine` — ``I_final`` from ``I_est`` and ``I_calc`` (eq. 3.23–3.24).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["TubeFit", "adaptive_zeta", "apd_blocks", "apd_rows", "combine", "fit_tube"]


def combine(i_est: int, i_calc: int, apd_est: float, apd_calc: float) -> int:
    """``I_final`` of eq. 3.23–3.24, rounded (halves up) to a reference row.

    ``W_est = apd_calc / (apd_est + apd_calc)``, ``W_calc = apd_est / (apd_est + apd_calc)``:
    the one with the smaller APD weighs more; both 0 → the midpoint.
    """
    total = apd_est + apd_calc
    if total <= 0:
        value = 0.5 * (i_est + i_calc)
    else:
        value = (apd_calc * i_est + apd_est * i_calc) / total
    return math.floor(value + 0.5)


@dataclass(frozen=True)
class TubeFit:
    """The line of §8.2 through the tube's points: ``row = slope · clock + intercept``.

    Attributes:
        slope: from the slope set; intercept: least squares for that slope.
        sse: its sum of squared errors; n: points fitted.
        x_mean, sxx: mean clock and ``Σ (x − x̄)²`` of the points (prediction interval).
    """

    slope: float
    intercept: float
    sse: float
    n: int
    x_mean: float
    sxx: float

    def at(self, clock: float) -> float:
        return self.slope * clock + self.intercept


def fit_tube(x: np.ndarray, y: np.ndarray, slopes: np.ndarray) -> TubeFit:
    """The line with the smallest SSE among lines with a slope from ``slopes`` (§8.2).

    For a fixed slope ``φ`` the best intercept is ``ȳ − φ x̄`` and the SSE is the parabola
    ``S_yy − 2 φ S_xy + φ² S_xx`` (centred sums), minimal at the least-squares slope
    ``S_xy / S_xx``; so the best slope of the set is the one nearest it (ties: the smaller,
    as a scan of the set in order would keep). Exact, O(N), no scan needed.

    Args:
        x, y: ``(N,)`` clocks and rows of the tube (N >= 1; one point: the smallest slope of the
            set through it — callers use a prior slope instead).
        slopes: ``(n,)`` the slope set, ascending.

    Returns:
        :class:`TubeFit`.
    """
    xs = [float(v) for v in x]  # a tube holds a few points: plain floats beat numpy here
    ys = [float(v) for v in y]
    n = len(xs)
    xm, ym = sum(xs) / n, sum(ys) / n
    dx = [v - xm for v in xs]
    dy = [v - ym for v in ys]
    sxx = sum(a * a for a in dx)
    sxy = sum(a * b for a, b in zip(dx, dy, strict=True))
    syy = sum(b * b for b in dy)
    if sxx > 0:
        i = int(np.searchsorted(slopes, sxy / sxx))
        best_err = math.inf
        slope = float(slopes[0])
        for j in (i - 1, i):  # the grid slopes either side of the least-squares slope
            if 0 <= j < len(slopes):
                phi = float(slopes[j])
                err = syy - 2 * phi * sxy + phi * phi * sxx
                if err < best_err:  # strict: the smaller slope wins a tie
                    best_err, slope = err, phi
    else:
        slope = float(slopes[0])
    sse = max(syy - 2 * slope * sxy + slope * slope * sxx, 0.0)
    return TubeFit(slope, ym - slope * xm, sse, n, xm, sxx)


def adaptive_zeta(fit: TubeFit, clock: float, zeta: int, zeta_max: int, kappa: float) -> int:
    """Search range from the tube fit's uncertainty (our addition to §8.3).

    ``ζ = min(zeta_max, zeta + ceil(κ · σ_pred))`` with the prediction standard deviation of a
    straight-line fit, ``σ_pred = s · sqrt(1 + 1/N + (x − x̄)² / S_xx)``, ``s² = SSE / (N − 2)``.
    Fewer than 3 points (no residual estimate) → ``zeta_max``.
    """
    if fit.n < 3 or fit.sxx <= 0:
        return zeta_max
    s = math.sqrt(fit.sse / (fit.n - 2))
    sigma = s * math.sqrt(1.0 + 1.0 / fit.n + (clock - fit.x_mean) ** 2 / fit.sxx)
    return int(min(zeta_max, zeta + math.ceil(kappa * sigma - 1e-9)))


# Reference rows per absdiff call of apd_blocks: a chunk, the query rows repeated and their
# difference stay in the core's cache, and the work arrays are reused. Fresh ~0.5 MB
# temporaries per call (the whole block, as apd_rows had) can page-fault on every frame: the
# 81 + 64 rows of the belief took ~1 ms that way in a loop against ~0.19 ms here (one core,
# loaded machine, benchmarks/fmpr_timing.py's results §9.9).
APD_CHUNK = 96  # the belief's band (81 rows) and its sample (64) are one chunk each
_WORK = threading.local()  # per thread: {(n_shift, dim): (query rows, difference, row sums)}


def _apd_work(n_shift: int, dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = getattr(
        _WORK, "arrays", None
    )
    if cache is None:
        cache = _WORK.arrays = {}
    work = cache.get((n_shift, dim))
    if work is None:
        if len(cache) > 8:
            cache.clear()
        work = cache[(n_shift, dim)] = (
            np.empty((n_shift, APD_CHUNK, dim), np.uint8),
            np.empty((APD_CHUNK, dim), np.uint8),
            np.empty((APD_CHUNK, 1), np.int32),
        )
    return work


def apd_blocks(query: np.ndarray, blocks: Sequence[np.ndarray]) -> np.ndarray:
    """:func:`apd_rows` of ``query`` to the rows of several blocks, in order — the same values
    as ``apd_rows(query, np.concatenate(blocks))`` without building the concatenation (a
    band of the map is a view of its rows, read in place).

    Exact integer L1 sums per (shift, reference) with OpenCV's ``absdiff`` and ``reduce``,
    :data:`APD_CHUNK` reference rows at a time against the query rows repeated (filled once
    per call), in reused work arrays; then ``sums / dim`` in float32 and the minimum over the
    shifts, as :func:`apd_rows`.

    Args:
        query: ``(n_shift, dim) uint8``; blocks: ``(m_i, dim) uint8`` arrays.

    Returns:
        ``(Σ m_i,) float32``.
    """
    query = np.ascontiguousarray(query)
    n_shift, dim = query.shape
    m = sum(int(b.shape[0]) for b in blocks)
    if m == 0:
        return np.zeros(0, np.float32)
    left, diff, row_sums = _apd_work(n_shift, dim)
    rows = min(m, APD_CHUNK)
    for i in range(n_shift):
        left[i, :rows] = query[i]
    sums = np.empty((n_shift, m), np.int32)
    at = 0
    for block in blocks:
        block = np.ascontiguousarray(block)
        for a in range(0, block.shape[0], APD_CHUNK):
            chunk = block[a : a + APD_CHUNK]
            k = chunk.shape[0]
            for i in range(n_shift):
                d = cv2.absdiff(chunk, left[i, :k], dst=diff[:k])
                r = cv2.reduce(d, 1, cv2.REDUCE_SUM, dst=row_sums[:k], dtype=cv2.CV_32S)
                sums[i, at : at + k] = r[:, 0]
            at += k
    per_shift = sums.astype(np.float32) / np.float32(dim)
    return per_shift.min(axis=0)


def apd_rows(query: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Whole-frame APD with search window (eq. 3.1–3.3) of one query to a few references.

    The same values as ``l1_distances(query, references).min(axis=0)`` (exact integer sums
    over ``dim``, float32), computed shift by shift with OpenCV's ``absdiff`` against blocks
    of references that stay in cache (:func:`apd_blocks`): for the ~20–150 references of a
    search window or a belief's band that is several times faster than the general blocked
    path, which builds large tiles.

    Args:
        query: ``(n_shift, dim) uint8``; references: ``(m, dim) uint8``, C-contiguous.

    Returns:
        ``(m,) float32`` the minimum over the shifts.
    """
    n_shift, dim = query.shape
    m = references.shape[0]
    if m == 0:
        return np.zeros(0, np.float32)
    if m >= n_shift:  # loop over the shifts, each chunk of references stays in cache
        return apd_blocks(query, [references])
    references = np.ascontiguousarray(references)
    query = np.ascontiguousarray(query)
    # few references (the motion region: 25 shifts, 1 reference): loop over those
    sums = np.empty((n_shift, m), np.int32)
    right = np.empty((n_shift, dim), np.uint8)
    for j in range(m):
        right[:] = references[j]
        diff = cv2.absdiff(query, right)
        sums[:, j] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[:, 0]
    per_shift = sums.astype(np.float32) / np.float32(dim)
    return per_shift.min(axis=0)
