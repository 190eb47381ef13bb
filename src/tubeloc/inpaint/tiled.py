"""Very large images in tiles: bounded memory for ``inpaint run`` (issue 12, item 8).

:func:`tubeloc.inpaint.api.inpaint` works on float32 copies of the whole image (a 10000 x 10000
image: 1.2 GB per copy, ~6.6 GB peak). :func:`inpaint_tiled` keeps the image as uint8 and walks
a grid of ``tile`` px cells: each cell holding hole pixels is inpainted on its window (the cell
grown by ``margin`` px of context, the hole pixels of the margin still holes), and only the
cell's hole pixels are written back, so outside the hole every pixel stays the input's and the
peak memory is the uint8 image, its copy and one window's float32 work. Cells without a hole
are skipped. Within a window the usual strategies apply (``strategy``), so a window's result is
what :func:`~tubeloc.inpaint.api.inpaint` gives for that crop; a hole larger than the margin
that crosses a cell border may show a seam there (context beyond the window is not used).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TiledConfig:
    """When and how ``inpaint run`` works in tiles (not published; chosen for a 3 GB budget)."""

    above_px: int = 40_000_000  # images with more pixels than this go tile by tile (~6300²)
    tile: int = 2048  # cell side in px
    margin: int = 128  # context around a cell in px (more than Telea / NS need, half a 256 tile)

    def __post_init__(self) -> None:
        if self.above_px < 0 or self.tile < 16 or self.margin < 0:
            raise ValueError(
                f"need above_px >= 0, tile >= 16, margin >= 0; got {self.above_px}, "
                f"{self.tile}, {self.margin}"
            )


def cells(hole: np.ndarray, tile: int) -> list[tuple[int, int, int, int]]:
    """``(top, left, bottom, right)`` of the grid cells of ``tile`` px that hold hole pixels."""
    height, width = hole.shape
    out = []
    for top in range(0, height, tile):
        band = hole[top : top + tile]
        cols = np.flatnonzero(band.any(axis=0))
        for left in np.unique(cols // tile) * tile:
            out.append((top, int(left), min(top + tile, height), min(int(left) + tile, width)))
    return out


def inpaint_tiled(
    image: np.ndarray,
    hole: np.ndarray,
    inpaint_window: Callable[[np.ndarray, np.ndarray], np.ndarray],
    config: TiledConfig | None = None,
    progress: Callable[[Iterable[Any], int], Iterator[Any]] | None = None,
) -> np.ndarray:
    """Fill ``hole`` of ``image`` cell by cell.

    Args:
        image: ``(H, W, 3)`` or ``(H, W)`` uint8 (the working view).
        hole: ``(H, W) bool``, True = fill.
        inpaint_window: ``(window image, window hole) -> filled window`` (same shape and dtype),
            e.g. ``lambda im, m: inpaint(im, m, model=..., strategy=...)``.
        progress: ``progress(items, total)`` wrapper for a progress bar over the cells.

    Returns:
        A new array like ``image``: the hole filled, every other pixel the input's.
    """
    config = config or TiledConfig()
    hole = np.asarray(hole, bool)
    if hole.shape != image.shape[:2]:
        raise ValueError(f"hole is {hole.shape} but the image is {image.shape[:2]}")
    out = image.copy()
    todo = cells(hole, config.tile)
    log.info("tiled inpainting: %d cells of %d px with holes", len(todo), config.tile)
    height, width = hole.shape
    m = config.margin
    for top, left, bottom, right in progress(todo, len(todo)) if progress else todo:
        r0, c0 = max(0, top - m), max(0, left - m)
        r1, c1 = min(height, bottom + m), min(width, right + m)
        window = np.ascontiguousarray(image[r0:r1, c0:c1])
        filled = inpaint_window(window, hole[r0:r1, c0:c1])
        cell = (slice(top - r0, bottom - r0), slice(left - c0, right - c0))
        cell_hole = hole[top:bottom, left:right]
        out[top:bottom, left:right][cell_hole] = filled[cell][cell_hole]
    return out
