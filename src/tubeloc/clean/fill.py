"""Reference-guided completion: fill a hole with what the matched reference frame saw there.

The background behind a parked car or a pedestrian has usually been *seen* — in the reference
traversal, at the place the localizer just matched. :class:`ReferenceFill` completes a query
frame's hole in four steps:

1. **align** the reference to the query (:func:`tubeloc.clean.align.align`) leaving the hole
   (and the reference's own known objects) out, so the flow inside the hole is the flow of the
   background around it — by default (:func:`fill_alignment`) with an ECC-refined homography
   and the hole's flow interpolated along the reference's own edges (viewpoint-aware warping);
2. **harmonize** colour and illumination with a per-channel log-gain field
   ``log(query + 2) − log(reference + 2)`` measured on the valid pixels and carried into the
   hole, in one of two ways:

   * *smooth*: the gain of Gaussian-weighted means in a ring around the hole, carried in by
     normalized convolution (:func:`~tubeloc.clean.align.fill_field`) — right where the light
     changes slowly (a day reference for an overcast query);
   * *colour*: guided by the reference's own colours — the valid pixels are split into
     ``colour_clusters`` clusters of reference colour, each cluster's gain is carried into the
     hole on its own, and a hole pixel takes the clusters' gains weighted by how close its
     reference colour is to each (a joint-bilateral interpolation; Petschnigg et al. 2004,
     Kopf et al. 2007) — right where surfaces change light differently (a lit shop window and
     the dark wall beside it at dusk, a facade that turned from shade to sun);

   ``select`` (the default) chooses per hole (connected component): both fields are estimated
   once more without a band of ``validate_px`` around the holes, and each hole takes the one
   that predicts the query's own pixels in its band better;
3. **paste** the aligned, harmonized reference into the hole where it covers it (inside the
   reference image and not on one of its own objects). With several *views* of the place —
   the matched frame and its neighbours in the map (``views``; :class:`~tubeloc.clean.stream.
   SceneCleaner` passes them) — each view is aligned and harmonized on its own, the views are
   ranked per hole by their mean absolute difference to the query in a band of ``choose_px``
   around it, and each hole pixel is taken from the best-ranked view that covers it: a
   neighbour fills what the matched frame's own parked car hides, and the view that lines up
   best fills the rest;
4. **fall back and refine**: what the reference does not cover is completed by the inpainting
   model ``fallback`` (Telea by default; any model of :func:`tubeloc.inpaint.api.inpaint`),
   and a thin band along the seam (``seam_px``) is re-filled by the model ``refine`` from both
   sides, which hides the last misalignment at the hole's edge.

Valid pixels (outside the hole) are returned bit-identical, as for every tubeloc inpainter.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from tubeloc.clean.align import AlignConfig, align, fill_field

__all__ = ["ReferenceFill", "ReferenceFillConfig", "ReferenceFillResult", "fill_alignment"]

log = logging.getLogger(__name__)


def fill_alignment() -> AlignConfig:
    """The reference fill's alignment: :class:`AlignConfig` with ECC refinement, the hole's flow
    from edge-aware interpolation on the reference and a 6 px hole margin. Chosen on the
    ``occluded`` preset's tuning half (10 frames: +0.22 dB hole PSNR, +0.008 hole SSIM over
    the plain alignment, the best of 10 alignment variants) and checked on the other half
    (10 other frames: +1.09 dB, +0.017), ``benchmarks/clean_quality.py --fill-part
    even|odd``, docs/results.md §16.5. The map-difference masks keep the plain alignment."""
    return AlignConfig(ecc=True, hole_flow="edge", hole_margin_px=6)


@dataclass(frozen=True)
class ReferenceFillConfig:
    """Reference-guided completion settings (module docstring; chosen on the ``occluded``
    synthetic preset, ``benchmarks/clean_quality.py``). ``views > 1`` (the matched frame and
    its map neighbours ``view_step`` apart) is an option: on that preset it was within
    −0.2 … +0.02 dB of one view at 3–5 × the cost (docs/results.md §16), so ``views = 1``.
    ``harmonize = "select"`` gained +0.5 dB over ``"smooth"`` there. The alignment:
    :func:`fill_alignment` (viewpoint-aware warping, docs/results.md §16.5).
    """

    align: AlignConfig = field(default_factory=fill_alignment)  # see fill_alignment()
    harmonize: Literal["smooth", "colour", "select"] = "select"  # gain field (module docstring)
    harmonize_width: int = 320  # working width of the gain fields (px; was align.width)
    gain_sigma: float = 6.0  # px at working width: scale of the smooth gain field
    ring_px: int = 12  # px around the hole (working width) where the smooth gain is measured
    colour_clusters: int = 8  # clusters of reference colour for the colour-guided gain
    colour_sigma: float = 8.0  # grey levels: how sharply a pixel belongs to its colour cluster
    validate_px: int = 6  # px (working width): band around each hole that selects its gain field
    views: int = 1  # map frames offered as views: the matched one and its neighbours
    choose_px: int = 8  # px (full resolution): band around each hole that ranks the views
    primary_first: bool = True  # the matched view first wherever it covers (others: by band)
    view_step: int = 1  # map frames between two views offered by SceneCleaner
    fallback: str = "telea"  # model for what the reference does not cover
    refine: str = "telea"  # model re-filling the seam band ("none" = no refinement)
    seam_px: int = 2  # seam band width inside the hole edge (full resolution)
    grow_px: int = 2  # the hole is grown by this before aligning (object fringes)

    def __post_init__(self) -> None:
        if self.harmonize_width < 32:
            raise ValueError(f"harmonize_width must be >= 32, got {self.harmonize_width}")
        if self.gain_sigma <= 0 or self.ring_px < 1:
            raise ValueError("gain_sigma must be > 0 and ring_px >= 1")
        if self.seam_px < 0 or self.grow_px < 0:
            raise ValueError("seam_px and grow_px must be >= 0")
        if self.harmonize not in ("smooth", "colour", "select"):
            raise ValueError(f"harmonize must be smooth, colour or select, got {self.harmonize!r}")
        if self.views < 1 or self.choose_px < 1:
            raise ValueError("views and choose_px must be >= 1")
        if self.colour_clusters < 1 or self.colour_sigma <= 0 or self.validate_px < 1:
            raise ValueError("colour_clusters and validate_px must be >= 1, colour_sigma > 0")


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
        reference: np.ndarray | Sequence[np.ndarray],
        reference_mask: np.ndarray | Sequence[np.ndarray | None] | None = None,
    ) -> ReferenceFillResult:
        """Complete ``query`` inside ``hole``.

        ``reference`` is one frame or several views of the place (the matched frame first, then
        its neighbours: :attr:`ReferenceFillConfig.views`); ``reference_mask`` one mask per view
        (or ``None``). Several views: each is aligned and harmonized on its own, and each hole
        pixel is taken from the view that agrees best with the query in a band around its hole
        among those that cover it (module docstring, step 3).
        """
        cfg = self.config
        query = np.asarray(query)
        hole = np.asarray(hole, bool)
        refs = [reference] if isinstance(reference, np.ndarray) else list(reference)
        if not refs:
            raise ValueError("need at least one reference view")
        if reference_mask is None or isinstance(reference_mask, np.ndarray):
            masks: list[np.ndarray | None] = [reference_mask] + [None] * (len(refs) - 1)
        else:
            masks = list(reference_mask)
        if len(masks) != len(refs):
            raise ValueError(f"{len(refs)} reference views but {len(masks)} masks")
        if query.dtype != np.uint8 or any(r.dtype != np.uint8 for r in refs):
            raise ValueError(f"expected uint8 frames, got {query.dtype} and {refs[0].dtype}")
        if hole.shape != query.shape[:2]:
            raise ValueError(f"hole is {hole.shape}, the query is {query.shape[:2]}")
        for i, r in enumerate(refs):
            if (query.ndim == 3) != (r.ndim == 3):
                code = cv2.COLOR_BGR2GRAY if query.ndim == 2 else cv2.COLOR_GRAY2BGR
                refs[i] = np.asarray(cv2.cvtColor(r, code))
        if not hole.any():
            return ReferenceFillResult(query.copy(), 0.0, 0, {})
        grown = cv2.dilate(hole.astype(np.uint8), _disk(cfg.grow_px)) > 0 if cfg.grow_px else hole
        ms = {"align": 0.0, "harmonize": 0.0}
        candidates: list[tuple[np.ndarray, np.ndarray]] = []
        inliers = 0
        for ref, rmask in zip(refs, masks, strict=True):
            t_a = time.perf_counter()
            alignment = align(query, ref, cfg.align, query_mask=grown, reference_mask=rmask)
            valid = None if rmask is None else ~np.asarray(rmask, bool)
            warped, covered = alignment.warp(ref, valid)
            t_b = time.perf_counter()
            candidates.append((self._harmonize(query, warped, hole, covered), covered))
            inliers = inliers or alignment.inliers
            ms["align"] += (t_b - t_a) * 1e3
            ms["harmonize"] += (time.perf_counter() - t_b) * 1e3
        t1 = time.perf_counter()
        out = query.copy()
        if len(candidates) == 1:
            filled, covered = candidates[0]
            paste = hole & covered
            out[paste] = filled[paste]
        else:
            paste = self._choose(query, hole, candidates, out)
        t2 = time.perf_counter()
        rest = hole & ~paste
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
        ms |= {"choose": (t2 - t1) * 1e3, "fallback": (t3 - t2) * 1e3, "refine": (t4 - t3) * 1e3}
        share = float(paste.sum() / max(hole.sum(), 1))
        return ReferenceFillResult(out.astype(np.uint8), share, inliers, ms)

    def _choose(
        self,
        query: np.ndarray,
        hole: np.ndarray,
        candidates: list[tuple[np.ndarray, np.ndarray]],
        out: np.ndarray,
    ) -> np.ndarray:
        """Paste into ``out``, per hole (connected component), the views ranked by their mean
        absolute difference to the query in a band of ``choose_px`` around the hole (a view
        that does not cover the band ranks last); each pixel from the best view covering it.
        Returns where something was pasted."""
        band_px = self.config.choose_px
        n, found = cv2.connectedComponents(
            (cv2.dilate(hole.astype(np.uint8), _disk(band_px)) > 0).astype(np.uint8),
            connectivity=8,
        )
        labels = np.asarray(found, np.int32)
        band = (labels > 0) & ~hole
        q = _channels(query)
        errors = np.full((len(candidates), n), np.inf)
        half_band = 0.5 * np.maximum(np.bincount(labels[band], minlength=n), 1)
        for v, (filled, covered) in enumerate(candidates):
            use = band & covered
            err = np.abs(_channels(filled) - q).mean(axis=2)
            total = np.bincount(labels[use], err[use], minlength=n)
            count = np.bincount(labels[use], minlength=n)
            ok = count >= half_band
            errors[v, ok] = total[ok] / count[ok]
            errors[v, ~ok] = 1e6 + v  # too little of its band visible: after those that see it
        if self.config.primary_first:
            errors[0] = -1.0  # the matched view wherever it covers; the others by their band
        rank = np.argsort(errors, axis=0, kind="stable")  # (views, components)
        done = np.zeros(hole.shape, bool)
        for place in range(len(candidates)):
            view = rank[place][labels]  # the view in this place, per pixel
            for v, (filled, covered) in enumerate(candidates):
                take = hole & ~done & covered & (view == v)
                out[take] = filled[take]
                done |= take
        return done

    def _harmonize(
        self, query: np.ndarray, warped: np.ndarray, hole: np.ndarray, covered: np.ndarray
    ) -> np.ndarray:
        """The warped reference with the query's light (module docstring, step 2)."""
        cfg = self.config
        H, W = query.shape[:2]
        width = min(cfg.harmonize_width, W)
        size = (width, max(8, round(H * width / W)))
        q = _channels(cv2.resize(query, size, interpolation=cv2.INTER_AREA))
        r = _channels(cv2.resize(warped, size, interpolation=cv2.INTER_AREA))
        small_hole = cv2.resize(hole.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        small_cov = cv2.resize(covered.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        small_hole = cv2.dilate(small_hole.astype(np.uint8), _disk(1)) > 0
        known = ~small_hole & small_cov
        if known.sum() < 10:
            return warped
        methods = ("smooth", "colour") if cfg.harmonize == "select" else (cfg.harmonize,)
        fields = [self._gain_field(m, q, r, small_hole, known) for m in methods]
        log_gain = fields[0]
        if len(methods) > 1:
            log_gain = self._select(methods, fields, q, r, small_hole, known)
        log_gain = np.clip(log_gain, -2.5, 2.5)
        gain = cv2.resize(np.exp(log_gain), (W, H), interpolation=cv2.INTER_LINEAR)
        if gain.ndim == 2:
            gain = gain[..., None]
        base = _channels(warped)
        out = np.clip((base + _EPS) * gain - _EPS + 0.5, 0, 255).astype(np.uint8)
        return out[..., 0] if warped.ndim == 2 else out

    def _gain_field(
        self, method: str, q: np.ndarray, r: np.ndarray, hole: np.ndarray, known: np.ndarray
    ) -> np.ndarray:
        """``(h, w, c) float32`` log-gain field at working resolution, measured on ``known``."""
        cfg = self.config
        if method == "smooth":
            ring = cv2.dilate(hole.astype(np.uint8), _disk(cfg.ring_px)) > 0
            return _smooth_gain(q, r, ring & known, cfg.gain_sigma)
        return _colour_gain(q, r, known, cfg.colour_clusters, cfg.colour_sigma)

    def _select(
        self,
        methods: tuple[str, ...],
        fields: list[np.ndarray],
        q: np.ndarray,
        r: np.ndarray,
        hole: np.ndarray,
        known: np.ndarray,
    ) -> np.ndarray:
        """Per hole, the field whose estimate without a band around the hole predicts the
        query's pixels in that band best."""
        grown = cv2.dilate(hole.astype(np.uint8), _disk(self.config.validate_px))
        n, found = cv2.connectedComponents(grown, connectivity=8)
        labels = np.asarray(found, np.int32)
        band = (grown > 0) & ~hole & known
        held = known & ~(grown > 0)
        if band.sum() < 10 or held.sum() < 10:
            return fields[0]
        errors = np.zeros((len(methods), n))
        lab = labels[band]
        for k, m in enumerate(methods):
            test = self._gain_field(m, q, r, grown > 0, held)
            pred = (r[band] + _EPS) * np.exp(np.clip(test[band], -2.5, 2.5)) - _EPS
            err = ((pred - q[band]) ** 2).sum(axis=1)
            errors[k] = np.bincount(lab, err, minlength=n)
        choice = errors.argmin(axis=0)  # per component; components without a band: method 0
        pick = choice[labels]
        out = fields[0].copy()
        for k in range(1, len(methods)):
            out[pick == k] = fields[k][pick == k]
        return out


_EPS = 2.0  # grey levels added before a ratio (dark pixels: no infinite gains from noise)


def _channels(image: np.ndarray) -> np.ndarray:
    x = np.asarray(image, np.float32)
    return x[..., None] if x.ndim == 2 else x


def _smooth_gain(q: np.ndarray, r: np.ndarray, known: np.ndarray, sigma: float) -> np.ndarray:
    """Log-gain of Gaussian-weighted means over ``known``, carried everywhere else."""
    weight = known.astype(np.float32)
    wq = _channels(cv2.GaussianBlur(q * weight[..., None], (0, 0), sigma))
    wr = _channels(cv2.GaussianBlur(r * weight[..., None], (0, 0), sigma))
    wsum = cv2.GaussianBlur(weight, (0, 0), sigma)
    ok = wsum > 0.05
    log_gain = np.zeros(q.shape, np.float32)
    log_gain[ok] = np.log((wq[ok] + _EPS * wsum[ok, None]) / (wr[ok] + _EPS * wsum[ok, None]))
    return fill_field(log_gain, ok)


def _kmeans(samples: np.ndarray, k: int, iterations: int = 8) -> np.ndarray:
    """``(k', c)`` cluster centres of ``samples`` ``(n, c)`` (deterministic: started at
    luma quantiles; empty clusters dropped)."""
    order = np.argsort(samples.sum(axis=1), kind="stable")
    centres = samples[order[np.linspace(0, len(order) - 1, k).round().astype(int)]].copy()
    for _ in range(iterations):
        d = ((samples[:, None, :] - centres[None]) ** 2).sum(-1)
        label = d.argmin(axis=1)
        counts = np.bincount(label, minlength=len(centres))
        keep = counts > 0
        sums = np.stack(
            [
                np.bincount(label, samples[:, c], minlength=len(centres))
                for c in range(samples.shape[1])
            ],
            axis=1,
        )
        centres = (sums[keep] / counts[keep, None]).astype(np.float32)
    return centres


def _colour_gain(
    q: np.ndarray, r: np.ndarray, known: np.ndarray, clusters: int, sigma: float
) -> np.ndarray:
    """Colour-guided log-gain: each cluster of reference colour carries its own gain, a pixel
    mixes the clusters by the closeness of its reference colour (module docstring)."""
    pixel_gain = np.log((q + _EPS) / (r + _EPS))
    samples = r[known]
    step = max(1, len(samples) // 4000)  # every step-th valid pixel: enough for the centres
    centres = _kmeans(samples[::step], clusters)
    distance = ((r[:, :, None, :] - centres[None, None]) ** 2).sum(-1)  # (h, w, k)
    nearest = distance.argmin(axis=-1)
    weights = np.exp(-(distance - distance.min(axis=-1, keepdims=True)) / (2 * sigma * sigma))
    total = np.zeros(q.shape, np.float32)
    norm = np.zeros(q.shape[:2], np.float32)
    for k in range(len(centres)):
        members = known & (nearest == k)
        if members.sum() < 5:
            continue
        total += fill_field(pixel_gain, members) * weights[..., k, None]
        norm += weights[..., k]
    out = fill_field(pixel_gain, known)
    ok = norm > 1e-6
    out[ok] = total[ok] / norm[ok, None]
    return out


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
