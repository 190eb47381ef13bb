"""FMPR offline motion types (``fmpr.md`` §2): ``d_i``, thresholds, stops, tunnels.

Pure functions over whole sequences; the single decoding pass that produces ``d_i`` lives in
:mod:`tubeloc.route.fmpr.build`. The shared pieces the online tracker reuses (:func:`tube_smooth`,
:func:`classify_motion`) are in :mod:`tubeloc.route.fmpr.model`.

* :class:`MotionMeter` — ``d_i`` frame by frame (what the decoding pass runs);
* :func:`motion_step` — ``d_i``: the minimum APD (eq. 3.1–3.3) between frame ``i``'s motion
  region cut out at every shift of the search window and frame ``i − 1``'s at zero shift.
* :func:`motion_thresholds` — ``T_stop`` and ``T_dead-slow`` from the sequence's own distribution
  of ``d`` (fractions of a quantile, the median by default), with a floor and absolute overrides.
* :func:`extend_stops` — refinement (a), the *stop frame offset* (our reading, see there).
* :func:`label_motion` — all of §2 in one call: smoothing, thresholds, classes, tunnels, offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tubeloc.describe.base import l1_distances
from tubeloc.describe.lowres import (
    RegionSpec,
    check_luma,
    region_descriptors,
    resize_to,
    shift_grid,
)
from tubeloc.route.fmpr.model import MOTION_STOP, classify_motion, tube_smooth

__all__ = [
    "MOTION_REGION",
    "MotionLabels",
    "MotionMeter",
    "extend_stops",
    "label_motion",
    "motion_region_descriptor",
    "motion_step",
    "motion_thresholds",
]


#: Motion region of ``fmpr.md`` §2: 256 × 64 in front of the vehicle, reduced to 64 × 16. The
#: place is not published: horizontally centred, centred vertically at 3/4 of the frame height
#: (the road just ahead of a forward-looking camera; our choice, pass another ``RegionSpec`` to
#: move it). Rows 328..391, columns 192..447 of a 640 × 480 frame.
MOTION_REGION = RegionSpec.centred((640, 480), (256, 64), (64, 16))


def motion_region_descriptor(
    frame: np.ndarray,
    region: RegionSpec = MOTION_REGION,
    max_shift: int = 0,
    shift_step: int = 1,
    working_size: tuple[int, int] = (640, 480),
) -> np.ndarray:
    """Motion-region descriptor(s) of one frame (``fmpr.md`` §2, the ``d_i`` of consecutive frames).

    The frame is resized to ``working_size`` first. Describe the previous frame with
    ``max_shift = 0`` and the current one with the search window; ``d_i`` is then the minimum of
    :func:`tubeloc.describe.base.l1_distances` over the rows. The shift range for this use is not
    published ("small, a few px"): choose it where the region leaves room (``MOTION_REGION``
    leaves ≥ 88 rows and 192 columns on every side).

    Args:
        frame: ``(h, w) uint8`` luma frame, any size.
        region: the region at working resolution (default :data:`MOTION_REGION`).
        max_shift, shift_step: the search window (see :func:`shift_grid`).
        working_size: ``(width, height)`` the frame is resized to.

    Returns:
        ``(n_shift, region.dim) uint8`` (``(1, 1024)`` at the default zero shift).
    """
    check_luma(frame)
    work = resize_to(frame, working_size)
    return region_descriptors(work, region, shift_grid(max_shift, shift_step))


def motion_step(current_shifted: np.ndarray, previous_zero: np.ndarray | None) -> float:
    """``d_i`` of one frame against the previous one (§2, eq. 3.1–3.3).

    Args:
        current_shifted: ``(n_shift, dim) uint8`` motion-region descriptors of frame ``i`` at
            every shift of the search window
            (:func:`tubeloc.describe.lowres.region_descriptors`).
        previous_zero: ``(dim,)`` or ``(1, dim) uint8`` frame ``i − 1`` at zero shift, ``None``
            for the first frame.

    Returns:
        The minimum APD over the shifts, 0..255; NaN for the first frame.
    """
    if previous_zero is None:
        return math.nan
    return float(l1_distances(current_shifted, previous_zero).min())


class MotionMeter:
    """``d_i`` of a stream of working-resolution frames (§2), one call per frame.

    Args:
        region: the motion region at working resolution (default :data:`MOTION_REGION`).
        max_shift, shift_step: the search window applied to the current frame (px, see
            :func:`tubeloc.describe.lowres.shift_grid`).
    """

    def __init__(
        self, region: RegionSpec = MOTION_REGION, max_shift: int = 0, shift_step: int = 1
    ) -> None:
        self.region = region
        self.shifts = shift_grid(max_shift, shift_step)
        self._zero = len(self.shifts) // 2
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the previous frame (the next call returns NaN)."""
        self._previous = None

    def __call__(self, frame: np.ndarray) -> float:
        """``d_i`` of ``frame`` (``(h, w) uint8`` at working size) against the previous call's
        frame; NaN on the first call."""
        region = region_descriptors(frame, self.region, self.shifts)
        d = motion_step(region, self._previous)
        self._previous = region[self._zero : self._zero + 1]
        return d


def motion_thresholds(
    d: np.ndarray,
    stop_fraction: float,
    dead_slow_fraction: float,
    quantile: float = 0.5,
    floor: float = 0.0,
    t_stop: float | None = None,
    t_dead_slow: float | None = None,
) -> tuple[float, float]:
    """``T_stop`` and ``T_dead-slow`` of §2 from the sequence's own ``d`` (not published).

    ``T = max(fraction · quantile(d), floor)`` for each threshold, unless given absolutely; the
    floor makes exactly repeated frames (``d = 0``, and a smoothed ``d`` of 0) stops even in a
    sequence that never moves, where a relative threshold would be 0. ``T_dead-slow`` is raised
    to ``T_stop`` when an override would put it below.

    Args:
        d: ``(n,)`` motion-region APD per frame (NaN ignored).
        stop_fraction, dead_slow_fraction: fractions of the quantile (``stop <= dead_slow``).
        quantile: which quantile of ``d`` the fractions refer to (0.5 = the median).
        floor: lowest value either threshold may take (APD units).
        t_stop, t_dead_slow: absolute overrides (``None`` = derive).

    Returns:
        ``(t_stop, t_dead_slow)``; both 0 when ``d`` has no finite value and nothing is given.

    Raises:
        ValueError: on fractions out of order or a quantile outside [0, 1].
    """
    if not 0 <= stop_fraction <= dead_slow_fraction:
        raise ValueError(
            f"need 0 <= stop_fraction <= dead_slow_fraction, got {stop_fraction}, "
            f"{dead_slow_fraction}"
        )
    if not 0 <= quantile <= 1:
        raise ValueError(f"quantile must be in [0, 1], got {quantile}")
    values = np.asarray(d, np.float64)
    values = values[np.isfinite(values)]
    level = float(np.quantile(values, quantile)) if values.size else 0.0
    stop = float(t_stop) if t_stop is not None else max(stop_fraction * level, floor)
    slow = float(t_dead_slow) if t_dead_slow is not None else max(dead_slow_fraction * level, floor)
    return stop, max(slow, stop)


def extend_stops(motion: list[str], offset: int) -> list[str]:
    """Refinement (a) of §2, the *stop frame offset* (the source does not specify it further).

    Our reading: when the vehicle stands behind another one (a queue at a light), the vehicle
    ahead drives off first; its motion fills the motion region and looks like ego-motion for a
    moment while we still stand. So the ``offset`` frames right after every run of ``stop`` frames
    are relabelled ``stop`` (frames already ``tunnel`` keep their label). ``offset = 0`` changes
    nothing.

    Args:
        motion: motion type per frame.
        offset: frames appended to the end of every stop run (>= 0).

    Returns:
        A new list.
    """
    if offset < 0:
        raise ValueError(f"stop offset must be >= 0, got {offset}")
    labels = np.asarray(motion, dtype=object)
    if offset == 0 or labels.size == 0:
        return list(motion)
    is_stop = labels == MOTION_STOP
    ends = np.flatnonzero(is_stop[:-1] & ~is_stop[1:]) + 1  # first frame after each stop run
    if ends.size == 0:
        return list(motion)
    reach = (ends[:, None] + np.arange(offset)[None, :]).ravel()
    reach = reach[reach < labels.size]
    movable = reach[np.isin(labels[reach], ("normal", "dead_slow"))]
    labels[movable] = MOTION_STOP
    return [str(v) for v in labels]


@dataclass(frozen=True)
class MotionLabels:
    """Result of :func:`label_motion`.

    Attributes:
        d_tube: ``(n,) float32`` tube-smoothed ``d_{i,tube}`` (centred window).
        motion: motion type per frame.
        t_stop, t_dead_slow: the thresholds used (APD units).
        t_tunnel: the mean-intensity threshold used (``None`` = tunnels not detected).
    """

    d_tube: np.ndarray
    motion: list[str]
    t_stop: float
    t_dead_slow: float
    t_tunnel: float | None


def label_motion(
    d: np.ndarray,
    mean_intensity: np.ndarray,
    *,
    window: int,
    stop_fraction: float,
    dead_slow_fraction: float,
    quantile: float = 0.5,
    floor: float = 0.0,
    t_stop: float | None = None,
    t_dead_slow: float | None = None,
    t_tunnel: float | None = None,
    stop_offset: int = 0,
) -> MotionLabels:
    """Motion type of every frame of a reference sequence (§2, offline).

    Smooths ``d`` with a centred tube window (:func:`tube_smooth`; frames where it is undefined,
    the first one, take the next defined value), derives the thresholds from the
    raw ``d`` (:func:`motion_thresholds`; tunnel frames are left out of the distribution), labels
    with :func:`classify_motion` (stop / dead_slow / normal; tunnel where the mean intensity is
    below ``t_tunnel``) and applies the stop frame offset (:func:`extend_stops`).

    Args:
        d: ``(n,)`` ``d_i`` per frame (NaN for the first).
        mean_intensity: ``(n,)`` mean luma per frame, 0..255.
        window: tube-smoothing window in frames.
        The rest: see :func:`motion_thresholds` and :func:`extend_stops`.
    """
    d = np.asarray(d, np.float64)
    mean_intensity = np.asarray(mean_intensity, np.float64)
    if d.shape != mean_intensity.shape or d.ndim != 1:
        raise ValueError(
            f"d and mean_intensity must be equal-length 1-D arrays, got {d.shape} and "
            f"{mean_intensity.shape}"
        )
    dark = mean_intensity < t_tunnel if t_tunnel is not None else np.zeros(d.shape, bool)
    stop, slow = motion_thresholds(
        d[~dark], stop_fraction, dead_slow_fraction, quantile, floor, t_stop, t_dead_slow
    )
    d_tube = tube_smooth(d, window, causal=False)
    # The first frame has no predecessor (d_0 = NaN); offline it takes the first defined value
    # after it, so a route that never moves is all stops from its first frame on.
    undefined = ~np.isfinite(d_tube)
    if undefined.any() and not undefined.all():
        defined = np.flatnonzero(~undefined)
        after = np.searchsorted(defined, np.flatnonzero(undefined)).clip(max=defined.size - 1)
        d_tube[undefined] = d_tube[defined[after]]
    motion = classify_motion(d_tube, stop, slow, mean_intensity, t_tunnel)
    motion = extend_stops(motion, stop_offset)
    return MotionLabels(d_tube, motion, stop, slow, t_tunnel)
