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
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["TubeFit", "adaptive_zeta", "apd_rows", "combine", "fit_tube"]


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


def apd_rows(query: np.ndarray, references: np.ndarray) -> np.ndarray:
    """Whole-frame APD with search window (eq. 3.1–3.3) of one query to a few references.

    The same values as ``l1_distances(query, references).min(axis=0)`` (exact integer sums
    over ``dim``, float32), computed shift by shift with OpenCV's ``absdiff`` against the
    reference block (which stays in cache): for the ~20–40 references of a search window that
    is several times faster than the general blocked path, which builds large tiles.

    Args:
        query: ``(n_shift, dim) uint8``; references: ``(m, dim) uint8``, C-contiguous.

    Returns:
        ``(m,) float32`` the minimum over the shifts.
    """
    n_shift, dim = query.shape
    m = references.shape[0]
    if m == 0:
        return np.zeros(0, np.float32)
    references = np.ascontiguousarray(references)
    query = np.ascontiguousarray(query)
    sums = np.empty((n_shift, m), np.int32)
    if m >= n_shift:  # loop over the shifts, the reference block stays in cache
        left = np.empty((m, dim), np.uint8)
        for i in range(n_shift):
            left[:] = query[i]
            diff = cv2.absdiff(references, left)
            sums[i] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[:, 0]
    else:  # few references (the motion region: 25 shifts, 1 reference): loop over those
        right = np.empty((n_shift, dim), np.uint8)
        for j in range(m):
            right[:] = references[j]
            diff = cv2.absdiff(query, right)
            sums[:, j] = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[:, 0]
    per_shift = sums.astype(np.float32) / np.float32(dim)
    return per_shift.min(axis=0)
