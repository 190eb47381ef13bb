"""Hole masks for training and evaluation (``inpaint.md`` §1), registry ``MASKS``.

Every generator is seeded by the caller's ``np.random.Generator`` (no global state), returns a
``bool (H, W)`` array with ``True`` = hole, and is reproducible: the same generator state gives the
same mask. Kinds:

* ``rect`` — one axis-aligned rectangle, height and width each a random 30–70 % of the image side,
  random position (so the hole ratio lies in [0.09, 0.49]).
* ``freeform`` — DeepFill v2's random brush strokes (Yu et al. 2019, "Free-form image inpainting
  with gated convolution", the published ``brush_stroke_mask`` parameters: 1–3 strokes of 4–11
  vertices, mean angle 2π/5 ± 2π/15 alternating direction, segment lengths ~ N(r, r/2) clipped to
  [0, 2r] with r = diagonal / 8, brush width 12–40 px at 256 px, random flips).
* ``ca`` — cellular-automata blobs in the spirit of the AIM 2020 extreme-inpainting challenge
  (Ntavelis et al. 2020): random binary noise on a coarse grid evolved by a majority
  ("cave") rule for a few steps, then upsampled — large irregular blobs. The challenge's exact
  rule parameters are not restated in the source; ours are listed in :class:`CAConfig`.
* ``file`` — masks read from a folder (e.g. the NVIDIA irregular-hole test set), one drawn at
  random per call, resized (nearest) to the requested size; polarity handled by
  :func:`tubeloc.inpaint.mask_io.read_mask`.

Use :func:`generate` for one mask and :func:`mask_set` for a fixed evaluation set
(mask ``i`` of a set is drawn from ``np.random.default_rng([seed, i])``, so a set is reproducible
and its first masks do not depend on ``n``).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError
from tubeloc.registry import Registry

__all__ = [
    "MASKS",
    "CAConfig",
    "FileConfig",
    "FreeformConfig",
    "RectConfig",
    "generate",
    "hole_ratio",
    "mask_set",
]

log = logging.getLogger(__name__)

MASKS: Registry[Any] = Registry("mask kind")


def hole_ratio(mask: np.ndarray) -> float:
    """Share of hole pixels of ``mask`` (bool or 0/1 array ``(H, W)``), in [0, 1]."""
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D (H, W), got shape {m.shape}")
    if m.size == 0:
        raise ValueError("mask is empty")
    return float(np.count_nonzero(m)) / m.size


def _check_size(height: int, width: int) -> None:
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise ValueError(f"mask size must be positive integers, got {height} × {width}")


def generate(
    kind: str, height: int, width: int, rng: np.random.Generator, **options: Any
) -> np.ndarray:
    """One mask of ``kind`` at ``height × width``.

    Args:
        kind: a name in :data:`MASKS` (``rect``, ``freeform``, ``ca``, ``file``).
        height: rows ``H``.
        width: columns ``W``.
        rng: the random generator (the only source of randomness).
        **options: fields of the kind's config dataclass (unknown keys → :class:`ConfigError`).

    Returns:
        ``bool (H, W)``, ``True`` = hole.
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    _check_size(height, width)
    generator = MASKS.create(kind, **options)
    return generator(int(height), int(width), rng)


def mask_set(
    kind: str, n: int, height: int, width: int, seed: int, **options: Any
) -> list[np.ndarray]:
    """A fixed, reproducible set of ``n`` masks; mask ``i`` uses ``default_rng([seed, i])``.

    Returns:
        ``n`` arrays ``bool (H, W)``.
    """
    if n < 1:
        raise ConfigError(f"number of masks must be >= 1, got {n}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0, got {seed}")
    _check_size(height, width)
    generator = MASKS.create(kind, **options)
    return [generator(height, width, np.random.default_rng([seed, i])) for i in range(n)]


def _retry(
    draw: Any, height: int, width: int, rng: np.random.Generator, lo: float, hi: float, tries: int
) -> np.ndarray:
    """Draw until the hole ratio lies in ``[lo, hi]`` (rejection sampling; same rng stream)."""
    mask = draw(height, width, rng)
    for _ in range(tries - 1):
        if lo <= hole_ratio(mask) <= hi:
            return mask
        mask = draw(height, width, rng)
    if not lo <= hole_ratio(mask) <= hi:
        log.debug(
            "mask ratio %.3f outside [%.2f, %.2f] after %d tries", hole_ratio(mask), lo, hi, tries
        )
    return mask


# ---- rectangles ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RectConfig:
    """Rectangle masks (``inpaint.md`` §1)."""

    min_side: float = 0.3  # smallest rectangle side as a share of the image side (spec §1)
    max_side: float = 0.7  # largest rectangle side as a share of the image side (spec §1)

    def __post_init__(self) -> None:
        if not 0.0 < self.min_side <= self.max_side <= 1.0:
            raise ValueError(
                f"need 0 < min_side <= max_side <= 1, got {self.min_side}, {self.max_side}"
            )


@MASKS.register("rect", RectConfig)
class RectMask:
    """One rectangle, each side a random 30–70 % of the image side, random position."""

    def __init__(self, config: RectConfig) -> None:
        self.config = config

    def __call__(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        h = max(1, round(rng.uniform(c.min_side, c.max_side) * height))
        w = max(1, round(rng.uniform(c.min_side, c.max_side) * width))
        top = int(rng.integers(0, height - h + 1))
        left = int(rng.integers(0, width - w + 1))
        mask = np.zeros((height, width), dtype=bool)
        mask[top : top + h, left : left + w] = True
        return mask


# ---- DeepFill v2 free-form strokes -------------------------------------------------------------


@dataclass(frozen=True)
class FreeformConfig:
    """DeepFill v2 brush strokes (Yu et al. 2019, ``brush_stroke_mask``); widths at 256 px."""

    min_strokes: int = 1  # strokes per mask, lower bound (DeepFill v2: np.random.randint(1, 4))
    max_strokes: int = 3  # strokes per mask, upper bound inclusive (randint's 4 is exclusive)
    min_vertices: int = 4  # polyline vertices per stroke, lower bound (DeepFill v2: randint(4, 12))
    max_vertices: int = 11  # polyline vertices per stroke, upper bound inclusive (DeepFill v2)
    mean_angle: float = 2 * math.pi / 5  # mean turning angle in radians (DeepFill v2)
    angle_range: float = 2 * math.pi / 15  # half-range of the angle jitter (DeepFill v2)
    min_width: float = 12.0  # brush width lower bound in px at 256 px (DeepFill v2)
    max_width: float = 40.0  # brush width upper bound in px at 256 px (DeepFill v2)
    flip: bool = True  # random left-right / top-bottom flips of the result (DeepFill v2)
    min_ratio: float = 0.0  # redraw below this hole ratio (0 = never; DeepFill v2 has none)
    max_ratio: float = 1.0  # redraw above this hole ratio (1 = never; DeepFill v2 has none)

    def __post_init__(self) -> None:
        if not 1 <= self.min_strokes <= self.max_strokes:
            raise ValueError("need 1 <= min_strokes <= max_strokes")
        if not 1 <= self.min_vertices <= self.max_vertices:
            raise ValueError("need 1 <= min_vertices <= max_vertices")
        if not 0 < self.min_width <= self.max_width:
            raise ValueError("need 0 < min_width <= max_width")
        if not 0.0 <= self.min_ratio <= self.max_ratio <= 1.0:
            raise ValueError("need 0 <= min_ratio <= max_ratio <= 1")


def draw_capsules(mask: np.ndarray, points: np.ndarray, radius: float) -> None:
    """Set to True every pixel within ``radius`` of the polyline ``points`` (in place).

    A thick line with round caps and joins is the union of capsules (distance to a segment
    ``<= radius``); evaluated per segment on its bounding box, vectorized over pixels.

    Args:
        mask: ``bool (H, W)``, modified in place.
        points: ``float (n, 2)`` vertices as ``(x, y)`` = (column, row) in pixels.
        radius: half the brush width in pixels.
    """
    height, width = mask.shape
    if len(points) == 1:
        points = np.vstack([points, points])
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        c0 = max(0, math.floor(min(x0, x1) - radius))
        c1 = min(width, math.ceil(max(x0, x1) + radius) + 1)
        r0 = max(0, math.floor(min(y0, y1) - radius))
        r1 = min(height, math.ceil(max(y0, y1) + radius) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        yy, xx = np.mgrid[r0:r1, c0:c1].astype(np.float32)
        dx, dy = x1 - x0, y1 - y0
        length2 = dx * dx + dy * dy
        if length2 > 0:
            t = np.clip(((xx - x0) * dx + (yy - y0) * dy) / length2, 0.0, 1.0)
        else:
            t = np.zeros_like(xx)
        dist2 = (xx - (x0 + t * dx)) ** 2 + (yy - (y0 + t * dy)) ** 2
        mask[r0:r1, c0:c1] |= dist2 <= radius * radius


@MASKS.register("freeform", FreeformConfig)
class FreeformMask:
    """DeepFill v2 free-form brush strokes: a few thick random polylines."""

    def __init__(self, config: FreeformConfig) -> None:
        self.config = config

    def _draw(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        scale = min(height, width) / 256.0  # widths are published for 256 × 256 images
        average_radius = math.sqrt(height * height + width * width) / 8
        mask = np.zeros((height, width), dtype=bool)
        for _ in range(int(rng.integers(c.min_strokes, c.max_strokes + 1))):
            n_vertices = int(rng.integers(c.min_vertices, c.max_vertices + 1))
            angle_min = c.mean_angle - rng.uniform(0, c.angle_range)
            angle_max = c.mean_angle + rng.uniform(0, c.angle_range)
            angles = rng.uniform(angle_min, angle_max, size=n_vertices)
            angles[::2] = 2 * math.pi - angles[::2]  # alternate turning direction
            lengths = np.clip(
                rng.normal(average_radius, average_radius / 2, size=n_vertices),
                0,
                2 * average_radius,
            )
            start = np.array([rng.uniform(0, width), rng.uniform(0, height)])
            steps = np.stack([lengths * np.cos(angles), lengths * np.sin(angles)], axis=1)
            points = np.empty((n_vertices + 1, 2))
            points[0] = start
            for i in range(n_vertices):  # clipping makes the walk sequential
                points[i + 1] = np.clip(points[i] + steps[i], 0, [width - 1, height - 1])
            brush = rng.uniform(c.min_width, c.max_width) * scale
            draw_capsules(mask, points, max(brush / 2, 0.5))
        if c.flip:
            if rng.random() > 0.5:
                mask = mask[:, ::-1]
            if rng.random() > 0.5:
                mask = mask[::-1, :]
        return np.ascontiguousarray(mask)

    def __call__(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        return _retry(self._draw, height, width, rng, c.min_ratio, c.max_ratio, 50)


# ---- cellular automata (AIM 2020) ------------------------------------------------------------


@dataclass(frozen=True)
class CAConfig:
    """Cellular-automaton blobs (AIM 2020 extreme inpainting; parameters not published there)."""

    cell: int = 8  # side of one automaton cell in px at 256 px (not published, chosen by eye)
    min_fill: float = 0.40  # initial noise density, lower bound (not published, chosen by eye)
    max_fill: float = 0.55  # initial noise density, upper bound (not published, chosen by eye)
    min_steps: int = 3  # rule applications, lower bound (not published, chosen by eye)
    max_steps: int = 8  # rule applications, upper bound inclusive (not published)
    threshold: int = 5  # a cell is hole when >= this many of its 3 × 3 cells are (majority rule)
    min_ratio: float = 0.10  # redraw below this hole ratio (chosen: keep "extreme" holes)
    max_ratio: float = 0.70  # redraw above this hole ratio (chosen: keep some context)

    def __post_init__(self) -> None:
        if self.cell < 1:
            raise ValueError("cell must be >= 1")
        if not 0.0 < self.min_fill <= self.max_fill < 1.0:
            raise ValueError("need 0 < min_fill <= max_fill < 1")
        if not 0 <= self.min_steps <= self.max_steps:
            raise ValueError("need 0 <= min_steps <= max_steps")
        if not 1 <= self.threshold <= 9:
            raise ValueError("threshold must be in 1..9")
        if not 0.0 <= self.min_ratio <= self.max_ratio <= 1.0:
            raise ValueError("need 0 <= min_ratio <= max_ratio <= 1")


def ca_step(state: np.ndarray, threshold: int) -> np.ndarray:
    """One majority-rule step: a cell is on when ``>= threshold`` of its 3 × 3 cells are on.

    Cells outside the grid count as off (so blobs shrink away from the border a little).
    """
    padded = np.pad(state.astype(np.uint8), 1)
    h, w = state.shape
    count = sum(padded[dr : dr + h, dc : dc + w] for dr in range(3) for dc in range(3))
    return np.asarray(count >= threshold)


@MASKS.register("ca", CAConfig)
class CAMask:
    """AIM 2020-style cellular-automaton masks: noise evolved into large irregular blobs."""

    def __init__(self, config: CAConfig) -> None:
        self.config = config

    def _draw(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        cell = max(1, round(c.cell * min(height, width) / 256.0))
        gh, gw = -(-height // cell), -(-width // cell)
        state = rng.random((gh, gw)) < rng.uniform(c.min_fill, c.max_fill)
        for _ in range(int(rng.integers(c.min_steps, c.max_steps + 1))):
            state = ca_step(state, c.threshold)
        full = np.repeat(np.repeat(state, cell, axis=0), cell, axis=1)
        return np.ascontiguousarray(full[:height, :width])

    def __call__(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        c = self.config
        return _retry(self._draw, height, width, rng, c.min_ratio, c.max_ratio, 50)


# ---- masks from files ------------------------------------------------------------------------


@dataclass(frozen=True)
class FileConfig:
    """Masks read from a folder of images (e.g. NVIDIA irregular holes)."""

    folder: str = ""  # folder of mask images (required; searched recursively)
    invert: bool = False  # False: white = hole (NVIDIA, most projects); True: black = hole (MAT)
    threshold: float = 0.5  # gray level (share of the range) above which a pixel counts as white
    augment: bool = False  # random flips / 90° rotations of the drawn mask (not published)


MASK_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


@MASKS.register("file", FileConfig)
class FileMask:
    """Masks from a folder: one drawn at random per call, resized (nearest) to the request."""

    def __init__(self, config: FileConfig) -> None:
        self.config = config
        self._files: list[Path] | None = None  # listed on first use (no I/O in constructors)

    def files(self) -> list[Path]:
        """The mask files of the folder, sorted (so a seed picks the same file everywhere)."""
        if self._files is None:
            folder = Path(self.config.folder)
            if not self.config.folder:
                raise ConfigError("mask kind 'file' needs folder=DIR")
            if not folder.is_dir():
                raise DataError(f"mask folder {folder} not found")
            self._files = sorted(
                p for p in folder.rglob("*") if p.suffix.lower() in MASK_SUFFIXES and p.is_file()
            )
            if not self._files:
                raise DataError(f"mask folder {folder} holds no images")
        return self._files

    def __call__(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        from tubeloc.inpaint.mask_io import read_mask, resize_mask

        files = self.files()
        path = files[int(rng.integers(len(files)))]
        mask = read_mask(path, invert=self.config.invert, threshold=self.config.threshold)
        if self.config.augment:
            mask = np.rot90(mask, int(rng.integers(4)))
            if rng.random() > 0.5:
                mask = mask[:, ::-1]
        return resize_mask(np.ascontiguousarray(mask), height, width)
