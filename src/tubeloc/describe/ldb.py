"""Global LDB: a binary whole-image descriptor for ABLE-M (``baselines.md``, ABLE-M step 2).

Local Difference Binary (Yang & Cheng, ISMAR 2012), used as a *global* descriptor of the whole
frame by ABLE (Arroyo et al., IROS 2014; ABLE-M, ICRA 2015; OpenABLE, ITSC 2016):

1. luma frame resized to ``size × size`` (64 × 64);
2. for each grid ``c`` in ``grids`` (2, 3, 4, 5), split the image into ``c × c`` cells
   (row-major; cell edges at ``round(k · size / c)``) and compute per cell the mean intensity,
   the mean x-gradient and the mean y-gradient (3 × 3 Sobel divided by 8, i.e. grey levels per
   pixel), all from integral images;
3. for every pair of cells ``a < b`` of the same grid and each of the three values, one bit
   ``f(a) > f(b)`` (ties give 0).

Bit count: ``Σ_c 3 · C(c², 2)``; for ``grids = (2, 3, 4, 5)``: ``3 · (6 + 36 + 120 + 300) =
1386`` bits. Bit order: grid by grid, within a grid the pairs in ``itertools.combinations``
order, within a pair intensity, x-gradient, y-gradient. ``n_bits`` optionally keeps a fixed,
seeded subset of them (as LDB does to shorten the code). Bits are packed with ``np.packbits``
(``dim = ceil(bits / 8)`` bytes; the zero padding bits never differ, so they only rescale the
normalized Hamming distance by ``bits / (8 · dim)``, e.g. 1386 / 1392). Metric ``"hamming"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from math import comb

import cv2
import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.describe.sad import as_luma


@dataclass(frozen=True)
class LdbConfig:
    """Settings of the ``ldb`` descriptor (defaults: ABLE-M / OpenABLE unless noted)."""

    # Side of the square thumbnail, px (ABLE-M: 64 x 64).
    size: int = 64
    # Grid sizes c (c x c cells each), ABLE-M / LDB multi-resolution grids.
    grids: tuple[int, ...] = (2, 3, 4, 5)
    # Keep a seeded random subset of this many bits (None = all; LDB's own codes use 256).
    n_bits: int | None = None
    # Seed of the bit subset (only with n_bits).
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.grids or min(self.grids) < 2 or max(self.grids) > self.size:
            raise ValueError(f"grids must be integers in 2..{self.size}, got {self.grids}")
        total = ldb_bit_count(self.grids)
        if self.n_bits is not None and not 1 <= self.n_bits <= total:
            raise ValueError(
                f"n_bits must be in 1..{total} for grids {self.grids}, got {self.n_bits}"
            )


def ldb_bit_count(grids: tuple[int, ...] | list[int]) -> int:
    """Number of LDB bits before subset selection: ``Σ_c 3 · C(c², 2)``."""
    return sum(3 * comb(c * c, 2) for c in grids)


@DESCRIPTORS.register("ldb", config=LdbConfig)
class LdbDescriptor(DescriptorBase):
    """Global LDB binary code of the whole frame (intensity and gradient cell comparisons).

    ``dim = ceil(n_bits / 8)`` bytes, ``uint8``. Cost per frame: one resize, two Sobel filters
    and three integral images of ``size²`` pixels, then O(bits) vectorized comparisons.
    """

    metric = "hamming"

    def __init__(self, config: LdbConfig | None = None) -> None:
        super().__init__(config or LdbConfig())
        cfg = self.config
        self.n_total_bits = ldb_bit_count(cfg.grids)
        # Per grid: cell box corners in the integral image and the (a, b) pair indices into
        # the concatenated cell list.
        tops, bottoms, lefts, rights, first, second = [], [], [], [], [], []
        offset = 0
        for c in cfg.grids:
            edges = np.rint(np.arange(c + 1) * cfg.size / c).astype(np.int64)
            row, col = np.divmod(np.arange(c * c), c)
            tops.append(edges[row])
            bottoms.append(edges[row + 1])
            lefts.append(edges[col])
            rights.append(edges[col + 1])
            pairs = np.array(list(combinations(range(c * c), 2)), np.int64)
            first.append(pairs[:, 0] + offset)
            second.append(pairs[:, 1] + offset)
            offset += c * c
        self._top, self._bottom = np.concatenate(tops), np.concatenate(bottoms)
        self._left, self._right = np.concatenate(lefts), np.concatenate(rights)
        self._area = ((self._bottom - self._top) * (self._right - self._left)).astype(np.float64)
        self._first, self._second = np.concatenate(first), np.concatenate(second)
        if cfg.n_bits is None:
            self._keep: np.ndarray | None = None
            n_bits = self.n_total_bits
        else:
            rng = np.random.default_rng(cfg.seed)
            self._keep = np.sort(rng.choice(self.n_total_bits, cfg.n_bits, replace=False))
            n_bits = cfg.n_bits
        self.n_bits = n_bits
        self.dim = -(-n_bits // 8)
        self.dtype = np.dtype(np.uint8)

    def cell_features(self, frame: np.ndarray) -> np.ndarray:
        """``(n_cells, 3) float64`` per-cell mean intensity, x-gradient, y-gradient."""
        size = self.config.size
        img = cv2.resize(as_luma(frame), (size, size), interpolation=cv2.INTER_AREA)
        img = img.astype(np.float32)
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
        planes = cv2.merge([img, gx, gy])
        integral = cv2.integral(planes, sdepth=cv2.CV_64F)  # (size+1, size+1, 3)
        t, b, left, r = self._top, self._bottom, self._left, self._right
        sums = integral[b, r] - integral[t, r] - integral[b, left] + integral[t, left]
        return sums / self._area[:, None]

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """``(dim,) uint8`` packed bits of one frame."""
        feats = self.cell_features(frame)
        bits = (feats[self._first] > feats[self._second]).reshape(-1)  # pair-major, 3 per pair
        if self._keep is not None:
            bits = bits[self._keep]
        return np.packbits(bits)
