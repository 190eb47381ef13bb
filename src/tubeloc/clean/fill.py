"""Reference-guided completion: fill a hole with what the matched reference frame saw there.

The background behind a parked car or a pedestrian has usually been *seen* — in the reference
traversal, at the place the localizer just matched. :class:`ReferenceFill` completes a query
frame's hole in four steps:

1. **align** the reference to the query (:func:`tubeloc.clean.align.align`) leaving the hole
   (and the reference's own known objects) out, so the flow inside the hole is the flow of the
   background around it;
2. **harmonize** colour and illumination: per channel, a smooth log-gain field
   ``log(G∗query) − log(G∗reference)`` measured on the valid pixels around the hole and
   carried into it by normalized convolution (:func:`~tubeloc.clean.align.fill_field`), so a
   day reference fills a dusk query with dusk colours and the seam does not show;
3. **paste** the aligned, harmonized reference into the hole where it covers it (inside the
   reference image and not on one of its own objects);
4. **fall back and refine**: what the reference does not cover is completed by the inpainting
   model ``fallback`` (Telea by default; any model of :func:`tubeloc.inpaint.api.inpaint`),
   and a thin band along the seam (``seam_px``) is re-filled by the model ``refine`` from both
   sides, which hides the last misalignment at the hole's edge.

Valid pixels (outside the hole) are returned bit-identical, as for every tubeloc inpainter.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from tubeloc.clean.align import AlignConfig, align, fill_field

__all__ = ["ReferenceFill", "ReferenceFillConfig", "ReferenceFillResult"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReferenceFillConfig:
    """Reference-guided completion settings (module docstring; chosen on the ``occluded``
    synthetic preset, ``benchmarks/clean_quality.py``)."""

    align: AlignConfig = field(default_factory=AlignConfig)  # reference-to-query alignment
    gain_sigma: float = 6.0  # px at working width: scale of the illumination gain field
    ring_px: int = 12  # px around the hole (working width) where the gain is measured
    fallback: str = "telea"  # model for what the reference does not cover
    refine: str = "telea"  # model re-filling the seam band ("none" = no refinement)
    seam_px: int = 2  # seam band width inside the hole edge (full resolution)
    grow_px: int = 2  # the hole is grown by this before aligning (object fringes)

    def __post_init__(self) -> None:
        if self.gain_sigma <= 0 or self.ring_px < 1:
            raise ValueError("gain_sigma must be > 0 and ring_px >= 1")
        if self.seam_px < 0 or self.grow_px < 0:
            raise ValueError("seam_px and grow_px must be >= 0")


@dataclass
class ReferenceFillResult:
    """A completed frame and how it was made.

    Attributes:
        image: the completed frame (same shape and dtype as the query).
        covered: share of the hole filled from the reference (the rest: ``fallback``).
        inliers: homography inliers of the alignment.
        ms: time per step (``align``, ``harmonize``, ``fallback``, ``refine``).
    """

    image: np.ndarray
    covered: float
    inliers: int
    ms: dict[str, float]


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _inpaint(image: np.ndarray, hole: np.ndarray, model: str) -> np.ndarray:
    from tubeloc.inpaint.api import inpaint

    if not hole.any():
        return image
    return np.asarray(inpaint(image, hole, model=model))


class ReferenceFill:
    """``fill(query, hole, reference, reference_mask=None) -> ReferenceFillResult``.

    ``query`` ``(H, W[, 3]) uint8``; ``hole`` ``bool (H, W)``; ``reference`` ``(h, w[, 3])
    uint8`` in the same channel order (any size: a map thumbnail is upsampled);
    ``reference_mask`` ``bool (h, w)``: the reference's own objects, never pasted. No I/O.
    """

    def __init__(self, config: ReferenceFillConfig | None = None) -> None:
        from tubeloc.inpaint.api import check_model

        self.config = config or ReferenceFillConfig()
        check_model(self.config.fallback, "fallback model")
        if self.config.refine != "none":
            check_model(self.config.refine, "refinement model")

    def __call__(
        self,
        query: np.ndarray,
        hole: np.ndarray,
        reference: np.ndarray,
        reference_mask: np.ndarray | None = None,
    ) -> ReferenceFillResult:
        cfg = self.config
        query = np.asarray(query)
        hole = np.asarray(hole, bool)
        if query.dtype != np.uint8 or reference.dtype != np.uint8:
            raise ValueError(f"expected uint8 frames, got {query.dtype} and {reference.dtype}")
        if hole.shape != query.shape[:2]:
            raise ValueError(f"hole is {hole.shape}, the query is {query.shape[:2]}")
        if (query.ndim == 3) != (reference.ndim == 3):
            if query.ndim == 2:
                reference = cv2.cvtColor(reference, cv2.COLOR_BGR2GRAY)
            else:
                reference = cv2.cvtColor(reference, cv2.COLOR_GRAY2BGR)
        t0 = time.perf_counter()
        if not hole.any():
            return ReferenceFillResult(query.copy(), 0.0, 0, {})
        grown = cv2.dilate(hole.astype(np.uint8), _disk(cfg.grow_px)) > 0 if cfg.grow_px else hole
        alignment = align(
            query, reference, cfg.align, query_mask=grown, reference_mask=reference_mask
        )
        valid = None if reference_mask is None else ~np.asarray(reference_mask, bool)
        warped, covered = alignment.warp(reference, valid)
        t1 = time.perf_counter()
        filled = self._harmonize(query, warped, hole, covered)
        out = query.copy()
        paste = hole & covered
        out[paste] = filled[paste]
        t2 = time.perf_counter()
        rest = hole & ~covered
        if rest.any():
            out = np.where(
                rest[..., None] if out.ndim == 3 else rest, _inpaint(out, rest, cfg.fallback), out
            )
        t3 = time.perf_counter()
        if cfg.refine != "none" and cfg.seam_px > 0:
            inner = cv2.erode(hole.astype(np.uint8), _disk(cfg.seam_px)) > 0
            seam = hole & ~inner
            if seam.any() and inner.any():
                out = _inpaint(out, seam, cfg.refine)
        t4 = time.perf_counter()
        out = np.where(hole[..., None] if out.ndim == 3 else hole, out, query)
        ms = {
            "align": (t1 - t0) * 1e3,
            "harmonize": (t2 - t1) * 1e3,
            "fallback": (t3 - t2) * 1e3,
            "refine": (t4 - t3) * 1e3,
        }
        share = float(paste.sum() / max(hole.sum(), 1))
        return ReferenceFillResult(out.astype(np.uint8), share, alignment.inliers, ms)

    def _harmonize(
        self, query: np.ndarray, warped: np.ndarray, hole: np.ndarray, covered: np.ndarray
    ) -> np.ndarray:
        """The warped reference with the query's light: a smooth per-channel log-gain field
        measured in a ring around the hole and carried into it."""
        cfg = self.config
        H, W = query.shape[:2]
        width = min(cfg.align.width, W)
        scale = width / W
        size = (width, max(8, round(H * scale)))
        q = cv2.resize(query, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        r = cv2.resize(warped, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        small_hole = cv2.resize(hole.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        small_cov = cv2.resize(covered.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        small_hole = cv2.dilate(small_hole.astype(np.uint8), _disk(1)) > 0
        ring = cv2.dilate(small_hole.astype(np.uint8), _disk(cfg.ring_px)) > 0
        known = ring & ~small_hole & small_cov
        if q.ndim == 2:
            q, r = q[..., None], r[..., None]
        weight = known.astype(np.float32)
        if weight.sum() < 10:
            return warped
        wq = cv2.GaussianBlur(q * weight[..., None], (0, 0), cfg.gain_sigma)
        wr = cv2.GaussianBlur(r * weight[..., None], (0, 0), cfg.gain_sigma)
        wsum = cv2.GaussianBlur(weight, (0, 0), cfg.gain_sigma)
        if wq.ndim == 2:
            wq, wr = wq[..., None], wr[..., None]
        ok = wsum > 0.05
        log_gain = np.zeros(q.shape, np.float32)
        log_gain[ok] = np.log((wq[ok] + 2.0) / (wr[ok] + 2.0))
        log_gain = fill_field(log_gain, ok)
        log_gain = np.clip(log_gain, -2.5, 2.5)
        gain = cv2.resize(np.exp(log_gain), (W, H), interpolation=cv2.INTER_LINEAR)
        if gain.ndim == 2:
            gain = gain[..., None]
        base = warped.astype(np.float32)
        if base.ndim == 2:
            base = base[..., None]
        out = np.clip(base * gain + 0.5, 0, 255).astype(np.uint8)
        return out[..., 0] if warped.ndim == 2 else out


def reference_fill(
    query: np.ndarray,
    hole: np.ndarray,
    reference: np.ndarray,
    reference_mask: np.ndarray | None = None,
    **overrides: Any,
) -> np.ndarray:
    """One call: the completed ``query`` (see :class:`ReferenceFill`; ``overrides`` are fields
    of :class:`ReferenceFillConfig`)."""
    return ReferenceFill(ReferenceFillConfig(**overrides))(
        query, hole, reference, reference_mask
    ).image
