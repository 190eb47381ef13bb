"""FMPR key-frame analysis with HOG feature patches (``fmpr.md`` §6, eq. 3.9–3.16).

Local effectiveness (eq. 3.9–3.10) uses the key frame's own HOG statistics
(:func:`tubeloc.describe.hog.fmpr_hog`: ``M_b`` and the bin shares ``p_{bi,b}``). Global
effectiveness (eq. 3.11–3.16) compares every region-of-interest block of a key frame with the
block at the same place, shifted by up to ±2 cells, in every other frame of the route — the
heavy step of offline learning. It runs on a compact per-frame form kept from the single
decoding pass, the *cell grid*:

* :func:`cell_histograms`: per 8 × 8 cell, the 9-bin orientation histogram of OpenCV's HOG votes
  (``cv2.HOGDescriptor.computeGradient``: each pixel's magnitude split between its two nearest
  unsigned bins), every pixel voting into its own cell only — ``(60, 80, 9)`` at 640 × 480,
  86 KB per frame in float16.
* :func:`cell_blocks`: a 4 × 4-cell block at any cell offset is the concatenation of its 16 cell
  histograms (cells row-major, then bins), L2-Hys normalized as OpenCV does (``v / (‖v‖ +
  0.1·144)``, clip at 0.2, renormalize) and then scaled to exactly unit length, so a dot product
  is the cosine similarity of eq. 3.11.

*This is our block construction for the statistic, not OpenCV's block.* OpenCV weights every
vote by a Gaussian window over the block (σ = 8 px) and splits it bilinearly between the four
nearest cells of the block (dropping the parts that fall outside), so its blocks cannot be
assembled from one shared cell grid. Without those two steps, blocks at all 25 search positions
of every frame come from one array by slicing, and the whole statistic is a few batched matrix
products. The key frame's blocks are built the same way, so the two sides of every comparison
match; the stored patch vectors used online (:func:`tubeloc.route.fmpr.model.patch_vector`) are
OpenCV's exact HOG.

The rest: :class:`GlobalStatistic` (eq. 3.11–3.14, streamed over frame batches),
:func:`global_effectiveness` (eq. 3.15–3.16), :func:`mixed_effectiveness`,
:func:`cut_effective` (``T_cut-off``), :func:`group_patches` (4-connected components) and
:func:`shifted_patch_vectors` (the 169 offline shifts).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from tubeloc.describe.lowres import check_luma
from tubeloc.route.fmpr.keyframes import theta
from tubeloc.route.fmpr.model import BLOCK, CELL, NBINS, patch_shifts, patch_vector

__all__ = [
    "CellHistogrammer",
    "GlobalStatistic",
    "bottom_weights",
    "cell_blocks",
    "cell_histograms",
    "cut_effective",
    "global_effectiveness",
    "group_patches",
    "local_effectiveness",
    "mixed_effectiveness",
    "roi_mask",
    "search_positions",
    "shifted_patch_vectors",
    "tau_from_distances",
]

CELLS_PER_BLOCK = BLOCK // CELL  # 4
_L2HYS_CLIP = np.float32(0.2)  # OpenCV's L2HysThreshold


# ---- the block grid -------------------------------------------------------------------------


def roi_mask(grid: tuple[int, int], margin: int = 1) -> np.ndarray:
    """``(rows, cols) bool``: the region of interest, the block grid without ``margin`` outer
    rings (§6: 18 × 13 = 234 of 20 × 15 blocks at margin 1)."""
    rows, cols = grid
    if margin < 0 or min(rows, cols) <= 2 * margin:
        raise ValueError(f"margin {margin} leaves no block of a {cols}x{rows} grid")
    mask = np.zeros(grid, bool)
    mask[margin : rows - margin, margin : cols - margin] = True
    return mask


def bottom_weights(grid: tuple[int, int], top: float, bottom: float, margin: int = 1) -> np.ndarray:
    """``w_b`` of eq. 3.10: a weight growing linearly from ``top`` (first RoI row) to ``bottom``
    (last RoI row), equal along a row; rows outside the RoI get the nearest RoI row's weight.

    The source only says the weight grows towards the bottom rows (closer to the camera, less
    often occluded); the linear ramp and its end values are our choice.

    Returns:
        ``(rows, cols) float64``.
    """
    rows, cols = grid
    first, last = margin, rows - 1 - margin
    if last < first:
        raise ValueError(f"margin {margin} leaves no block row of a {rows}-row grid")
    t = (np.clip(np.arange(rows), first, last) - first) / max(last - first, 1)
    return np.repeat((top + (bottom - top) * t)[:, None], cols, axis=1)


def cell_histograms(frame: np.ndarray) -> np.ndarray:
    """Raw 9-bin orientation histogram of every 8 × 8 cell (the cell grid, module docstring).

    Gradients, magnitudes and the two bins of every pixel's vote are OpenCV's
    (``HOGDescriptor.computeGradient``: ``[−1, 0, 1]`` kernels, unsigned orientation, linear
    interpolation between the two nearest bin centres); every pixel votes into its own cell only.
    Equal, up to float rounding, to :attr:`tubeloc.describe.hog.FrameHog.cells`. For many frames
    use one :class:`CellHistogrammer` (reused buffers: ~2x faster).

    Args:
        frame: ``(h, w) uint8`` luma at working resolution.

    Returns:
        ``(h // 8, w // 8, 9) float32`` vote sums (pixels beyond whole cells are left out).
    """
    return CellHistogrammer()(frame)


class CellHistogrammer:
    """:func:`cell_histograms` with buffers kept between calls (one instance per thread).

    Fresh multi-megabyte temporaries on every frame cost more than the arithmetic (page faults):
    reusing them brings a 640 × 480 frame from ~9 to ~4 ms here.
    """

    def __init__(self) -> None:
        self._shape: tuple[int, int] | None = None

    def _allocate(self, shape: tuple[int, int]) -> None:
        h, w = shape
        self._rows, self._cols = h // CELL, w // CELL
        if self._rows == 0 or self._cols == 0:
            raise ValueError(f"frame {w}x{h} is smaller than one {CELL}x{CELL} cell")
        self._grad = np.empty((h, w, 2), np.float32)
        self._bins = np.empty((h, w, 2), np.uint8)
        used = (self._rows * CELL, self._cols * CELL)
        self._key = np.empty(used, np.intp)
        self._weight = np.empty(used, np.float64)
        self._shape = shape

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """``(h, w) uint8`` → ``(h // 8, w // 8, 9) float32`` (see :func:`cell_histograms`)."""
        check_luma(frame)
        if frame.shape != self._shape:
            self._allocate(frame.shape)
        grad, bins = _gradient_hog().computeGradient(frame, self._grad, self._bins)
        h, w = self._key.shape
        # OpenCV's second bin is always the next one (modulo nbins): one key array serves both
        # votes; the second vote's histogram is rolled by one bin.
        np.add(_cell_index(self._rows, self._cols), bins[:h, :w, 0], out=self._key)
        key = self._key.ravel()
        size = self._rows * self._cols * NBINS
        self._weight[...] = grad[:h, :w, 0]
        hist = np.bincount(key, self._weight.ravel(), size).reshape(-1, NBINS)
        self._weight[...] = grad[:h, :w, 1]
        second = np.bincount(key, self._weight.ravel(), size).reshape(-1, NBINS)
        hist[:, 1:] += second[:, :-1]
        hist[:, 0] += second[:, -1]
        return hist.reshape(self._rows, self._cols, NBINS).astype(np.float32)


@functools.lru_cache(maxsize=1)
def _gradient_hog() -> cv2.HOGDescriptor:
    # Only computeGradient is used; it works on any image size. 5-argument constructor: no gamma
    # correction, unsigned gradients, as tubeloc.describe.hog.
    return cv2.HOGDescriptor((BLOCK, BLOCK), (BLOCK, BLOCK), (BLOCK, BLOCK), (CELL, CELL), NBINS)


@functools.lru_cache(maxsize=4)
def _cell_index(n_rows: int, n_cols: int) -> np.ndarray:
    """``(n_rows·8, n_cols·8) intp``: ``NBINS ×`` the cell number of every pixel."""
    rows = np.arange(n_rows * CELL) // CELL
    cols = np.arange(n_cols * CELL) // CELL
    index = (rows[:, None] * n_cols + cols[None, :]) * NBINS
    index.setflags(write=False)
    return index


def search_positions(
    grid: tuple[int, int], margin: int = 1, search: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Top-left cells of every RoI block at every shift of the ±``search``-cell window (§6).

    Block ``(r, c)`` of the tiling starts at cell ``(4r, 4c)``; shifted by ``(Δr, Δc)`` cells it
    starts at ``(4r + Δr, 4c + Δc)``. Shifts are row-major over ``Δr`` then ``Δc``; the zero shift
    is the middle one (index ``n_shift // 2``).

    Returns:
        ``blocks (n_block, 2) int64`` RoI block coordinates (row-major) and ``cells (n_block,
        n_shift, 2) int64`` top-left cells (``n_shift = (2·search + 1)²``, 25 at ±2).

    Raises:
        ValueError: when a shifted RoI block would leave the frame (margin too small for the
            search).
    """
    if search < 0:
        raise ValueError(f"search must be >= 0 cells, got {search}")
    mask = roi_mask(grid, margin)
    blocks = np.argwhere(mask).astype(np.int64)
    offsets = np.arange(-search, search + 1)
    shifts = np.stack(np.meshgrid(offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 2)
    cells = CELLS_PER_BLOCK * blocks[:, None, :] + shifts[None, :, :]
    rows, cols = grid
    if (
        cells.min() < 0
        or (cells[..., 0].max() + CELLS_PER_BLOCK > rows * CELLS_PER_BLOCK)
        or (cells[..., 1].max() + CELLS_PER_BLOCK > cols * CELLS_PER_BLOCK)
    ):
        raise ValueError(f"a ±{search}-cell search leaves the frame at RoI margin {margin}")
    return blocks, cells


def cell_blocks(cells: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Unit-length 144-long blocks of 4 × 4 cells at the given top-left cells (module docstring).

    Args:
        cells: ``(n_cell_rows, n_cell_cols, 9)`` one frame's cell grid, or ``(n_frames,
            n_cell_rows, n_cell_cols, 9)`` for many.
        positions: ``(..., 2) int`` top-left cells ``(row, col)``.

    Returns:
        ``(*positions.shape[:-1], 144) float32`` for one frame, ``(*positions.shape[:-1],
        n_frames, 144)`` for many (frame axis after the positions, ready for batched matmul).
        A block without any vote is the zero vector.
    """
    x = np.asarray(cells, np.float32)
    single = x.ndim == 3
    if single:
        x = x[None]
    if x.ndim != 4:
        raise ValueError(
            f"cells must be (rows, cols, bins) or (n, rows, cols, bins), got {x.shape}"
        )
    pos = np.asarray(positions, np.intp)
    k = CELLS_PER_BLOCK
    # (rows - 3, cols - 3, n_frames, 4, 4, bins) view: every block at every cell offset. Fancy
    # indexing keeps the memory order of the trailing axes, so with bins innermost the gathered
    # copy is C-contiguous and the reshape below is free.
    windows = np.lib.stride_tricks.sliding_window_view(x.transpose(1, 2, 0, 3), (k, k), (0, 1))
    windows = windows.transpose(0, 1, 2, 4, 5, 3)
    out = windows[pos[..., 0], pos[..., 1]].reshape(*pos.shape[:-1], x.shape[0], -1)
    out = _l2hys_unit(out)
    return out[..., 0, :] if single else out


def _l2hys_unit(v: np.ndarray) -> np.ndarray:
    """OpenCV's L2-Hys over the last axis, then exact unit length; in place on float32."""
    flat = v.reshape(-1, v.shape[-1])
    norm = np.sqrt(np.einsum("ij,ij->i", flat, flat))
    flat *= (np.float32(1.0) / (norm + np.float32(0.1 * v.shape[-1])))[:, None]
    np.minimum(flat, _L2HYS_CLIP, out=flat)
    norm = np.sqrt(np.einsum("ij,ij->i", flat, flat))
    flat *= np.divide(np.float32(1.0), norm, out=np.zeros_like(norm), where=norm > 0)[:, None]
    return v


# ---- local effectiveness (eq. 3.9-3.10) -----------------------------------------------------


def local_effectiveness(
    block_magnitude: np.ndarray,
    bin_shares: np.ndarray,
    weights: np.ndarray,
    roi: np.ndarray,
) -> np.ndarray:
    """``E_{L,b} = M_b · Var(D_b) · w_b``, divided by its maximum over the RoI (eq. 3.9–3.10).

    ``Var(D_b) = Σ_{bi} (p_{bi,b} − 1/B)² / (B − 1)``: 0 for evenly spread orientations, largest
    (``1/B``) when all votes fall into one bin — a regular texture.

    Args:
        block_magnitude: ``(rows, cols)`` ``M_b``, mean gradient magnitude over the block's pixels.
        bin_shares: ``(rows, cols, B)`` ``p_{bi,b}`` (each row sums to 1).
        weights: ``(rows, cols)`` ``w_b``.
        roi: ``(rows, cols) bool`` blocks taking part.

    Returns:
        ``(rows, cols) float32`` in [0, 1] on the RoI (all 0 when no RoI block has any
        gradient), NaN outside.
    """
    p = np.asarray(bin_shares, np.float64)
    n_bins = p.shape[-1]
    var = ((p - 1.0 / n_bins) ** 2).sum(axis=-1) / (n_bins - 1)
    e = np.asarray(block_magnitude, np.float64) * var * np.asarray(weights, np.float64)
    return _normalized_on(e, roi)


def _normalized_on(e: np.ndarray, roi: np.ndarray) -> np.ndarray:
    out = np.full(e.shape, np.nan, np.float32)
    values = e[roi]
    top = float(values.max()) if values.size else 0.0
    out[roi] = values / top if top > 0 else 0.0
    return out


# ---- global effectiveness (eq. 3.11-3.16) ---------------------------------------------------


class GlobalStatistic:
    """Streams ``C_{b,i}`` (eq. 3.11–3.12) over batches of frames into per-block sums.

    For key frame ``k`` and RoI block ``b`` with unit vector ``p`` (:func:`cell_blocks` at the
    block's own place), and frame ``i`` with blocks ``q_s`` at the ``(2·search + 1)²`` positions
    ``s`` of ``b``'s search window (:func:`search_positions`): ``C_{b,i} = min_s (1 − p · q_s)``.
    Per batch, the frames' blocks are built once at every cell offset the searches touch, and
    each shift is one batched matrix product against all key frames. Only sums are kept
    (``Σ C``, ``Σ C²``, the count), so memory does not grow with the route.

    Args:
        key_cells: ``(n_key, n_cell_rows, n_cell_cols, 9)`` cell grids of the key frames.
        grid: ``(rows, cols)`` of the block tiling (15 × 20 at 640 × 480).
        margin: RoI margin in blocks; ``search``: the window in cells (±2, 25 positions).
    """

    def __init__(
        self, key_cells: np.ndarray, grid: tuple[int, int], margin: int = 1, search: int = 2
    ) -> None:
        self.blocks, self.search_cells = search_positions(grid, margin, search)
        self.search = search
        rows, cols = grid
        self._roi_shape = (rows - 2 * margin, cols - 2 * margin)
        k = CELLS_PER_BLOCK
        # Every top-left cell any search touches: a (n_u_rows, n_u_cols) lattice of offsets.
        first = k * margin - search
        self._first = first
        u_rows = np.arange(first, k * (rows - margin - 1) + search + 1)
        u_cols = np.arange(first, k * (cols - margin - 1) + search + 1)
        self._unique = np.stack(np.meshgrid(u_rows, u_cols, indexing="ij"), axis=-1)
        zero = k * self.blocks.reshape(*self._roi_shape, 2)
        keys = cell_blocks(np.asarray(key_cells, np.float32), zero)  # (roi_r, roi_c, n_key, 144)
        self.key_valid = (np.einsum("rckd,rckd->krc", keys, keys) > 0).reshape(keys.shape[2], -1)
        self._keys_t = np.ascontiguousarray(keys.transpose(0, 1, 3, 2))  # (roi_r, roi_c, 144, K)
        n_key, n_block = keys.shape[2], self.blocks.shape[0]
        self.sum = np.zeros((n_key, n_block))
        self.sum_sq = np.zeros((n_key, n_block))
        self.count = np.zeros(n_key)

    def distances(self, cells: np.ndarray) -> np.ndarray:
        """``C_{b,i}`` for a batch of frames: ``(n_frames, n_cell_rows, n_cell_cols, 9)`` cell
        grids → ``(n_key, n_block, n_frames) float32`` in [0, 2] (blocks row-major)."""
        frame_blocks = cell_blocks(cells, self._unique)  # (n_u_rows, n_u_cols, n_frames, 144)
        roi_r, roi_c = self._roi_shape
        k, s = CELLS_PER_BLOCK, self.search
        best: np.ndarray | None = None
        for dr in range(-s, s + 1):
            for dc in range(-s, s + 1):
                r0, c0 = dr + s, dc + s  # index of the first RoI block's shifted cell
                view = frame_blocks[r0 : r0 + k * roi_r : k, c0 : c0 + k * roi_c : k]
                sims = np.matmul(view, self._keys_t)  # (roi_r, roi_c, n_frames, n_key)
                best = sims if best is None else np.maximum(best, sims, out=best)
        assert best is not None
        n_frames = cells.shape[0]
        return (np.float32(1.0) - best.reshape(roi_r * roi_c, n_frames, -1)).transpose(2, 0, 1)

    def add(self, cells: np.ndarray, use: np.ndarray) -> None:
        """Add a batch: ``cells (n_frames, ...)`` cell grids and ``use (n_key, n_frames) bool``
        (which frames count for which key frame: those outside its neighbourhood)."""
        if len(cells) == 0:
            return
        c = self.distances(cells).astype(np.float64)
        w = np.asarray(use, np.float64)[:, None, :]
        self.sum += (c * w).sum(axis=-1)
        self.sum_sq += (c * c * w).sum(axis=-1)
        self.count += w[:, 0, :].sum(axis=-1)

    def tau(self) -> np.ndarray:
        """``τ_{C,b} = VAR_i(C_{b,i}) / AVG_i(C_{b,i})`` (eq. 3.13–3.14; VAR with ``F − 1``) →
        ``(n_key, n_block) float64``; NaN where ``F < 2`` or ``AVG = 0``."""
        n = np.repeat(self.count[:, None], self.sum.shape[1], axis=1)
        ok = n > 1
        avg = np.divide(self.sum, n, out=np.zeros_like(self.sum), where=ok)
        ok &= avg > 0
        var = np.maximum(self.sum_sq - self.sum * avg, 0.0) / np.maximum(n - 1, 1)
        return np.divide(var, avg, out=np.full_like(var, np.nan), where=ok)


def global_effectiveness(tau: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``E_{G,b} = min_b τ_{C,b} / τ_{C,b}`` (eq. 3.15–3.16) for one key frame.

    Blocks where the key frame has no gradient (``valid`` False), or whose ``τ`` is undefined,
    get 0 (they carry no feature); the minimum runs over the other blocks. A valid block with
    ``τ = 0`` (the same distance to every frame) gets 1.

    Args:
        tau: ``(n_block,)`` ``τ_{C,b}``.
        valid: ``(n_block,) bool``.

    Returns:
        ``(n_block,) float64`` in [0, 1].
    """
    t = np.asarray(tau, np.float64)
    ok = np.asarray(valid, bool) & np.isfinite(t)
    out = np.zeros(t.shape)
    if not ok.any():
        return out
    positive = ok & (t > 0)
    lowest = float(t[positive].min()) if positive.any() else 0.0
    out[ok & (t == 0)] = 1.0
    out[positive] = lowest / t[positive]
    return out


def mixed_effectiveness(e_local: np.ndarray, e_global: np.ndarray) -> np.ndarray:
    """``E_M = E_L · E_G`` normalized by its maximum (§6); NaN stays NaN; all 0 stays 0."""
    e = np.asarray(e_local, np.float64) * np.asarray(e_global, np.float64)
    finite = np.isfinite(e)
    return _normalized_on(np.where(finite, e, 0.0), finite)


def cut_effective(e_mixed: np.ndarray, t_cutoff: float = 0.001) -> np.ndarray:
    """The effective blocks (§6): sort ``E_M`` descending, cut where the drop first falls below
    ``T_cut-off``.

    Our literal reading: with the sorted values ``v_0 ≥ v_1 ≥ …``, the cut is after the first
    ``k`` with ``v_k − v_{k+1} < T_cut-off``, so blocks ``0..k`` are effective (the steep head of
    the curve, before values crowd together); when no drop is that small every block is kept.
    Blocks with ``E_M <= 0`` (no feature) are never effective.

    Args:
        e_mixed: ``(rows, cols)`` normalized ``E_M`` (NaN outside the RoI).
        t_cutoff: ``T_cut-off`` (source: 0.001).

    Returns:
        ``(rows, cols) bool``.
    """
    e = np.asarray(e_mixed, np.float64)
    flat = np.where(np.isfinite(e), e, -np.inf).ravel()
    order = np.argsort(-flat, kind="stable")
    values = flat[order]
    values = values[np.isfinite(values)]
    out = np.zeros(flat.shape, bool)
    if values.size == 0:
        return out.reshape(e.shape)
    small = np.flatnonzero(values[:-1] - values[1:] < t_cutoff)
    n_keep = int(small[0]) + 1 if small.size else values.size
    keep = order[:n_keep]
    out[keep[flat[keep] > 0]] = True
    return out.reshape(e.shape)


def group_patches(effective: np.ndarray) -> list[tuple[tuple[int, int, int, int], np.ndarray]]:
    """4-connected components of the effective blocks → feature patches (§6, our choice).

    Returns:
        ``[(bbox_blocks, blocks), ...]``: the bounding rectangle ``(row0, col0, row1, col1)``
        (end exclusive) and the component's blocks ``(n, 2) int64`` (row-major), components in
        the order of their first block (row-major).
    """
    mask = np.asarray(effective, bool)
    if mask.ndim != 2:
        raise ValueError(f"effective must be a 2-D block grid, got shape {mask.shape}")
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4)
    # Label numbering follows a raster scan, so components come in the order of their first block.
    out = []
    for label in range(1, n):
        col, row, width, height = (int(v) for v in stats[label, :4])
        blocks = np.argwhere(labels == label).astype(np.int64)
        out.append(((row, col, row + height, col + width), blocks))
    return out


def shifted_patch_vectors(
    frame: np.ndarray, bbox_px: tuple[int, int, int, int], shifts: np.ndarray | None = None
) -> np.ndarray:
    """The patch cut out at every offline shift (§6): ``(n_shift, dim) float32`` unit vectors.

    One :func:`tubeloc.route.fmpr.model.patch_vector` call per shift, so the stored versions are
    exactly what the online side extracts; ``shifts`` defaults to :func:`patch_shifts` (±24 px,
    step 4: 169 rows, row-major ``(Δrow, Δcol)``).
    """
    grid = patch_shifts() if shifts is None else np.asarray(shifts, np.int64)
    return np.stack([patch_vector(frame, bbox_px, (int(dr), int(dc))) for dr, dc in grid])


def tau_from_distances(distances: np.ndarray) -> np.ndarray:
    """``τ_{C,b}`` (eq. 3.13–3.14) from a full ``(n_block, n_frames)`` matrix of ``C_{b,i}``: the
    same ``VAR / AVG`` (``F − 1``) as ``θ_p`` (:func:`tubeloc.route.fmpr.keyframes.theta`);
    :meth:`GlobalStatistic.tau` gives it from streamed sums."""
    return theta(np.asarray(distances, np.float64))
