"""Large-image strategies: run an inpainter trained at 256 (or 512) on images of any size.

Registry ``STRATEGIES``; each strategy is ``strategy(inpainter, image, mask) -> image`` with
``image float32 (H, W, 3)`` RGB [0, 1], ``mask bool (H, W)`` (``True`` = hole) and the valid pixels
of the result equal to the input exactly. ``inpainter`` is any object with the batch interface of
:mod:`tubeloc.inpaint.deep` / :mod:`tubeloc.inpaint.classical` (``native_size``, ``multiple``,
``__call__(images (B, H, W, 3), masks (B, H, W))``).

* ``direct`` — one pass at the full size, padded (reflection) to a multiple of
  ``inpainter.multiple`` and cropped back.
* ``subsample`` — DeepGIN's scheme (``inpaint.md`` §2 "Large images"): pixel-unshuffle by ``k``
  into ``k²`` images of ``H/k × W/k`` (each a full-view, lower-resolution copy), complete them as
  one batch, put them back by the inverse shuffle; ``k`` defaults to ``round(long side /
  native_size)`` (1024 → 16 images of 256 for a 256 model).
* ``tile`` — tiles of ``tile`` px (default ``native_size``; MDFB's 1024 = four 512 tiles, §3), the
  fewest that cover the image; when the size is not a multiple of the tile the tiles overlap and
  are blended with a linear ramp; more overlap on request. Tiles without hole pixels are skipped.
* ``resize`` — IOPaint's "Resize" HD strategy: inpaint a copy whose long side is ``long_side``
  (default ``native_size``), upsample the result (bicubic) and paste only the hole back.
* ``crop`` — IOPaint's "Crop" HD strategy: one crop per hole blob (connected component), its box
  grown by ``margin`` px, overlapping boxes merged, each crop inpainted on its own (resized down
  when its long side exceeds ``long_side``); context far from the hole is not used.

:func:`choose_strategy` implements ``"auto"`` and says why in the log.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from tubeloc.inpaint.generators import GENERATORS
from tubeloc.registry import Registry

__all__ = [
    "STRATEGIES",
    "CropConfig",
    "DirectConfig",
    "Inpainter",
    "ResizeConfig",
    "SubsampleConfig",
    "TileConfig",
    "choose_strategy",
    "pixel_shuffle",
    "pixel_unshuffle",
    "run_batch",
]

log = logging.getLogger(__name__)

STRATEGIES: Registry[Any] = Registry("large-image strategy")


class Inpainter(Protocol):
    """The batch inpainter interface (deep models and classical peers)."""

    name: str
    native_size: int | None  # training size (e.g. 256); None = any size directly
    multiple: int  # H and W must be multiples of it

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray: ...


def _native(inpainter: Any, default: int = 256) -> int:
    size = getattr(inpainter, "native_size", None)
    return int(size) if size else default


def _pad_amount(n: int, multiple: int) -> int:
    return (-n) % max(1, multiple)


def _pad(image: np.ndarray, mask: np.ndarray, multiple: int) -> tuple[np.ndarray, np.ndarray]:
    """Pad bottom/right to a multiple: image by reflection (edge when too small), mask False."""
    ph, pw = _pad_amount(image.shape[1], multiple), _pad_amount(image.shape[2], multiple)
    if ph == 0 and pw == 0:
        return image, mask
    mode = "reflect" if ph < image.shape[1] and pw < image.shape[2] else "edge"
    image = np.pad(image, ((0, 0), (0, ph), (0, pw), (0, 0)), mode=mode)  # type: ignore[call-overload]
    mask = np.pad(mask, ((0, 0), (0, ph), (0, pw)), constant_values=False)
    return image, mask


def run_batch(
    inpainter: Any, images: np.ndarray, masks: np.ndarray, batch_size: int = 4
) -> np.ndarray:
    """Run ``inpainter`` on ``images (B, H, W, 3)`` / ``masks (B, H, W)`` in chunks, padded.

    Returns:
        ``float32 (B, H, W, 3)``, valid pixels equal to the input exactly.
    """
    height, width = images.shape[1:3]
    padded, padded_masks = _pad(images, masks, int(getattr(inpainter, "multiple", 1)))
    out = np.empty(padded.shape, np.float32)
    for start in range(0, len(padded), batch_size):
        stop = start + batch_size
        result = inpainter(padded[start:stop], padded_masks[start:stop])
        out[start:stop] = np.asarray(result, np.float32)
    out = out[:, :height, :width]
    return np.where(masks[..., None], np.clip(out, 0.0, 1.0), images).astype(np.float32)


def _composite(result: np.ndarray, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    return np.where(mask[..., None], result, image).astype(np.float32)


# ---- direct ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DirectConfig:
    """One pass at the full size (padded to the model's multiple)."""


@STRATEGIES.register("direct", DirectConfig)
class Direct:
    """One pass at full size, padded to a multiple of ``inpainter.multiple``."""

    def __init__(self, config: DirectConfig) -> None:
        self.config = config

    def __call__(self, inpainter: Any, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return image.copy()
        return run_batch(inpainter, image[None], mask[None])[0]


# ---- DeepGIN sub-sampling --------------------------------------------------------------------


def pixel_unshuffle(image: np.ndarray, k: int) -> np.ndarray:
    """``(H, W, ...)`` → ``(k², H/k, W/k, ...)``; sub-image ``a·k + b`` = ``[a::k, b::k]``."""
    h, w = image.shape[:2]
    if h % k or w % k:
        raise ValueError(f"image {h}×{w} is not divisible by {k}")
    rest = image.shape[2:]
    x = image.reshape(h // k, k, w // k, k, *rest)
    x = np.moveaxis(x, (1, 3), (0, 1))
    return x.reshape(k * k, h // k, w // k, *rest)


def pixel_shuffle(subimages: np.ndarray, k: int) -> np.ndarray:
    """Inverse of :func:`pixel_unshuffle`: ``(k², h, w, ...)`` → ``(h·k, w·k, ...)``."""
    n, h, w = subimages.shape[:3]
    if n != k * k:
        raise ValueError(f"need {k * k} sub-images, got {n}")
    rest = subimages.shape[3:]
    x = subimages.reshape(k, k, h, w, *rest)
    x = np.moveaxis(x, (0, 1), (1, 3))
    return x.reshape(h * k, w * k, *rest)


@dataclass(frozen=True)
class SubsampleConfig:
    """DeepGIN's sub-sampling scheme (``inpaint.md`` §2)."""

    factor: int = 0  # k (k² sub-images); 0 = round(long side / native_size), at least 1
    batch_size: int = 4  # sub-images per forward pass (memory bound; not published)


@STRATEGIES.register("subsample", SubsampleConfig)
class Subsample:
    """Pixel-unshuffle by ``k`` into ``k²`` native-size images, complete, reassemble."""

    def __init__(self, config: SubsampleConfig) -> None:
        if config.factor < 0 or config.batch_size < 1:
            raise ValueError("factor must be >= 0 and batch_size >= 1")
        self.config = config

    def factor(self, inpainter: Any, height: int, width: int) -> int:
        if self.config.factor:
            return self.config.factor
        return max(1, round(max(height, width) / _native(inpainter)))

    def __call__(self, inpainter: Any, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return image.copy()
        height, width = mask.shape
        k = self.factor(inpainter, height, width)
        step = k * int(getattr(inpainter, "multiple", 1))
        padded, padded_mask = _pad(image[None], mask[None], step)
        subs = pixel_unshuffle(padded[0], k)
        sub_masks = pixel_unshuffle(padded_mask[0], k)
        done = run_batch(inpainter, subs, sub_masks, self.config.batch_size)
        full = pixel_shuffle(done, k)[:height, :width]
        return _composite(full, image, mask)


# ---- tiles -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TileConfig:
    """Tiles (MDFB's 1024 = four 512 tiles, ``inpaint.md`` §3; blended when they overlap)."""

    tile: int = 0  # tile side in px; 0 = the model's native size (256 if it has none)
    overlap: int = 0  # least overlap in px; 0 = only what covering the image needs (source)
    batch_size: int = 4  # tiles per forward pass (memory bound; not published)


def tile_starts(length: int, tile: int, overlap: int) -> list[int]:
    """Start offsets of the fewest tiles of ``tile`` px covering ``length`` with ``overlap``."""
    if length <= tile:
        return [0]
    n = math.ceil((length - overlap) / (tile - overlap))
    return [round(x) for x in np.linspace(0, length - tile, n)]


def _ramp(n: int) -> np.ndarray:
    r = np.arange(n, dtype=np.float32)
    return np.minimum(r + 1, n - r)


@STRATEGIES.register("tile", TileConfig)
class Tile:
    """Overlapping tiles blended with a linear ramp; tiles without holes are skipped."""

    def __init__(self, config: TileConfig) -> None:
        if config.tile < 0 or config.overlap < 0 or config.batch_size < 1:
            raise ValueError("tile and overlap must be >= 0, batch_size >= 1")
        if config.tile and config.overlap >= config.tile:
            raise ValueError(f"overlap {config.overlap} must be smaller than tile {config.tile}")
        self.config = config

    def __call__(self, inpainter: Any, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return image.copy()
        height, width = mask.shape
        tile = self.config.tile or _native(inpainter)
        overlap = min(self.config.overlap, tile - 1)
        th, tw = min(tile, height), min(tile, width)
        boxes = [
            (r, c)
            for r in tile_starts(height, tile, overlap)
            for c in tile_starts(width, tile, overlap)
            if mask[r : r + th, c : c + tw].any()
        ]
        tiles = np.stack([image[r : r + th, c : c + tw] for r, c in boxes])
        tile_masks = np.stack([mask[r : r + th, c : c + tw] for r, c in boxes])
        done = run_batch(inpainter, tiles, tile_masks, self.config.batch_size)
        weight = _ramp(th)[:, None] * _ramp(tw)[None, :]
        total = np.zeros((height, width, 3), np.float32)
        norm = np.zeros((height, width, 1), np.float32)
        for (r, c), result in zip(boxes, done, strict=True):
            total[r : r + th, c : c + tw] += result * weight[..., None]
            norm[r : r + th, c : c + tw] += weight[..., None]
        blended = total / np.maximum(norm, 1e-12)
        return _composite(blended, image, mask)


# ---- resize long side (IOPaint) --------------------------------------------------------------


@dataclass(frozen=True)
class ResizeConfig:
    """IOPaint's "Resize" strategy: inpaint at a reduced size, paste only the hole back."""

    long_side: int = 0  # long side of the reduced copy; 0 = the model's native size (or 256)


def _resize_inpaint(
    inpainter: Any, image: np.ndarray, mask: np.ndarray, long_side: int
) -> np.ndarray:
    height, width = mask.shape
    scale = long_side / max(height, width)
    if scale >= 1.0:
        return Direct(DirectConfig())(inpainter, image, mask)
    small_h, small_w = max(1, round(height * scale)), max(1, round(width * scale))
    small = cv2.resize(image, (small_w, small_h), interpolation=cv2.INTER_AREA)
    # Any pixel that covers some hole becomes hole, so no hole pixel is filled from itself.
    small_mask = (
        cv2.resize(mask.astype(np.float32), (small_w, small_h), interpolation=cv2.INTER_AREA) > 0
    )
    done = run_batch(inpainter, small[None], small_mask[None])[0]
    up = cv2.resize(done, (width, height), interpolation=cv2.INTER_CUBIC)
    return _composite(np.clip(up, 0.0, 1.0), image, mask)


@STRATEGIES.register("resize", ResizeConfig)
class Resize:
    """Inpaint a copy resized to ``long_side``; upsample (bicubic) and paste the hole back."""

    def __init__(self, config: ResizeConfig) -> None:
        if config.long_side < 0:
            raise ValueError("long_side must be >= 0")
        self.config = config

    def __call__(self, inpainter: Any, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return image.copy()
        return _resize_inpaint(inpainter, image, mask, self.config.long_side or _native(inpainter))


# ---- crop around the mask (IOPaint) ----------------------------------------------------------


@dataclass(frozen=True)
class CropConfig:
    """IOPaint's "Crop" strategy: a crop with a margin around each hole blob."""

    margin: int = 128  # context kept around a blob's box in px (IOPaint's crop margin default)
    long_side: int = 0  # a crop longer than this is inpainted resized; 0 = 2 × native size


def blob_boxes(mask: np.ndarray, margin: int) -> list[tuple[int, int, int, int]]:
    """Boxes ``(top, left, bottom, right)`` around the mask's blobs grown by ``margin``, merged
    until no two overlap (so every hole pixel lies in exactly one box)."""
    height, width = mask.shape
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    boxes = [
        (
            max(0, int(stats[i, 1]) - margin),
            max(0, int(stats[i, 0]) - margin),
            min(height, int(stats[i, 1] + stats[i, 3]) + margin),
            min(width, int(stats[i, 0] + stats[i, 2]) + margin),
        )
        for i in range(1, n)
    ]
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    boxes[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    return boxes


@STRATEGIES.register("crop", CropConfig)
class Crop:
    """Inpaint a crop (box + margin) around each hole blob; far context is not used."""

    def __init__(self, config: CropConfig) -> None:
        if config.margin < 0 or config.long_side < 0:
            raise ValueError("margin and long_side must be >= 0")
        self.config = config

    def __call__(self, inpainter: Any, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not mask.any():
            return image.copy()
        limit = self.config.long_side or 2 * _native(inpainter)
        out = image.copy()
        for top, left, bottom, right in blob_boxes(mask, self.config.margin):
            crop = image[top:bottom, left:right]
            crop_mask = mask[top:bottom, left:right]
            out[top:bottom, left:right] = _resize_inpaint(inpainter, crop, crop_mask, limit)
        return _composite(out, image, mask)


# ---- auto ------------------------------------------------------------------------------------


def choose_strategy(inpainter: Any, height: int, width: int, mask: np.ndarray | None = None) -> str:
    """The strategy ``"auto"`` picks for an image of ``height × width``, logged with the reason.

    * no native size (classical methods) or long side <= 1.5 × native → ``direct``;
    * a generator (``inpainter.name`` in ``GENERATORS``) whose recipe names one
      (:meth:`~tubeloc.inpaint.generators.GeneratorRecipe.auto_strategy`) → that one: DeepGIN
      ``subsample`` (the source's scheme), MDFB ``direct`` up to 2 × native (512 in one pass),
      else ``tile``;
    * any other model → ``crop`` when the merged crops cover under half the image, else ``resize``.
    """
    native = getattr(inpainter, "native_size", None)
    name = str(getattr(inpainter, "name", type(inpainter).__name__))
    long_side = max(height, width)
    picked = None  # the generator's own choice, when it has one
    if native and long_side > 1.5 * native and name in GENERATORS:
        picked = GENERATORS.create(name).auto_strategy(long_side, native)
    if not native or long_side <= 1.5 * native:
        choice, why = (
            "direct",
            "no native size" if not native else f"long side {long_side} ≤ 1.5 × {native}",
        )
    elif picked is not None:
        choice, why = picked
    else:
        covered = 1.0
        if mask is not None and mask.any():
            boxes = blob_boxes(mask, CropConfig().margin)
            covered = sum((b - t) * (r - le) for t, le, b, r in boxes) / float(height * width)
        if covered < 0.5:
            choice, why = "crop", f"crops cover {covered:.0%} of the image"
        else:
            choice, why = "resize", f"the hole spreads over the image (crops {covered:.0%})"
    log.info("strategy auto → %s for %s at %d×%d (%s)", choice, name, width, height, why)
    return choice
