"""Map-difference masks: what a query frame shows that its matched reference frame does not.

Once a query frame is localized, the matched reference frame shows the same place from nearly
the same pose. After aligning the two (:mod:`tubeloc.clean.align`), the pixels that still differ
are the objects present in one traversal and not in the other — parked and moving vehicles,
pedestrians — plus noise from appearance change and misalignment. The mask is made in five
steps, all at the alignment's working resolution:

1. **structure difference**: ``|n(q) − n(r)|`` of the locally contrast-normalized lumas (see
   :func:`~tubeloc.clean.align.local_normalize`): insensitive to a smooth change of light;
2. **intensity difference** after *illumination harmonization*: per channel, the reference is
   multiplied by the ratio of the two images' local means (a smooth gain field, estimated
   twice, the second time without the pixels the first pass flagged), so dusk against a day map
   leaves no difference where the content agrees; a uniform car body on a uniform road, which
   the structure term misses, shows here;
3. a pixel is a candidate where either term exceeds its threshold (``score > 1``);
4. **morphology**: an opening removes thin misalignment edges, a closing joins the parts of an
   object, holes inside a blob are filled, and blobs under ``min_area`` are dropped;
5. **temporal consistency** (:class:`MapDiffMasker`, streaming): a blob is kept only when it
   overlaps the previous frame's candidates (grown by ``track_px``) or is strong on its own
   (mean score above ``strong``), so one-frame flicker from a bad alignment disappears.

A map-difference mask flags objects of *both* frames: a car the reference had and the query has
not is a difference too. Where the map knows the reference's own objects (``reference_mask``),
those pixels are removed from the query's mask.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from tubeloc.clean.align import AlignConfig, Alignment, align, local_normalize, to_gray

__all__ = ["MASKERS", "MapDiffConfig", "MapDiffMasker", "MapDiffResult", "map_difference"]

MASKERS = ("threshold", "learned")  # how the differences become a mask (MapDiffConfig.masker)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapDiffConfig:
    """Map-difference mask settings (module docstring; thresholds chosen on the ``occluded``
    synthetic preset's day query, checked on its dusk query, ``benchmarks/clean_quality.py``;
    ``min_area`` by ``benchmarks/mapdiff_grid.py`` on the first halves of both queries, checked
    on the second halves: IoU +0.011 / +0.017 there, docs/results.md §16).

    ``masker``: ``"threshold"`` = steps 3-5 of the module docstring; ``"learned"`` = a tiny
    U-Net over the two images and the two differences (:mod:`tubeloc.clean.learned`, trained
    on synthetic worlds that are not the benchmark's; needs torch; docs/results.md §16.6).
    How the default was chosen: it could become ``"learned"`` only if the learned masks
    measured better on both the day and the dusk *check* halves of
    ``benchmarks/clean_quality.py`` (the network's step and threshold were chosen on its own
    validation world). They did (IoU 0.846 / 0.732 against 0.454 / 0.496), but on real
    GardensPoint frames the network misses the walking people that the thresholds find (a
    synthetic-only training set): the default stays ``"threshold"`` until the learned masker
    is measured on real labels."""

    align: AlignConfig = field(default_factory=AlignConfig)  # the alignment (working width)
    structure_threshold: float = 0.7  # |Δ normalized luma| that counts as different
    intensity_threshold: float = 0.12  # relative |Δ| per channel after harmonization
    gain_sigma: float = 12.0  # px at working width: scale of the illumination gain field
    smooth_sigma: float = 1.5  # px: both differences are smoothed before thresholding
    grow_threshold: float = 1.0  # hysteresis: score > this joins a blob seeded by score > 1
    refine: int = 0  # re-alignments without the candidates (0 = one pass)
    tolerance_px: int = 1  # residual misalignment tolerated (min over shifts / min-max filter)
    open_px: int = 2  # opening radius (removes thin misalignment edges)
    close_px: int = 4  # closing radius (joins the parts of one object)
    min_area: float = 0.006  # blobs smaller than this share of the frame are dropped
    max_area: float = 0.6  # a mask larger than this share means a failed alignment: empty
    strong: float = 2.0  # a blob whose mean score exceeds this needs no temporal support
    track_px: int = 6  # growth of the previous frame's candidates for the temporal test
    dilate_px: int = 3  # final growth at full resolution (object fringes)
    masker: Literal["threshold", "learned"] = "threshold"  # steps 3-5 or the U-Net (docstring)
    mask_weights: str = ""  # learned masker's weights file ("" = the shipped mapdiff_mask.pt)

    def __post_init__(self) -> None:
        if self.masker not in MASKERS:
            raise ValueError(f"masker must be one of {MASKERS}, got {self.masker!r}")
        for name in ("structure_threshold", "intensity_threshold", "gain_sigma", "strong"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("open_px", "close_px", "track_px", "dilate_px", "tolerance_px", "refine"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.min_area < self.max_area <= 1.0:
            raise ValueError(
                f"need 0 <= min_area < max_area <= 1, got {self.min_area}, {self.max_area}"
            )
        if not 0.0 < self.grow_threshold <= 1.0:
            raise ValueError(f"grow_threshold must be in (0, 1], got {self.grow_threshold}")
        if self.smooth_sigma < 0:
            raise ValueError(f"smooth_sigma must be >= 0, got {self.smooth_sigma}")


@dataclass
class MapDiffResult:
    """One frame's map-difference mask.

    Attributes:
        mask: ``bool (H, W)`` at the query's resolution, True = object to remove.
        score: ``float32 (h, w)`` candidate score at working resolution (> 1 = different).
        alignment: the alignment used (full query resolution).
        inliers: homography inliers (0 = the homography failed; flow only).
        failed: True when the mask was dropped as a failed alignment (``max_area``).
        ms: time per step (``align``, ``difference``, ``morphology``) in milliseconds.
    """

    mask: np.ndarray
    score: np.ndarray
    alignment: Alignment
    inliers: int
    failed: bool
    ms: dict[str, float]


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _float_channels(image: np.ndarray) -> np.ndarray:
    x = image.astype(np.float32)
    return x[..., None] if x.ndim == 2 else x[..., :3]


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur; large ones on a 4x smaller copy (same result to the eye, 10x faster)."""
    if sigma < 8.0 or min(image.shape[:2]) < 32:
        out = cv2.GaussianBlur(image, (0, 0), sigma)
    else:
        h, w = image.shape[:2]
        small = cv2.resize(image, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
        out = cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma / 4), (w, h))
    return out[..., None] if out.ndim == 2 and image.ndim == 3 else out


def _tolerant_abs(query: np.ndarray, reference: np.ndarray, radius: int) -> np.ndarray:
    """``min over |δ| <= radius of |query(p) − reference(p + δ)|`` (2-D float32): a difference
    that a residual misalignment of ``radius`` px does not turn into an edge."""
    if radius == 0:
        return np.abs(query - reference)
    pad = np.pad(reference, radius, mode="edge")
    h, w = query.shape
    best = np.full(query.shape, np.inf, np.float32)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            np.minimum(best, np.abs(query - pad[dy : dy + h, dx : dx + w]), out=best)
    return best


def _differences(
    query: np.ndarray, warped: np.ndarray, covered: np.ndarray, config: MapDiffConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed structure and intensity differences (steps 1 and 2), float32, before their
    thresholds."""
    sigma = config.align.normalize_sigma
    k = config.tolerance_px
    structure = _tolerant_abs(
        local_normalize(to_gray(query), sigma), local_normalize(to_gray(warped), sigma), k
    )
    q, r = _float_channels(query), _float_channels(warped)
    kernel = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
    weight = covered.astype(np.float32)
    local = _blur(q, config.gain_sigma)
    intensity = np.zeros(covered.shape, np.float32)
    for _ in range(2):  # second pass: the gain field without the first pass's differences
        wq = _blur(q * weight[..., None], config.gain_sigma)
        wr = _blur(r * weight[..., None], config.gain_sigma)
        lit = (wq + 1.0) / (wr + 1.0) * r
        high, low = cv2.dilate(lit, kernel), cv2.erode(lit, kernel)
        if high.ndim == 2:
            high, low = high[..., None], low[..., None]
        diff = np.maximum(np.maximum(q - high, low - q), 0.0) / (local + 12.0)
        intensity = diff.max(axis=2)
        weight = (covered & (intensity < config.intensity_threshold)).astype(np.float32)
    if config.smooth_sigma > 0:
        structure = cv2.GaussianBlur(structure, (0, 0), config.smooth_sigma)
        intensity = np.asarray(cv2.GaussianBlur(intensity, (0, 0), config.smooth_sigma))
    return structure.astype(np.float32), intensity.astype(np.float32)


def _combine(
    structure: np.ndarray, intensity: np.ndarray, covered: np.ndarray, config: MapDiffConfig
) -> np.ndarray:
    """Candidate score (> 1 = different): the larger of the two differences over its
    threshold; 0 where the reference does not cover."""
    score = np.maximum(
        structure / config.structure_threshold, intensity / config.intensity_threshold
    )
    score[~covered] = 0.0
    return score.astype(np.float32)


def _scores(
    query: np.ndarray, warped: np.ndarray, covered: np.ndarray, config: MapDiffConfig
) -> np.ndarray:
    """Candidate score (> 1 = different) of every working pixel; 0 where uncovered."""
    return _combine(*_differences(query, warped, covered, config), covered, config)


def _seeded(score: np.ndarray, config: MapDiffConfig) -> np.ndarray:
    """Hysteresis: the connected regions of ``score > grow_threshold`` that hold a pixel of
    ``score > 1`` (a uniform car body whose edges alone pass the threshold comes whole)."""
    strong = score > 1.0
    if config.grow_threshold >= 1.0 or not strong.any():
        return strong
    weak = (score > config.grow_threshold).astype(np.uint8)
    n, found = cv2.connectedComponents(weak, connectivity=8)
    labels = np.asarray(found, np.int32)
    seeded = np.bincount(labels[strong], minlength=n) > 0
    seeded[0] = False
    return np.asarray(seeded[labels])


def _blobs(candidates: np.ndarray, config: MapDiffConfig) -> np.ndarray:
    """Morphology: opening, closing, holes filled, small blobs dropped (``uint8`` 0/1)."""
    m: np.ndarray = candidates.astype(np.uint8)
    if config.open_px:
        m = np.asarray(cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(config.open_px)))
    if config.close_px:
        m = np.asarray(cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(config.close_px)))
    # fill holes: background not connected to the border
    h, w = m.shape
    flood = np.pad(1 - m, 1, constant_values=1)
    mask = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(flood, mask, (0, 0), 2)
    m = np.where(flood[1:-1, 1:-1] == 1, 1, m).astype(np.uint8)
    return m


def _keep(
    blobs: np.ndarray,
    score: np.ndarray,
    previous: np.ndarray | None,
    config: MapDiffConfig,
) -> np.ndarray:
    """Blobs large enough and (temporally supported or strong), as ``bool``."""
    n, found, stats, _ = cv2.connectedComponentsWithStats(blobs, connectivity=8)
    labels = np.asarray(found, np.int32)  # CV_32S already: no copy
    if n <= 1:
        return np.zeros(blobs.shape, bool)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = area >= config.min_area * blobs.size
    keep[0] = False
    flat = labels.ravel()
    mean_score = np.bincount(flat, score.ravel(), minlength=n) / np.maximum(area, 1)
    if previous is not None:
        support = cv2.dilate(previous.astype(np.uint8), _disk(config.track_px)) > 0
        overlap = np.bincount(flat, support.ravel(), minlength=n) > 0
        keep &= overlap | (mean_score > config.strong)
    return keep[labels]


def map_difference(
    query: np.ndarray,
    reference: np.ndarray,
    config: MapDiffConfig | None = None,
    *,
    reference_mask: np.ndarray | None = None,
    previous: np.ndarray | None = None,
) -> tuple[MapDiffResult, np.ndarray]:
    """The map-difference mask of one query frame against its matched reference frame.

    Args:
        query: ``(H, W)`` or ``(H, W, 3)`` uint8 query frame.
        reference: ``(h, w)`` or ``(h, w, 3)`` uint8 reference frame (same channel order as the
            query), any size.
        config: settings (:class:`MapDiffConfig`).
        reference_mask: ``bool (h, w)`` known objects of the reference: left out of the
            alignment and of the query's mask.
        previous: the previous frame's candidate blobs (working resolution), as returned second
            by this function; ``None`` = no temporal test.

    Returns:
        ``(result, candidates)``: the :class:`MapDiffResult` and this frame's candidate blobs
        (``uint8 (h, w)``) to pass as ``previous`` with the next frame.
    """
    config = config or MapDiffConfig()
    if query.dtype != np.uint8 or reference.dtype != np.uint8:
        raise ValueError(f"expected uint8 frames, got {query.dtype} and {reference.dtype}")
    if query.ndim not in (2, 3) or reference.ndim not in (2, 3):
        raise ValueError(f"expected images, got shapes {query.shape} and {reference.shape}")
    if (query.ndim == 3) != (reference.ndim == 3):
        query, reference = to_gray(query), to_gray(reference)
    H, W = query.shape[:2]
    width = min(config.align.width, W)
    small_size = (width, max(8, round(H * width / W)))
    small = cv2.resize(query, small_size, interpolation=cv2.INTER_AREA) if width < W else query
    t0 = time.perf_counter()
    valid = None if reference_mask is None else ~np.asarray(reference_mask, bool)
    alignment = align(small, reference, config.align, reference_mask=reference_mask)
    warped, covered = alignment.warp(reference, valid)
    t1 = time.perf_counter()
    structure, intensity = _differences(small, warped, covered, config)
    score = _combine(structure, intensity, covered, config)
    t2 = time.perf_counter()
    for _ in range(config.refine):
        # Align again without this pass's candidates: their flow comes from the background
        # around them, so the flow cannot explain an object away.
        first = _blobs(_seeded(score, config), config) > 0
        if not first.any() or first.mean() > config.max_area:
            break
        alignment = align(
            small, reference, config.align, query_mask=first, reference_mask=reference_mask
        )
        warped, covered = alignment.warp(reference, valid)
        structure, intensity = _differences(small, warped, covered, config)
        score = _combine(structure, intensity, covered, config)
    t1b = time.perf_counter()
    if config.masker == "learned":
        times = (t0, t1, t2, t1b)
        state = (warped, covered, structure, intensity, score)
        return _learned(small, reference, state, alignment, (H, W), reference_mask, config, times)
    candidates = _blobs(_seeded(score, config), config)
    kept = _keep(candidates, score, previous, config)
    failed = bool(kept.mean() > config.max_area)
    if failed:
        log.debug("map difference covers %.0f %% of the frame: alignment failed", 100 * kept.mean())
        kept[...] = False
    mask = kept
    if mask.shape != (H, W):
        up = cv2.resize(mask.astype(np.uint8) * 255, (W, H), interpolation=cv2.INTER_LINEAR)
        mask = up >= 128
    if config.dilate_px and mask.any():
        mask = cv2.dilate(mask.astype(np.uint8), _disk(config.dilate_px)) > 0
    t3 = time.perf_counter()
    ms = {
        "align": (t1 - t0) * 1e3,
        "difference": (t2 - t1) * 1e3,
        "refine": (t1b - t2) * 1e3,
        "morphology": (t3 - t1b) * 1e3,
    }
    result = MapDiffResult(mask, score, alignment, alignment.inliers, failed, ms)
    return result, candidates


def _learned(
    small: np.ndarray,
    reference: np.ndarray,
    state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    alignment: Alignment,
    full_shape: tuple[int, int],
    reference_mask: np.ndarray | None,
    config: MapDiffConfig,
    times: tuple[float, float, float, float],
) -> tuple[MapDiffResult, np.ndarray]:
    """Steps 3-5 replaced by the learned masker (:mod:`tubeloc.clean.learned`): the network's
    probability at its input size, bilinearly up to the query's size, over the threshold chosen
    on validation. No morphology, no temporal test (the candidates returned are the mask at
    working resolution). Reference objects the map knows (``reference_mask``) are left out of
    the mask afterwards; the network sees the whole reference, as in training."""
    from tubeloc.clean.learned import config_features, learned_mask, load_masker_net

    warped, covered, structure, intensity, score = state
    t0, t1, t2, t1b = times
    H, W = full_shape
    known = np.zeros(covered.shape, bool)
    if reference_mask is not None:
        warped, all_covered = alignment.warp(reference)
        known = all_covered & ~covered
        covered = all_covered
        structure, intensity = _differences(small, warped, covered, config)
    _, meta = load_masker_net(config.mask_weights)
    # the network's width as trained; the height by the frame's aspect (fully convolutional)
    width = int(meta.get("input_size", (160, 120))[0])
    size = (width, max(8, round(small.shape[0] * width / small.shape[1])))
    features = config_features(small, warped, covered, structure, intensity, size, config)
    t_features = time.perf_counter()
    prob, threshold = learned_mask(features, config.mask_weights)
    t_net = time.perf_counter()
    small_mask = cv2.resize(prob, small.shape[1::-1], interpolation=cv2.INTER_LINEAR) > threshold
    small_mask &= ~known
    full = cv2.resize(prob, (W, H), interpolation=cv2.INTER_LINEAR)
    mask = full > threshold
    if known.any():
        mask &= cv2.resize(known.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) == 0
    failed = bool(mask.mean() > config.max_area)
    if failed:
        mask[...] = False
    t3 = time.perf_counter()
    ms = {
        "align": (t1 - t0) * 1e3,
        "difference": (t2 - t1) * 1e3,
        "refine": (t1b - t2) * 1e3,
        "features": (t_features - t1b) * 1e3,
        "network": (t_net - t_features) * 1e3,
        "morphology": (t3 - t_net) * 1e3,
    }
    result = MapDiffResult(mask, score, alignment, alignment.inliers, failed, ms)
    return result, small_mask.astype(np.uint8)


class MapDiffMasker:
    """Streaming map-difference masks with temporal consistency over the journey.

    ``masker(query, reference, reference_mask=None) -> MapDiffResult``, one frame after the
    other; :meth:`reset` starts a new journey. No I/O.
    """

    def __init__(self, config: MapDiffConfig | None = None) -> None:
        self.config = config or MapDiffConfig()
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def __call__(
        self,
        query: np.ndarray,
        reference: np.ndarray | None,
        reference_mask: np.ndarray | None = None,
    ) -> MapDiffResult | None:
        """The mask of ``query``; ``None`` (and the temporal history cleared) without a
        reference (the frame was not localized)."""
        if reference is None:
            self._previous = None
            return None
        result, candidates = map_difference(
            query,
            reference,
            self.config,
            reference_mask=reference_mask,
            previous=self._previous,
        )
        self._previous = candidates
        return result
