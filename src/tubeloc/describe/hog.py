"""The HOG descriptors: whole-frame HOG in FMPR's layout and CALC's HOG target as a descriptor.

The computation (OpenCV's ``HOGDescriptor`` reproduced exactly, its layouts and FMPR's block
grids) is :mod:`tubeloc.hogmath`; its names are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.hogmath import (
    CALC_LAYOUT,
    FMPR_LAYOUT,
    Backend,
    FrameHog,
    HogLayout,
    _check_backend,
    _tiled_blocks,
    block_grid,
    calc_hog,
    fmpr_hog,
    hog_compute,
    orientation_votes,
)
from tubeloc.imageops import check_luma, resize_to

__all__ = [
    "CALC_LAYOUT",
    "FMPR_LAYOUT",
    "Backend",
    "FrameHog",
    "HogCalcConfig",
    "HogCalcDescriptor",
    "HogConfig",
    "HogDescriptor",
    "HogLayout",
    "block_grid",
    "calc_hog",
    "fmpr_hog",
    "hog_compute",
    "orientation_votes",
]


def _unit(vector: np.ndarray) -> np.ndarray:
    vector = vector.astype(np.float32, copy=False)
    norm = float(np.linalg.norm(vector))
    return vector / np.float32(norm) if norm > 0 else vector


# ---- registered descriptors -----------------------------------------------------------------


@dataclass(frozen=True)
class HogConfig:
    """Whole-frame HOG in FMPR's layout (``fmpr.md`` §6, source table 3.1)."""

    # (width, height) every frame is resized to; source: 640x480 (fmpr.md §9).
    working_size: tuple[int, int] = (640, 480)
    # (width, height) px of a histogram cell; source: 8x8 (§6).
    cell_size: tuple[int, int] = (8, 8)
    # (width, height) px of a normalization block, tiled without overlap; source: 32x32 (§6).
    block_size: tuple[int, int] = (32, 32)
    # unsigned orientation bins over 0..180 degrees; source: 9 (§6).
    nbins: int = 9
    # rings of blocks dropped on every side (the region of interest); source: 1 (§6).
    roi_margin: int = 1
    # "opencv" or "numpy" (same values); not published, measured: results §8.1.
    backend: Backend = "opencv"

    def __post_init__(self) -> None:
        _check_backend(self.backend)
        HogLayout(self.working_size, self.block_size, self.block_size, self.cell_size, self.nbins)
        cols = self.working_size[0] // self.block_size[0]
        rows = self.working_size[1] // self.block_size[1]
        if self.roi_margin < 0 or min(cols, rows) <= 2 * self.roi_margin:
            raise ValueError(
                f"roi_margin {self.roi_margin} leaves no block of the {cols}x{rows} block grid"
            )


@DESCRIPTORS.register("hog", HogConfig)
class HogDescriptor(DescriptorBase):
    """Whole-frame HOG, FMPR layout: the RoI blocks' 144-vectors concatenated, L2-normalized.

    ``dim = 18 · 13 · 144 = 33 696`` by default (blocks row-major, each in OpenCV's in-block
    order); metric ``"cosine"`` (eq. 3.11). A frame without any gradient gives the zero vector.
    """

    metric = "cosine"

    def __init__(self, config: HogConfig) -> None:
        super().__init__(config)
        cols = config.working_size[0] // config.block_size[0] - 2 * config.roi_margin
        rows = config.working_size[1] // config.block_size[1] - 2 * config.roi_margin
        cells = (config.block_size[0] // config.cell_size[0]) * (
            config.block_size[1] // config.cell_size[1]
        )
        self.dim = rows * cols * cells * config.nbins
        self.dtype = np.dtype(np.float32)

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """``(h, w) uint8`` frame → ``(dim,) float32``, unit L2 norm."""
        c = self.config
        image = resize_to(check_luma(frame), c.working_size)
        blocks, _ = _tiled_blocks(image, c.block_size, c.cell_size, c.nbins, c.backend)
        m = c.roi_margin
        roi = blocks[m : blocks.shape[0] - m, m : blocks.shape[1] - m]
        return _unit(roi.ravel())


@dataclass(frozen=True)
class HogCalcConfig:
    """CALC's HOG target as a descriptor (``deep.md`` §1)."""

    # (width, height) the frame is resized to; source: 160x120 (deep.md §1).
    input_size: tuple[int, int] = (160, 120)
    # OpenCV window (width, height); source: 16x32 (deep.md §1, CALC).
    win_size: tuple[int, int] = (16, 32)
    # block (width, height); source: 16x16 (deep.md §1).
    block_size: tuple[int, int] = (16, 16)
    # block stride (width, height); source: 16x16 (deep.md §1).
    block_stride: tuple[int, int] = (16, 16)
    # cell (width, height); source: 8x8.
    cell_size: tuple[int, int] = (8, 8)
    # unsigned orientation bins; source: 2.
    nbins: int = 2
    # window stride; OpenCV's default (the cell size) the source relies on: results §8.2.
    win_stride: tuple[int, int] = (8, 8)
    # "opencv" or "numpy" (same values); not published, measured: results §8.2.
    backend: Backend = "opencv"

    def __post_init__(self) -> None:
        _check_backend(self.backend)
        layout = self.layout
        if layout.descriptor_size(self.input_size) == 0:
            raise ValueError(f"input {self.input_size} is smaller than the window {self.win_size}")

    @property
    def layout(self) -> HogLayout:
        return HogLayout(
            self.win_size,
            self.block_size,
            self.block_stride,
            self.cell_size,
            self.nbins,
            self.win_stride,
        )


@DESCRIPTORS.register("hog_calc", HogCalcConfig)
class HogCalcDescriptor(DescriptorBase):
    """CALC's 3 648-long HOG target (OpenCV order), L2-normalized, compared by cosine."""

    metric = "cosine"

    def __init__(self, config: HogCalcConfig) -> None:
        super().__init__(config)
        self.layout = config.layout
        self.dim = self.layout.descriptor_size(config.input_size)
        self.dtype = np.dtype(np.float32)

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """``(h, w) uint8`` frame → ``(dim,) float32``, unit L2 norm."""
        image = resize_to(check_luma(frame), self.config.input_size)
        return _unit(hog_compute(image, self.layout, self.config.backend))
