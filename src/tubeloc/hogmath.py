"""HOG exactly as OpenCV 4's ``cv2.HOGDescriptor`` computes it (``fmpr.md`` §6, ``deep.md`` §1).

What OpenCV does (``HOGDescriptor::computeGradient``, ``HOGCache::init/getBlock/
normalizeBlockHistogram``, 4.x), and what :func:`hog_compute` reproduces:

1. *Gradients*: ``dx = I[x+1] − I[x−1]``, ``dy = I[y+1] − I[y−1]`` (the ``[−1, 0, 1]`` kernel) on
   the whole image, borders by ``BORDER_REFLECT_101`` (so ``dx = 0`` in the first and last column);
   no gamma correction (the 5-argument constructor's default). Magnitude and angle come from
   ``cv2.cartToPolar``: its angle is a 7th-order polynomial ``atan`` (≈ 0.01° from the true
   one), so we call the same primitive (``cv2.Sobel(ksize=1)`` gives exactly the same ``dx, dy``)
   rather than ``np.arctan2``.
2. *Orientation binning*, unsigned: ``t = angle · nbins/π − 0.5`` (``angle`` ∈ [0, 2π), so the
   bins fold modulo π); the vote ``mag · (1 − frac t)`` goes to bin ``floor t`` and
   ``mag · frac t`` to the next bin, both modulo ``nbins`` (bin ``k`` is centred at
   ``(k + 0.5) π / nbins``).
3. *Spatial interpolation inside a block*: pixel ``j`` of a block sits at cell coordinate
   ``(j + 0.5)/cell − 0.5`` and votes bilinearly into the two nearest cells *of that block*; a vote
   towards a cell outside the block is dropped (the outer half-cells give part of their weight
   away), which is why a block cannot be assembled from one global cell grid.
4. *Gaussian block window*: every vote is multiplied by
   ``exp(−((i − bh/2)² + (j − bw/2)²) / (2σ²))`` with ``σ = (bw + bh)/8`` and the pixel index
   ``i, j`` in the block (centre ``bh/2``, not ``(bh − 1)/2``: OpenCV's window is half a pixel
   off-centre).
5. *L2-Hys per block*: ``v ← min(v / (‖v‖ + 0.1 · len(v)), 0.2)``, then ``v ← v / (‖v‖ + 1e−3)``.
   Note the first epsilon is ``0.1 · len(v)`` (14.4 for a 144-long block), not a tiny constant.
6. *Order of ``compute()``*: windows row-major (``winStride`` defaults to the cell size), blocks
   of a window column-major (x outer, y inner), cells of a block column-major, then bins.

The numpy path is separable: per-pixel votes ``(nbins, h, w)`` are contracted with the
(Gaussian × bilinear) weights of the block's columns and then of its rows, for every block position
on a grid at once. Residual difference to OpenCV: float32 summation order only (max abs diff
≲ 3e−7 on 0..0.2 values, see the tests). Both backends return identical layouts.

Block vectors here (``(n_rows, n_cols, block_dim)`` grids) keep OpenCV's in-block order (cells
column-major, then bins), so ``cv2 compute().reshape(n_cols, n_rows, -1).transpose(1, 0, 2)`` equals
them.

This is a foundation module (numpy and OpenCV only): the HOG descriptors
(:mod:`tubeloc.describe.hog`), FMPR's builder and the network's training target
(:mod:`tubeloc.nn.hog_target`) all compute HOG here, so ``nn`` does not import ``describe``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from tubeloc.imageops import check_luma, resize_to

__all__ = [
    "CALC_LAYOUT",
    "FMPR_LAYOUT",
    "Backend",
    "FrameHog",
    "HogLayout",
    "block_grid",
    "calc_hog",
    "fmpr_hog",
    "hog_compute",
    "orientation_votes",
]

Backend = Literal["numpy", "opencv"]
_BACKENDS = ("numpy", "opencv")
_L2HYS_CLIP = 0.2  # OpenCV's default L2HysThreshold


@dataclass(frozen=True)
class HogLayout:
    """One ``cv2.HOGDescriptor`` geometry; sizes are ``(width, height)`` px as in OpenCV.

    Attributes:
        win_size: detection window.
        block_size: normalization block (a multiple of ``cell_size``).
        block_stride: block step inside a window (``win_size − block_size`` a multiple of it).
        cell_size: histogram cell.
        nbins: unsigned orientation bins over 0..180° (≥ 2).
        win_stride: window step over the image; ``None`` = ``cell_size`` (``compute()``'s default).
    """

    win_size: tuple[int, int]
    block_size: tuple[int, int]
    block_stride: tuple[int, int]
    cell_size: tuple[int, int]
    nbins: int
    win_stride: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        sizes = (self.win_size, self.block_size, self.block_stride, self.cell_size, self.stride)
        if any(len(s) != 2 or min(s) < 1 for s in sizes):
            raise ValueError(f"HOG sizes must be (width, height) pairs >= 1, got {self}")
        if self.nbins < 2:
            raise ValueError(f"nbins must be >= 2, got {self.nbins}")
        for axis in (0, 1):
            if self.block_size[axis] % self.cell_size[axis]:
                raise ValueError(
                    f"block {self.block_size} must be a multiple of the cell {self.cell_size}"
                )
            if self.block_size[axis] > self.win_size[axis] or (
                (self.win_size[axis] - self.block_size[axis]) % self.block_stride[axis]
            ):
                raise ValueError(
                    f"window {self.win_size} minus block {self.block_size} must be a "
                    f"non-negative multiple of the block stride {self.block_stride}"
                )

    @property
    def stride(self) -> tuple[int, int]:
        """The window stride in effect (``win_stride`` or the cell size)."""
        return self.win_stride if self.win_stride is not None else self.cell_size

    @property
    def block_dim(self) -> int:
        """Values per block: cells per block × ``nbins``."""
        cx = self.block_size[0] // self.cell_size[0]
        cy = self.block_size[1] // self.cell_size[1]
        return cx * cy * self.nbins

    @property
    def blocks_per_window(self) -> tuple[int, int]:
        """``(n_cols, n_rows)`` of blocks in one window."""
        return (
            (self.win_size[0] - self.block_size[0]) // self.block_stride[0] + 1,
            (self.win_size[1] - self.block_size[1]) // self.block_stride[1] + 1,
        )

    def windows(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """``(n_cols, n_rows)`` of windows ``compute()`` visits on a ``(width, height)`` image."""
        (w, h), (ww, wh), (sx, sy) = image_size, self.win_size, self.stride
        if w < ww or h < wh:
            return (0, 0)
        return ((w - ww) // sx + 1, (h - wh) // sy + 1)

    def descriptor_size(self, image_size: tuple[int, int]) -> int:
        """Length of ``compute()``'s output on an image of ``(width, height)``."""
        nwx, nwy = self.windows(image_size)
        nbx, nby = self.blocks_per_window
        return nwx * nwy * nbx * nby * self.block_dim


#: FMPR's layout (``fmpr.md`` §6, source table 3.1): the 640 × 480 Y channel as one window of
#: 20 × 15 non-overlapping 32 × 32 blocks of 4 × 4 cells of 8 × 8 px, 9 bins → 144 per block.
FMPR_LAYOUT = HogLayout((640, 480), (32, 32), (32, 32), (8, 8), 9)
#: CALC's training target (``deep.md`` §1): windows 16 × 32 at the default stride (8, 8) over the
#: 160 × 120 image, two 16 × 16 blocks of 2 × 2 cells each, 2 bins → 19 · 12 · 16 = 3 648 values.
CALC_LAYOUT = HogLayout((16, 32), (16, 16), (16, 16), (8, 8), 2)


def _check_backend(backend: str) -> None:
    if backend not in _BACKENDS:
        raise ValueError(f"unknown HOG backend {backend!r} (valid: {', '.join(_BACKENDS)})")


@functools.lru_cache(maxsize=16)
def _opencv_hog(
    win: tuple[int, int],
    block: tuple[int, int],
    stride: tuple[int, int],
    cell: tuple[int, int],
    nbins: int,
) -> cv2.HOGDescriptor:
    return cv2.HOGDescriptor(win, block, stride, cell, nbins)


# ---- the numpy path -------------------------------------------------------------------------


@dataclass(frozen=True)
class _PixelVotes:
    """Each pixel's two orientation votes (module docstring, steps 1–2), flattened row-major."""

    shape: tuple[int, int]
    nbins: int
    magnitude: np.ndarray  # (h, w) float32
    bin0: np.ndarray  # (h*w,) intp, the lower bin; the upper one is bin0 + 1 modulo nbins
    bin1: np.ndarray  # (h*w,) intp
    weight0: np.ndarray  # (h*w,) float32, magnitude * (1 - frac)
    weight1: np.ndarray  # (h*w,) float32, magnitude * frac

    def dense(self) -> np.ndarray:
        """``(nbins, h, w) float32`` vote planes."""
        n = self.bin0.size
        pixel = np.arange(n)
        votes = np.zeros(self.nbins * n, np.float32)
        votes[self.bin0 * n + pixel] = self.weight0
        votes[self.bin1 * n + pixel] = self.weight1
        return votes.reshape(self.nbins, *self.shape)

    def cell_sums(self, cell: tuple[int, int]) -> np.ndarray:
        """``(n_cell_rows, n_cell_cols, nbins) float32``: votes summed into each pixel's cell."""
        (h, w), (cw, ch) = self.shape, cell
        ncr, ncc = h // ch, w // cw
        key = _cell_keys(self.shape, cell) * self.nbins
        size = ncr * ncc * self.nbins + 1  # the last slot takes the pixels outside whole cells
        key0 = np.minimum(key + self.bin0, size - 1)
        key1 = np.minimum(key + self.bin1, size - 1)
        sums = np.bincount(key0, self.weight0, size) + np.bincount(key1, self.weight1, size)
        return sums[:-1].reshape(ncr, ncc, self.nbins).astype(np.float32)


def _pixel_votes(image: np.ndarray, nbins: int) -> _PixelVotes:
    if nbins < 2:
        raise ValueError(f"nbins must be >= 2, got {nbins}")
    dx = cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1, borderType=cv2.BORDER_REFLECT_101)
    dy = cv2.Sobel(image, cv2.CV_32F, 0, 1, ksize=1, borderType=cv2.BORDER_REFLECT_101)
    magnitude, angle = cv2.cartToPolar(dx, dy)
    t = angle * np.float32(nbins / math.pi) - np.float32(0.5)  # float32 as OpenCV
    low = np.floor(t)
    frac = t - low  # exact, as OpenCV's `angle -= hidx`
    # floor t is in -1 .. 2*nbins - 1 (the angle spans a full turn): a table folds it onto the
    # unsigned bins (faster than integer modulo on every pixel).
    index = (low + np.float32(1.0)).astype(np.intp).ravel()
    fold = np.arange(-1, 2 * nbins + 1) % nbins
    return _PixelVotes(
        shape=image.shape,
        nbins=nbins,
        magnitude=magnitude,
        bin0=np.take(fold, index),
        bin1=np.take(fold, index + 1),
        weight0=(magnitude * (np.float32(1.0) - frac)).ravel(),
        weight1=(magnitude * frac).ravel(),
    )


@functools.lru_cache(maxsize=8)
def _cell_keys(shape: tuple[int, int], cell: tuple[int, int]) -> np.ndarray:
    """``(h*w,)`` cell index of every pixel; pixels outside whole cells get a too-large index."""
    (h, w), (cw, ch) = shape, cell
    ncr, ncc = h // ch, w // cw
    rows = np.arange(h) // ch
    cols = np.arange(w) // cw
    keys = rows[:, None] * ncc + cols[None, :]
    keys[(rows >= ncr)[:, None] | (cols >= ncc)[None, :]] = ncr * ncc
    keys = keys.ravel()
    keys.setflags(write=False)
    return keys


def orientation_votes(image: np.ndarray, nbins: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel orientation votes as OpenCV's HOG casts them (module docstring, steps 1–2).

    Args:
        image: ``(h, w) uint8`` luma.
        nbins: unsigned orientation bins (≥ 2).

    Returns:
        ``votes (nbins, h, w) float32`` — each pixel's magnitude split between its two nearest
        bins (sum over bins = magnitude up to rounding) — and ``magnitude (h, w) float32``.
    """
    check_luma(image, "image")
    pixels = _pixel_votes(image, nbins)
    return pixels.dense(), pixels.magnitude


@functools.lru_cache(maxsize=32)
def _axis_weights(block: int, cell: int, sigma: float) -> np.ndarray:
    """``(block, n_cells)`` Gaussian × bilinear weight of block pixel ``j`` for each block cell."""
    n_cells = block // cell
    j = np.arange(block)
    pos = (j.astype(np.float32) + np.float32(0.5)) / np.float32(cell) - np.float32(0.5)
    c0 = np.floor(pos).astype(np.intp)
    frac = pos - c0
    weights = np.zeros((block, n_cells), np.float32)
    inside0 = c0 >= 0
    inside1 = c0 + 1 < n_cells
    weights[j[inside0], c0[inside0]] = (np.float32(1.0) - frac)[inside0]
    weights[j[inside1], c0[inside1] + 1] = frac[inside1]
    scale = np.float32(1.0) / (np.float32(sigma) * np.float32(sigma) * np.float32(2.0))
    gauss = np.exp(-((j.astype(np.float32) - np.float32(block * 0.5)) ** 2) * scale)
    weights *= gauss.astype(np.float32)[:, None]
    weights.setflags(write=False)
    return weights


def _l2hys(blocks: np.ndarray) -> np.ndarray:
    """OpenCV's L2-Hys over the last axis (module docstring, step 5), in place on float32."""
    size = blocks.shape[-1]
    norm = np.sqrt(np.einsum("...k,...k->...", blocks, blocks))[..., None]
    blocks *= np.float32(1.0) / (norm + np.float32(size * 0.1))
    np.minimum(blocks, np.float32(_L2HYS_CLIP), out=blocks)
    norm = np.sqrt(np.einsum("...k,...k->...", blocks, blocks))[..., None]
    blocks *= np.float32(1.0) / (norm + np.float32(1e-3))
    return blocks


def _blocks_from_votes(
    votes: np.ndarray,
    block: tuple[int, int],
    cell: tuple[int, int],
    step: tuple[int, int],
    n_pos: tuple[int, int],
) -> np.ndarray:
    """L2-Hys block vectors at positions ``(step · k)`` for ``k < n_pos`` (width, height order).

    Returns ``(n_rows, n_cols, block_dim) float32`` with OpenCV's in-block order.
    """
    nbins = votes.shape[0]
    (bw, bh), (cw, ch), (sx, sy), (npx, npy) = block, cell, step, n_pos
    ncx, ncy = bw // cw, bh // ch
    sigma = (bw + bh) / 8.0  # OpenCV's default winSigma
    weights_x = _axis_weights(bw, cw, sigma)
    weights_y = _axis_weights(bh, ch, sigma)
    # A block is split into tiles of the gcd of its size and the step, so that every block
    # position is a whole number of tiles and the contractions are reshapes, not gathers. Axes
    # are ordered so that the shifted sums run over long contiguous rows (numpy's per-call cost
    # dominates on short inner axes).
    tx, ty = math.gcd(bw, sx), math.gcd(bh, sy)
    ntx, nty, kx, ky = bw // tx, bh // ty, sx // tx, sy // ty
    used_w, used_h = (npx - 1) * sx + bw, (npy - 1) * sy + bh
    v = votes[:, :used_h, :used_w].reshape(nbins, used_h, used_w // tx, tx).swapaxes(2, 3)
    # columns: weights (tile-in-block t, cell column c) x tile pixel, for every tile column X
    wx = weights_x.reshape(ntx, tx, ncx).transpose(0, 2, 1).reshape(ntx * ncx, tx)
    q = np.matmul(wx, v).reshape(nbins, used_h, ntx, ncx, used_w // tx)
    span_x = (npx - 1) * kx + 1
    cols = q[:, :, 0, :, 0:span_x:kx].copy()
    for t in range(1, ntx):
        cols += q[:, :, t, :, t : t + span_x : kx]
    # rows: (nbins, tile row Y, tile pixel i, cell column c x block column p)
    cols = cols.reshape(nbins, used_h // ty, ty, ncx * npx)
    wy = weights_y.reshape(nty, ty, ncy).transpose(0, 2, 1).reshape(nty * ncy, ty)
    r = np.matmul(wy, cols).reshape(nbins, used_h // ty, nty, ncy * ncx * npx)
    span_y = (npy - 1) * ky + 1
    hist = r[:, 0:span_y:ky, 0].copy()
    for t in range(1, nty):
        hist += r[:, t : t + span_y : ky, t]
    # (bin, block row, cell row, cell col, block col) -> (block row, block col, cell col, cell
    # row, bin): OpenCV's in-block order.
    hist = hist.reshape(nbins, npy, ncy, ncx, npx).transpose(1, 4, 3, 2, 0)
    blocks = np.ascontiguousarray(hist).reshape(npy, npx, -1)
    return _l2hys(blocks)


def _grid_positions(
    image: np.ndarray, block: tuple[int, int], step: tuple[int, int]
) -> tuple[int, int]:
    h, w = image.shape
    if w < block[0] or h < block[1]:
        raise ValueError(f"image {w}x{h} is smaller than the HOG block {block[0]}x{block[1]}")
    return ((w - block[0]) // step[0] + 1, (h - block[1]) // step[1] + 1)


def block_grid(
    image: np.ndarray,
    block_size: tuple[int, int] = (32, 32),
    cell_size: tuple[int, int] = (8, 8),
    nbins: int = 9,
    step: tuple[int, int] = (8, 8),
    backend: Backend = "opencv",
) -> np.ndarray:
    """L2-Hys HOG blocks at every position ``(step · k)`` (gradients of the whole image).

    With the FMPR defaults and ``step = cell = (8, 8)`` this is the block at every whole-cell
    offset — what the ±2-cell global search of eq. 3.11–3.16 compares: the block whose top-left
    cell is ``(cell_row, cell_col)`` is ``grid[cell_row, cell_col]``, so the tiling block
    ``(r, c)`` of :func:`fmpr_hog` shifted by ``(Δr, Δc)`` cells is ``grid[4r + Δr, 4c + Δc]``
    (a ``(57, 77, 144)`` grid on 640 × 480). ``step = (4, 4)`` gives the 4 px feature shifts of
    §6. Each block is normalized on its own (L2-Hys over its 4 × 4 cells, exactly as OpenCV): the
    Gaussian window and the dropped out-of-block votes depend on where the block is, so blocks
    are computed per position, not assembled from a shared cell grid.

    Args:
        image: ``(h, w) uint8`` luma.
        block_size, cell_size: ``(width, height)`` px; the block a multiple of the cell.
        nbins: unsigned orientation bins.
        step: ``(x, y)`` px between block positions.
        backend: ``"opencv"`` (one ``cv2.HOGDescriptor`` window at (0, 0) whose block stride is
            ``step``; the default, 1.3x faster at the cell step, on par at 4 px) or ``"numpy"``;
            identical results up to float rounding.

    Returns:
        ``(n_rows, n_cols, block_dim) float32``, ``n_rows = (h − bh) // step_y + 1`` (likewise
        columns), in-block order as OpenCV (cells column-major, then bins).

    Raises:
        ValueError: on a bad image, an image smaller than one block, or an invalid layout.
    """
    check_luma(image, "image")
    _check_backend(backend)
    layout = HogLayout(block_size, block_size, step, cell_size, nbins)  # validates the sizes
    npx, npy = _grid_positions(image, block_size, step)
    if backend == "opencv":
        covered = ((npx - 1) * step[0] + block_size[0], (npy - 1) * step[1] + block_size[1])
        hog = _opencv_hog(covered, block_size, step, cell_size, nbins)
        out = np.asarray(hog.compute(image, step, (0, 0), ((0, 0),)), np.float32)
        return out.reshape(npx, npy, layout.block_dim).transpose(1, 0, 2).copy()
    votes = _pixel_votes(image, nbins).dense()
    return _blocks_from_votes(votes, block_size, cell_size, step, (npx, npy))


def hog_compute(image: np.ndarray, layout: HogLayout, backend: Backend = "opencv") -> np.ndarray:
    """``cv2.HOGDescriptor(*layout).compute(image)`` (no padding), values and order alike.

    Args:
        image: ``(h, w) uint8`` luma, at least ``layout.win_size``.
        layout: the geometry.
        backend: ``"opencv"`` (default; faster by measurement: 4x on the FMPR layout, 1.3x on
            CALC's) or ``"numpy"`` (module docstring).

    Returns:
        ``(layout.descriptor_size((w, h)),) float32``.

    Raises:
        ValueError: on a bad image or one smaller than the window.
    """
    check_luma(image, "image")
    _check_backend(backend)
    h, w = image.shape
    if w < layout.win_size[0] or h < layout.win_size[1]:
        raise ValueError(
            f"image {w}x{h} is smaller than the HOG window {layout.win_size[0]}x"
            f"{layout.win_size[1]}"
        )
    if backend == "opencv":
        hog = _opencv_hog(
            layout.win_size,
            layout.block_size,
            layout.block_stride,
            layout.cell_size,
            layout.nbins,
        )
        return np.asarray(hog.compute(image, layout.stride, (0, 0)), np.float32).ravel()
    (sx, sy), (bsx, bsy) = layout.stride, layout.block_stride
    nwx, nwy = layout.windows((w, h))
    nbx, nby = layout.blocks_per_window
    # Every block position is a multiple of the gcd of window and block strides (OpenCV's
    # cacheStride): compute that grid once, then gather the windows' blocks.
    # (With a single window along an axis only its own block stride matters.)
    gx = math.gcd(sx, bsx) if nwx > 1 else bsx
    gy = math.gcd(sy, bsy) if nwy > 1 else bsy
    npx = ((nwx - 1) * sx + (nbx - 1) * bsx) // gx + 1
    npy = ((nwy - 1) * sy + (nby - 1) * bsy) // gy + 1
    votes = _pixel_votes(image, layout.nbins).dense()
    grid = _blocks_from_votes(votes, layout.block_size, layout.cell_size, (gx, gy), (npx, npy))
    rows = np.arange(nwy)[:, None, None, None] * sy + np.arange(nby)[None, None, None, :] * bsy
    cols = np.arange(nwx)[None, :, None, None] * sx + np.arange(nbx)[None, None, :, None] * bsx
    # (window row, window col, block col, block row): windows row-major, blocks column-major.
    return grid[rows // gy, cols // gx].ravel()


# ---- FMPR's per-frame HOG -------------------------------------------------------------------


@dataclass(frozen=True)
class FrameHog:
    """FMPR's HOG of one working-resolution frame (``fmpr.md`` §6), 640 × 480 shapes shown.

    Attributes:
        blocks: ``(15, 20, 144) float32`` L2-Hys vectors of the non-overlapping 32 × 32 blocks
            (= OpenCV's ``FMPR_LAYOUT`` output; in-block order cells column-major, then bins).
        cells: ``(60, 80, 9) float32`` raw per-cell votes: every pixel's orientation-interpolated,
            magnitude-weighted vote summed into its own 8 × 8 cell only (no spatial interpolation,
            no Gaussian, no normalization). Any 4 × 4-cell block's statistics at any cell offset
            are sums of these.
        block_magnitude: ``(15, 20) float32`` ``M_b`` of eq. 3.10, the mean gradient magnitude
            over the block's 1 024 pixels.
        bin_shares: ``(15, 20, 9) float32`` ``p_{bi,b}`` of eq. 3.9, the share of the block's
            votes in each bin (rows sum to 1; a block without gradient gets the uniform 1/9,
            i.e. ``Var(D_b) = 0``).
    """

    blocks: np.ndarray
    cells: np.ndarray
    block_magnitude: np.ndarray
    bin_shares: np.ndarray

    def roi(self, margin: int = 1) -> np.ndarray:
        """The region-of-interest blocks without ``margin`` outer rings: ``(13, 18, 144)`` at 1."""
        if margin == 0:
            return self.blocks
        return self.blocks[margin:-margin, margin:-margin]


def _tiled_blocks(
    image: np.ndarray, block: tuple[int, int], cell: tuple[int, int], nbins: int, backend: Backend
) -> tuple[np.ndarray, _PixelVotes | None]:
    """Non-overlapping blocks ``(n_rows, n_cols, block_dim)``, plus the pixel votes when numpy."""
    if backend == "opencv":
        return block_grid(image, block, cell, nbins, block, "opencv"), None
    HogLayout(block, block, block, cell, nbins)  # validates the sizes
    npx, npy = _grid_positions(image, block, block)
    pixels = _pixel_votes(image, nbins)
    return _blocks_from_votes(pixels.dense(), block, cell, block, (npx, npy)), pixels


def fmpr_hog(
    image: np.ndarray,
    block_size: tuple[int, int] = (32, 32),
    cell_size: tuple[int, int] = (8, 8),
    nbins: int = 9,
    backend: Backend = "opencv",
) -> FrameHog:
    """Block vectors and the local-effectiveness statistics of one frame (eq. 3.9–3.10).

    Blocks tile the image from its top-left corner without overlap (a remainder narrower than a
    block is left out); gradients are taken on the whole image. On a 640 × 480 frame
    ``blocks`` equals ``hog_compute(image, FMPR_LAYOUT)`` rearranged to ``(15, 20, 144)``.

    Args:
        image: ``(h, w) uint8`` luma at working resolution.
        block_size, cell_size, nbins: the layout (FMPR: 32 × 32, 8 × 8, 9).
        backend: for ``blocks`` (default ``"opencv"``, the faster by measurement); the
            statistics always come from the numpy per-pixel votes (``bincount`` into cells).

    Returns:
        :class:`FrameHog`.
    """
    check_luma(image, "image")
    _check_backend(backend)
    blocks, pixels = _tiled_blocks(image, block_size, cell_size, nbins, backend)
    if pixels is None:
        pixels = _pixel_votes(image, nbins)
    n_rows, n_cols = blocks.shape[:2]
    (bw, bh), (cw, ch) = block_size, cell_size
    cells = pixels.cell_sums(cell_size)
    used = pixels.magnitude[: n_rows * bh, : n_cols * bw].reshape(n_rows, bh, n_cols, bw)
    block_magnitude = used.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
    cpr, cpc = bh // ch, bw // cw  # cells per block row / column
    per_bin = cells[: n_rows * cpr, : n_cols * cpc].reshape(n_rows, cpr, n_cols, cpc, nbins)
    per_bin = per_bin.sum(axis=(1, 3), dtype=np.float64)
    total = per_bin.sum(axis=-1, keepdims=True)
    shares = np.divide(per_bin, total, out=np.full_like(per_bin, 1.0 / nbins), where=total > 0)
    return FrameHog(blocks, cells, block_magnitude, shares.astype(np.float32))


def calc_hog(
    frame: np.ndarray, backend: Backend = "opencv", size: tuple[int, int] = (160, 120)
) -> np.ndarray:
    """CALC's HOG target of one frame (``deep.md`` §1): ``(3648,) float32``, not renormalized.

    The frame is resized to ``size = (160, 120)`` (``INTER_AREA`` when shrinking) and described
    with :data:`CALC_LAYOUT`; values in 0..1 as ``cv2.HOGDescriptor.compute`` returns them (the
    decoder's sigmoid target).
    """
    check_luma(frame)
    return hog_compute(resize_to(frame, size), CALC_LAYOUT, backend)
