"""Scene cleaning in the loop: localize, mask, fill — frame by frame, streaming.

* :class:`SceneCleaner` cleans a query traversal against a route map: each frame is localized
  by a matcher (or given its reference), the matched reference frame is fetched from the map
  (:class:`~tubeloc.clean.frames.ReferenceFrames`), a map-difference mask is made
  (:class:`~tubeloc.clean.mapdiff.MapDiffMasker`, or the caller's mask is used) and the hole is
  filled from the reference (:class:`~tubeloc.clean.fill.ReferenceFill`) or by an inpainting
  model.
* :func:`localize_cleaned` is localization with cleaning before it (``tubeloc localize
  --clean mapdiff``): per frame, *match* (a first matcher on the raw frame), *mask* (map
  difference against the matched reference), *fill*, *re-describe and re-match* (a second
  matcher, with its own journey state, on the cleaned frame). Two passes of matching per frame;
  the cost of each step is returned with every result.
* :func:`clean_descriptor_sets` / :func:`use_clean_descriptors` — the cleaned reference
  descriptors that ``tubeloc map build --clean`` stores beside the raw ones (arrays
  ``clean/<descriptor key>`` and ``clean/<key>/frame_index``), and a map that matches against
  them.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tubeloc.clean.fill import ReferenceFill, ReferenceFillConfig
from tubeloc.clean.frames import ReferenceFrames
from tubeloc.clean.mapdiff import MapDiffConfig, MapDiffMasker
from tubeloc.errors import ConfigError

__all__ = [
    "CleanLocalizer",
    "CleanedFrame",
    "CleanedMatch",
    "SceneCleaner",
    "clean_descriptor_sets",
    "localize_cleaned",
    "neighbour_views",
    "use_clean_descriptors",
]

log = logging.getLogger(__name__)


@dataclass
class CleanedFrame:
    """One cleaned frame.

    Attributes:
        image: the cleaned frame (same shape and dtype as the input).
        mask: ``bool (H, W)`` the hole that was filled (all False: nothing removed).
        reference: the reference frame index used (-1: none; the frame is returned as it is).
        covered: share of the hole filled from the reference (0 for a model fill).
        ms: time per step in milliseconds (``match``, ``mask``, ``fill``).
    """

    image: np.ndarray
    mask: np.ndarray
    reference: int
    covered: float = 0.0
    ms: dict[str, float] = field(default_factory=dict)


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    return image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))


class SceneCleaner:
    """Streaming scene cleaning of one journey against a route map.

    Args:
        frames: the map's reference frames.
        matcher: a streaming matcher already ``reset`` to the map (causal: ``lookahead == 0``),
            or ``None`` when every :meth:`step` is given its reference.
        mapdiff: map-difference mask settings; ``None`` = masks are given to :meth:`step`.
        model: ``"reference"`` (reference-guided completion) or an inpainting model name.
        fill: settings of the reference-guided completion.
        min_score: a match below this score is not trusted (the frame is left as it is).

    Frames are ``(H, W, 3) uint8`` in the channel order of the map's frames (BGR, OpenCV's) or
    ``(H, W) uint8`` luma.
    """

    def __init__(
        self,
        frames: ReferenceFrames,
        matcher: Any = None,
        *,
        mapdiff: MapDiffConfig | None = None,
        model: str = "reference",
        fill: ReferenceFillConfig | None = None,
        min_score: float = -np.inf,
    ) -> None:
        from tubeloc.inpaint.api import check_model

        if matcher is not None and int(getattr(matcher, "lookahead", 0)):
            raise ConfigError(
                f"scene cleaning needs a causal matcher; {getattr(matcher, 'name', matcher)} "
                f"answers {matcher.lookahead} frames late"
            )
        if model != "reference":
            check_model(model)
        self.frames = frames
        self.matcher = matcher
        self.masker = MapDiffMasker(mapdiff) if mapdiff is not None else None
        self.model = model
        self.filler = ReferenceFill(fill) if model == "reference" else None
        self.min_score = min_score

    def reset(self) -> None:
        if self.masker is not None:
            self.masker.reset()

    def step(
        self, image: np.ndarray, *, mask: np.ndarray | None = None, reference: int | None = None
    ) -> CleanedFrame:
        """Clean one frame.

        Args:
            image: the query frame.
            mask: its hole (``bool (H, W)``); required without ``mapdiff``.
            reference: its reference frame index; without it the matcher localizes the frame.
        """
        ms: dict[str, float] = {}
        t0 = time.perf_counter()
        if reference is None:
            if self.matcher is None:
                raise ConfigError("SceneCleaner.step needs a reference index or a matcher")
            m = self.matcher.step(_gray(image))
            reference = int(m.ref_index) if m.ref_index >= 0 and m.score >= self.min_score else -1
            ms["match"] = (time.perf_counter() - t0) * 1e3
        ref_image = ref_mask = None
        if reference >= 0 and reference in self.frames:
            ref_image = self.frames[reference]
            ref_mask = self.frames.mask(reference, ref_image.shape[:2])
            if image.ndim == 2:
                ref_image = _gray(ref_image)
        t1 = time.perf_counter()
        hole = np.zeros(image.shape[:2], bool)
        if mask is not None:
            hole = np.asarray(mask, bool)
            if hole.shape != image.shape[:2]:
                raise ValueError(f"mask is {hole.shape}, the frame is {image.shape[:2]}")
        elif self.masker is not None:
            result = self.masker(image, ref_image, ref_mask)
            if result is not None:
                hole = result.mask
        else:
            raise ConfigError("SceneCleaner.step needs a mask (no map-difference masks set)")
        t2 = time.perf_counter()
        ms["mask"] = (t2 - t1) * 1e3
        covered = 0.0
        if not hole.any():
            out = image.copy()
        elif self.filler is not None:
            if ref_image is None:
                out = _model_fill(image, hole, self.filler.config.fallback)
            else:
                views, view_masks = self._views(reference, ref_image, ref_mask, image.ndim)
                res = self.filler(image, hole, views, view_masks)
                out, covered = res.image, res.covered
        else:
            out = _model_fill(image, hole, self.model)
        ms["fill"] = (time.perf_counter() - t2) * 1e3
        return CleanedFrame(out, hole, reference if ref_image is not None else -1, covered, ms)

    def _views(
        self, reference: int, ref_image: np.ndarray, ref_mask: np.ndarray | None, ndim: int
    ) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
        assert self.filler is not None
        cfg = self.filler.config
        views, masks = neighbour_views(self.frames, reference, cfg.views, cfg.view_step)
        views[0], masks[0] = ref_image, ref_mask
        return [_gray(v) if ndim == 2 else v for v in views], masks


def neighbour_views(
    frames: ReferenceFrames, reference: int, views: int, step: int = 1
) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """Frame ``reference`` of the map and its neighbours ``reference + step, reference − step,
    reference + 2 step, …`` that the map holds, ``views`` in all at most, with their stored
    object masks (``None`` where the map stores none): the views of
    :class:`~tubeloc.clean.fill.ReferenceFill`."""
    first = frames[reference]
    images, masks = [first], [frames.mask(reference, first.shape[:2])]
    k = 1
    while len(images) < views and k <= views:
        for index in (reference + k * step, reference - k * step):
            if len(images) < views and index in frames:
                frame = frames[index]
                images.append(frame)
                masks.append(frames.mask(index, frame.shape[:2]))
        k += 1
    return images, masks


def _model_fill(image: np.ndarray, hole: np.ndarray, model: str) -> np.ndarray:
    from tubeloc.inpaint.api import inpaint

    if image.ndim == 3:  # the models take RGB; the frames are BGR
        return np.ascontiguousarray(inpaint(image[:, :, ::-1], hole, model=model)[:, :, ::-1])
    return np.asarray(inpaint(image, hole, model=model))


# ---- localization with cleaning before it ---------------------------------------------------


def clean_descriptor_sets(route: Any) -> list[str]:
    """Keys of the descriptor sets of ``route`` that have cleaned twins (``map build --clean``)."""
    return [k for k in route.descriptor_sets if f"clean/{k}" in route.arrays]


def use_clean_descriptors(route: Any) -> Any:
    """A shallow copy of ``route`` whose descriptor sets are the cleaned ones where the map
    stores them (raw elsewhere); the original map is not changed."""
    from tubeloc.route.routemap import DescriptorSet

    out = copy.copy(route)
    out.descriptor_sets = dict(route.descriptor_sets)
    for key in clean_descriptor_sets(route):
        raw = route.descriptor_sets[key]
        out.descriptor_sets[key] = DescriptorSet(
            raw.key,
            raw.name,
            raw.config,
            raw.metric,
            np.asarray(route.arrays[f"clean/{key}"]),
            np.asarray(route.arrays[f"clean/{key}/frame_index"]),
        )
    return out


@dataclass
class CleanedMatch:
    """A result of :class:`CleanLocalizer`: the second matcher's match on the cleaned frame,
    the first matcher's answer on the raw frame, the hole share and the cost split (ms)."""

    match: Any
    first: Any
    hole: float
    ms: dict[str, float]


class CleanLocalizer:
    """Localization with map-difference cleaning before the final match (``tubeloc localize
    --clean mapdiff``): per frame, *match* (a first matcher on the raw frame), *mask* (map
    difference against the matched reference), *fill*, *re-describe and re-match* (a second
    matcher, with its own journey state, on the cleaned frame).

    Args:
        route: the route map.
        make_matcher: builds one matcher (called twice: the raw pass and the cleaned pass);
            it must be causal (no lookahead).
        reference_frames: the map's frames (:class:`ReferenceFrames`).
        mapdiff: mask settings.
        model: fill of the hole: an inpainting model (default Telea: a fill from the matched
            reference would pull the second match towards the first one), or ``"reference"``.
        fill: reference-completion settings (``model="reference"``).
        clean_reference: the second matcher matches against the map's cleaned descriptors where
            it stores them (``map build --clean``).
    """

    def __init__(
        self,
        route: Any,
        make_matcher: Callable[[], Any],
        *,
        reference_frames: ReferenceFrames,
        mapdiff: MapDiffConfig | None = None,
        model: str = "telea",
        fill: ReferenceFillConfig | None = None,
        clean_reference: bool = True,
    ) -> None:
        self.route = route
        self.first, self.second = make_matcher(), make_matcher()
        if getattr(self.first, "lookahead", 0):
            raise ConfigError("--clean mapdiff needs a causal matcher (one without lookahead)")
        self.clean_route = use_clean_descriptors(route) if clean_reference else route
        self.cleaner = SceneCleaner(
            reference_frames, None, mapdiff=mapdiff or MapDiffConfig(), model=model, fill=fill
        )
        self.costs: list[dict[str, float]] = []
        self.last: CleanedMatch | None = None

    def reset(self) -> None:
        self.first.reset(self.route)
        self.second.reset(self.clean_route)
        self.cleaner.reset()
        self.costs = []

    def step(self, image: np.ndarray) -> Any:
        """The second matcher's :class:`~tubeloc.match.base.Match` for one luma frame."""
        t0 = time.perf_counter()
        m1 = self.first.step(image)
        t1 = time.perf_counter()
        cleaned = self.cleaner.step(image, reference=int(m1.ref_index))
        t2 = time.perf_counter()
        m2 = self.second.step(cleaned.image)
        t3 = time.perf_counter()
        ms = {
            "match_raw": (t1 - t0) * 1e3,
            "mask": cleaned.ms.get("mask", 0.0),
            "fill": cleaned.ms.get("fill", 0.0),
            "match_clean": (t3 - t2) * 1e3,
            "total": (t3 - t0) * 1e3,
        }
        self.costs.append(ms)
        self.last = CleanedMatch(m2, m1, float(cleaned.mask.mean()), ms)
        return m2

    def cost_summary(self) -> dict[str, float]:
        """Median ms per step over the journey so far."""
        if not self.costs:
            return {}
        return {k: round(float(np.median([c[k] for c in self.costs])), 3) for k in self.costs[0]}


def localize_cleaned(
    route: Any,
    frames: Iterable[Any],
    make_matcher: Callable[[], Any],
    **options: Any,
) -> Iterator[CleanedMatch]:
    """Localize a journey with cleaning before the final match (:class:`CleanLocalizer`;
    ``options`` are its keyword arguments). Yields one :class:`CleanedMatch` per frame."""
    localizer = CleanLocalizer(route, make_matcher, **options)
    localizer.reset()
    for frame in frames:
        localizer.step(frame.image)
        assert localizer.last is not None
        yield localizer.last
