"""The low-resolution patch-normalized descriptor, APD and the shift search (``fmpr.md`` §1).

A region of the luma frame (at the working resolution, 640 × 480 in the source) is cut out,
downsampled with ``INTER_AREA`` and *patch-normalized*: every ``n × n`` patch is stretched to
0..255 on its own (``p' = 255 (p − min) / (max − min)``, a flat patch becomes 0), which removes
local illumination changes. Two such images are compared by the *average pixel difference* (APD,
eq. 3.1). Small viewpoint changes are absorbed by a *search window* (eq. 3.2–3.3): the region is cut
out again at shifts ``(Δrow, Δcol)`` ∈ [−s, s]² *at working resolution*, before downsampling, and
the minimum APD over the shifts is used. References are stored at the zero shift only; queries are
described at every shift (:meth:`LowResDescriptor.describe_query`), so a search is one broadcast.

Two uses (``fmpr.md`` §1 table), both built from :class:`RegionSpec`:

* the whole-frame descriptor (registered as ``"lowres"``): the frame minus a 5 px border, reduced
  to 64 × 48 = 3 072 values, shifts ±5 px;
* the motion region of the motion-type classification (§2): a 256 × 64 region in front of the
  vehicle reduced to 64 × 16 (:data:`tubeloc.route.fmpr.motion.MOTION_REGION`, FMPR's own).

Sizes are ``(width, height)`` as in OpenCV and the spec ("640 × 480"); shifts are ``(Δrow, Δcol)``.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import cv2
import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.imageops import check_luma, resize_to  # re-exported: the general helpers moved

__all__ = [
    "LowResConfig",
    "LowResDescriptor",
    "RegionSpec",
    "apd",
    "check_luma",
    "patch_normalize",
    "region_descriptors",
    "region_descriptors_permuted",
    "resize_to",
    "shift_grid",
]


_INT32_LIMIT = 2**31 - 1


# ---- pure functions ---------------------------------------------------------------------------


def patch_normalize(images: np.ndarray, n: int = 8) -> np.ndarray:
    """Contrast-stretch every ``n × n`` patch to 0..255 (``fmpr.md`` §1).

    ``p' = 255 (p − min p) / (max p − min p)`` per patch, rounded to the nearest integer; a flat
    patch (max = min) becomes 0.

    Args:
        images: ``(h, w)`` or batched ``(k, h, w)``, any real dtype; ``h`` and ``w`` multiples of
            ``n``.
        n: patch side in pixels (8 in the source).

    Returns:
        ``uint8`` array of the input's shape.

    Raises:
        ValueError: on another ndim, a non-real dtype, or sides that are not multiples of ``n``.
    """
    x = np.asarray(images)
    if x.ndim not in (2, 3):
        raise ValueError(f"images must be (h, w) or (k, h, w), got shape {x.shape}")
    if not (np.issubdtype(x.dtype, np.integer) or np.issubdtype(x.dtype, np.floating)):
        raise ValueError(f"images must have a real dtype, got {x.dtype}")
    if n < 1:
        raise ValueError(f"patch side n must be >= 1, got {n}")
    h, w = x.shape[-2:]
    if h % n or w % n:
        raise ValueError(f"image sides ({h}, {w}) must be multiples of the patch side {n}")
    lead = x.shape[:-2]
    # Patches as contiguous rows of n*n values: single-axis reductions are ~3x faster than
    # reducing two strided axes of the (.., h/n, n, w/n, n) view.
    tiles = x.reshape(-1, h // n, n, w // n, n).transpose(0, 1, 3, 2, 4).astype(np.float32)
    tiles = tiles.reshape(-1, h // n, w // n, n * n)
    low = tiles.min(axis=-1, keepdims=True)
    span = tiles.max(axis=-1, keepdims=True) - low
    gain = np.divide(np.float32(255.0), span, out=np.zeros_like(span), where=span > 0)
    out = (tiles - low) * gain  # flat patches: gain 0 -> 0
    out = np.rint(out, out=out).astype(np.uint8)
    out = out.reshape(-1, h // n, w // n, n, n).transpose(0, 1, 3, 2, 4)
    return np.ascontiguousarray(out).reshape(*lead, h, w)


def apd(a: np.ndarray, b: np.ndarray) -> float:
    """Average pixel difference ``Σ |A − B| / (W · H)`` of two equal-shape images (eq. 3.1).

    For many pairs at once use :func:`tubeloc.describe.base.l1_distances` (vectorized, the same
    value per row pair).

    Raises:
        ValueError: when the shapes differ or an input is empty.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"apd needs equal shapes, got {a.shape} and {b.shape}")
    if a.size == 0:
        raise ValueError("apd of empty images is undefined")
    diff = np.abs(a.astype(np.float32) - b.astype(np.float32))
    return float(diff.mean(dtype=np.float64))


def shift_grid(max_shift: int, step: int = 1) -> np.ndarray:
    """The search-window shifts ``(Δrow, Δcol)`` in ``[−s, s]²`` on a grid of ``step`` pixels.

    Offsets per axis are ``step · k`` for every integer ``k`` with ``|step · k| ≤ max_shift``
    (so ``s = 5, step = 5`` gives −5, 0, 5 and 9 shifts; ``step = 1`` gives all 121). Rows are in
    row-major order; the zero shift is the middle row, index ``n_shift // 2``.

    Returns:
        ``(n_shift, 2) int64``.

    Raises:
        ValueError: on ``max_shift < 0`` or ``step < 1``.
    """
    if max_shift < 0:
        raise ValueError(f"max_shift must be >= 0, got {max_shift}")
    if step < 1:
        raise ValueError(f"shift step must be >= 1, got {step}")
    k = max_shift // step
    offsets = step * np.arange(-k, k + 1, dtype=np.int64)
    rows, cols = np.meshgrid(offsets, offsets, indexing="ij")
    return np.stack([rows.ravel(), cols.ravel()], axis=1)


@dataclass(frozen=True)
class RegionSpec:
    """A rectangle of the working-resolution frame and the size it is reduced to.

    Attributes:
        row, col: top-left corner at working resolution (px).
        height, width: size of the cut at working resolution (px).
        out_height, out_width: size after ``INTER_AREA`` downsampling (multiples of ``patch``).
        patch: patch-normalization side ``n`` (px, at output resolution).
    """

    row: int
    col: int
    height: int
    width: int
    out_height: int
    out_width: int
    patch: int = 8

    def __post_init__(self) -> None:
        if self.row < 0 or self.col < 0:
            raise ValueError(f"region corner must be >= 0, got ({self.row}, {self.col})")
        if min(self.height, self.width, self.out_height, self.out_width, self.patch) < 1:
            raise ValueError(f"region sizes must be >= 1, got {self}")
        if self.out_height % self.patch or self.out_width % self.patch:
            raise ValueError(
                f"output size {self.out_width}x{self.out_height} must be a multiple of the "
                f"patch side {self.patch}"
            )

    @property
    def dim(self) -> int:
        """Length of one descriptor (``out_height · out_width``)."""
        return self.out_height * self.out_width

    @classmethod
    def whole_frame(
        cls,
        working_size: tuple[int, int] = (640, 480),
        border: int = 5,
        out_size: tuple[int, int] = (64, 48),
        patch: int = 8,
    ) -> RegionSpec:
        """The frame minus ``border`` px on every side (``fmpr.md`` §1: 5 px, 64 × 48)."""
        w, h = working_size
        if 2 * border >= min(w, h):
            raise ValueError(f"border {border} leaves nothing of a {w}x{h} frame")
        return cls(border, border, h - 2 * border, w - 2 * border, out_size[1], out_size[0], patch)

    @classmethod
    def centred(
        cls,
        working_size: tuple[int, int],
        size: tuple[int, int],
        out_size: tuple[int, int],
        centre: tuple[float, float] = (0.5, 0.75),
        patch: int = 8,
    ) -> RegionSpec:
        """A ``size = (width, height)`` region centred at fractions ``centre`` of the frame.

        ``centre = (x_fraction, y_fraction)``; the corner is rounded to whole pixels and clipped so
        the region stays inside the frame.
        """
        fw, fh = working_size
        w, h = size
        if w > fw or h > fh:
            raise ValueError(f"region {w}x{h} does not fit a {fw}x{fh} frame")
        col = int(np.clip(round(centre[0] * fw - w / 2), 0, fw - w))
        row = int(np.clip(round(centre[1] * fh - h / 2), 0, fh - h))
        return cls(row, col, h, w, out_size[1], out_size[0], patch)


@functools.lru_cache(maxsize=32)
def _area_sampler(
    frame_shape: tuple[int, int], region: RegionSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices and bilinear weights that read ``region``'s box edges off an integral image.

    The integral of a piecewise-constant image is piecewise bilinear, so bilinear interpolation
    of the (zero-padded) integral image at fractional box edges gives exact area sums. With
    integer shifts every shifted grid shares the same fractional weights: a shift only adds
    ``Δrow · stride + Δcol`` to the flat indices.

    Returns:
        ``idx (4, out_height + 1, out_width + 1) intp`` (corner 00, 01, 10, 11 of each edge
        point) and ``weights`` of the same shape, float64.
    """
    stride = frame_shape[1] + 2  # integral of the frame padded by one zero row and column
    ys = region.row + np.arange(region.out_height + 1) * (region.height / region.out_height)
    xs = region.col + np.arange(region.out_width + 1) * (region.width / region.out_width)
    iy = np.floor(ys).astype(np.intp)
    ix = np.floor(xs).astype(np.intp)
    fy = (ys - iy)[:, None]
    fx = (xs - ix)[None, :]
    base = iy[:, None] * stride + ix[None, :]
    idx = base[None] + np.array([0, 1, stride, stride + 1])[:, None, None]
    weights = np.stack([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx])
    return idx, weights


@dataclass(frozen=True, eq=False)
class _IntegerSampler:
    """Exact integer area sampling of one region at a grid of shifts (see :func:`_int_means`).

    Box edges at working resolution are rational: edge ``k`` of the ``out_height`` row boxes lies
    at ``row + k · height / out_height = iy_k + m_k / dy`` with ``dy = out_height / gcd``. With
    the integral image ``I``, ``dy · I(y)`` at a fractional row is ``(dy − m) · I[iy] + m ·
    I[iy + 1]``: integer weights. So ``dy · dx ·`` (box sum) is an integer combination of
    integral values and is computed exactly in ``int32``. Intermediate values may wrap around
    ``2³¹`` (the combination is linear, so modular arithmetic still gives the exact result as
    long as the *final* value fits, which :func:`_integer_sampler` checks).

    Attributes:
        rows0, rows1: integral rows at the row edges of every row shift, and the rows below them
            (``rows1`` is ``None`` when every edge is a whole pixel, ``dy = 1``).
        cols0, cols1: the same for columns.
        wy0, wy1: ``(n_edge_rows, 1) int32`` weights of ``rows0`` / ``rows1``; ``wx0, wx1``
            ``(n_edge_cols, 1)`` of ``cols0`` / ``cols1`` (``None`` with whole-pixel edges).
        n_rows, n_cols: distinct row / column shifts.
        scale: ``1 / (dy · dx · box area)`` (box sums to means).
    """

    rows0: np.ndarray
    rows1: np.ndarray | None
    cols0: np.ndarray
    cols1: np.ndarray | None
    wy0: np.ndarray | None
    wy1: np.ndarray | None
    wx0: np.ndarray | None
    wx1: np.ndarray | None
    n_rows: int
    n_cols: int
    scale: float


def _edges(start: int, length: int, n_out: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Box edges ``start + k · length / n_out`` (k = 0..n_out) as ``(floor, numerator, den)``."""
    g = math.gcd(length, n_out)
    den = n_out // g
    k = np.arange(n_out + 1, dtype=np.int64) * length
    return start + k // n_out, (k % n_out) // g, den


@functools.lru_cache(maxsize=64)
def _integer_sampler(
    frame_shape: tuple[int, int],
    region: RegionSpec,
    row_shifts: tuple[int, ...],
    col_shifts: tuple[int, ...],
) -> _IntegerSampler | None:
    """The precomputed sampler, or ``None`` when ``int32`` could overflow (huge frames/boxes)."""
    fh, fw = frame_shape
    iy, my, dy = _edges(region.row, region.height, region.out_height)
    ix, mx, dx = _edges(region.col, region.width, region.out_width)
    box_h = -(-region.height // region.out_height) + 1  # rows a box touches, at most
    box_w = -(-region.width // region.out_width) + 1
    if 255 * fh * fw >= _INT32_LIMIT or 255 * box_h * box_w * dy * dx >= _INT32_LIMIT:
        return None
    dr = np.asarray(row_shifts, np.int64)
    dc = np.asarray(col_shifts, np.int64)
    rows0 = (dr[:, None] + iy[None, :]).ravel().astype(np.intp)
    cols0 = (dc[:, None] + ix[None, :]).ravel().astype(np.intp)

    def weights(m: np.ndarray, den: int, reps: int) -> tuple[np.ndarray | None, ...]:
        if den == 1:
            return None, None
        w1 = np.tile(m, reps).astype(np.int32)[:, None]
        return (den - w1).astype(np.int32), w1

    wy0, wy1 = weights(my, dy, len(dr))
    wx0, wx1 = weights(mx, dx, len(dc))
    rows1 = np.minimum(rows0 + 1, fh) if dy > 1 else None  # weight 0 where clipped
    cols1 = np.minimum(cols0 + 1, fw) if dx > 1 else None
    area = Fraction(region.height * region.width, region.out_height * region.out_width)
    scale = float(1 / (area * dy * dx))
    return _IntegerSampler(rows0, rows1, cols0, cols1, wy0, wy1, wx0, wx1, len(dr), len(dc), scale)


_WORK = threading.local()  # per-thread scratch arrays of _int_means, one set per sampler


def _scratch(key: object, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """Reused ``int32`` work arrays: fresh ~1 MB temporaries cost more in page faults than the
    arithmetic on them (measured: about 2x on the 9-shift whole-frame descriptor)."""
    cache: dict[int, tuple[object, dict[str, np.ndarray]]] | None = getattr(_WORK, "arrays", None)
    if cache is None:
        cache = _WORK.arrays = {}
    entry = cache.get(id(key))
    if entry is None or entry[0] is not key:
        if len(cache) > 16:
            cache.clear()
        entry = (key, {name: np.empty(shape, np.int32) for name, shape in shapes.items()})
        cache[id(key)] = entry
    return entry[1]


def _weighted(
    source: np.ndarray,
    idx0: np.ndarray,
    idx1: np.ndarray | None,
    w0: np.ndarray | None,
    w1: np.ndarray | None,
    out: np.ndarray,
    tmp: np.ndarray,
) -> np.ndarray:
    """``w0 · source[idx0] + w1 · source[idx1]`` over rows (or ``source[idx0]``), in ``out``."""
    np.take(source, idx0, axis=0, out=out)
    if idx1 is not None and w0 is not None and w1 is not None:
        np.take(source, idx1, axis=0, out=tmp)
        np.multiply(out, w0, out=out)
        np.multiply(tmp, w1, out=tmp)
        np.add(out, tmp, out=out)
    return out


def _int_means(frame: np.ndarray, region: RegionSpec, sampler: _IntegerSampler) -> np.ndarray:
    """Area means of ``region`` at every shift of the sampler's grid, in *patch-tile* layout.

    Rows first (weighted integral rows, then strip sums between consecutive edges), a transpose,
    then columns the same way: both gathers copy whole contiguous rows.

    Returns:
        ``(n_rows · n_cols, tiles_y, tiles_x, patch²) float32``: shift-grid order (row shifts
        outer), then the patch tiles row-major, then the pixels of a tile row-major.
    """
    s = sampler
    oh, ow, p = region.out_height, region.out_width, region.patch
    width = frame.shape[1] + 1
    ny, nx = len(s.rows0), len(s.cols0)
    w = _scratch(
        s,
        {
            "integral": (frame.shape[0] + 1, width),
            "rows": (ny, width),
            "rows_tmp": (ny, width),
            "strips": (s.n_rows, oh, width),
            "cols": (nx, s.n_rows * oh),
            "cols_tmp": (nx, s.n_rows * oh),
            "boxes": (s.n_cols, ow, s.n_rows * oh),
        },
    )
    integral = cv2.integral(frame, sum=w["integral"], sdepth=cv2.CV_32S)
    rows = _weighted(integral, s.rows0, s.rows1, s.wy0, s.wy1, w["rows"], w["rows_tmp"])
    edges_y = rows.reshape(s.n_rows, oh + 1, width)
    strips = np.subtract(edges_y[:, 1:], edges_y[:, :-1], out=w["strips"])
    columns = cv2.transpose(strips.reshape(s.n_rows * oh, width))  # (width, n_rows · oh)
    cols = _weighted(columns, s.cols0, s.cols1, s.wx0, s.wx1, w["cols"], w["cols_tmp"])
    edges_x = cols.reshape(s.n_cols, ow + 1, s.n_rows * oh)
    boxes = np.subtract(edges_x[:, 1:], edges_x[:, :-1], out=w["boxes"])  # exact, int32
    image = cv2.transpose(boxes.reshape(s.n_cols * ow, s.n_rows * oh))  # [dr·oh + y, dc·ow + x]
    # -> (dr, dc, tile y, tile x, y in tile, x in tile)
    tiles = image.reshape(s.n_rows, oh // p, p, s.n_cols, ow // p, p).transpose(0, 3, 1, 4, 2, 5)
    out = np.empty((s.n_rows, s.n_cols, oh // p, ow // p, p, p), np.float32)
    # float64 product, one rounding to float32: what patch_normalize sees on the float path.
    np.multiply(tiles, s.scale, out=out, casting="unsafe")
    return out.reshape(s.n_rows * s.n_cols, oh // p, ow // p, p * p)


_BOX_PATH_MAX_PX = 200_000  # whole-pixel boxes: the all-offsets box map pays off below this


@functools.lru_cache(maxsize=64)
def _box_indices(region: RegionSpec, shifts: tuple[tuple[int, int], ...]) -> tuple[Any, ...] | None:
    """For whole-pixel boxes: the crop holding every shifted window and, into the map of box
    sums at every offset of that crop, the flat indices of each output pixel in patch-tile
    layout. ``None`` when the boxes are fractional or the crop too large."""
    oh, ow, p = region.out_height, region.out_width, region.patch
    if region.height % oh or region.width % ow:
        return None
    bh, bw = region.height // oh, region.width // ow
    sh = np.asarray(shifts, np.int64)
    r0, r1 = region.row + int(sh[:, 0].min()), region.row + region.height + int(sh[:, 0].max())
    c0, c1 = region.col + int(sh[:, 1].min()), region.col + region.width + int(sh[:, 1].max())
    if (r1 - r0) * (c1 - c0) > _BOX_PATH_MAX_PX:
        return None
    map_w = (c1 - c0) - bw + 1
    ty, tx = np.arange(oh // p), np.arange(ow // p)
    py, px = np.arange(p), np.arange(p)
    y = (ty[:, None, None, None] * p + py[None, None, :, None]) * bh  # (ty, 1, p, 1)
    x = (tx[None, :, None, None] * p + px[None, None, None, :]) * bw  # (1, tx, 1, p)
    top = region.row - r0 + sh[:, 0]
    left = region.col - c0 + sh[:, 1]
    idx = (top[:, None, None, None, None] + y[None]) * map_w + left[:, None, None, None, None]
    idx = (idx + x[None]).reshape(len(sh), oh // p, ow // p, p * p).astype(np.intp)
    return (r0, r1, c0, c1, bh, bw, idx)


def _box_means(frame: np.ndarray, region: RegionSpec, plan: tuple[Any, ...]) -> np.ndarray:
    """Whole-pixel boxes: integral of the crop, box sums at every offset, one gather."""
    r0, r1, c0, c1, bh, bw, idx = plan
    integral = cv2.integral(frame[r0:r1, c0:c1], sdepth=cv2.CV_32S)
    sums = integral[bh:, bw:] - integral[:-bh, bw:] - integral[bh:, :-bw] + integral[:-bh, :-bw]
    picked = np.take(sums.ravel(), idx)
    scale = region.out_height * region.out_width / (region.height * region.width)
    out = np.empty(picked.shape, np.float32)
    np.multiply(picked, scale, out=out, casting="unsafe")  # float64 product, one rounding
    return out


def _normalize_tiles(
    tiles: np.ndarray, out_height: int, out_width: int, row_major: bool = True
) -> np.ndarray:
    """:func:`patch_normalize` of images given in patch-tile layout (the same float32
    arithmetic, so the same bytes), back to row-major images ``(n, out_height · out_width)``
    (``row_major=False``: left in patch-tile layout, the same values permuted)."""
    n, ty, tx, pp = tiles.shape
    p = out_height // ty
    flat = tiles.reshape(-1, pp)
    low = cv2.reduce(flat, 1, cv2.REDUCE_MIN)  # (n_tiles, 1); ~15x faster than numpy's min here
    span = cv2.reduce(flat, 1, cv2.REDUCE_MAX) - low
    gain = np.divide(np.float32(255.0), span, out=np.zeros_like(span), where=span > 0)
    values = np.subtract(flat, low)
    np.multiply(values, gain, out=values)
    rounded = cv2.convertScaleAbs(values)  # round half to even, like np.rint; values >= 0
    if not row_major:
        return rounded.reshape(n, out_height * out_width)
    images = rounded.reshape(n, ty, tx, p, p).transpose(0, 1, 3, 2, 4)
    return np.ascontiguousarray(images).reshape(n, out_height * out_width)


def region_descriptors(frame: np.ndarray, region: RegionSpec, shifts: np.ndarray) -> np.ndarray:
    """Cut ``region`` out of ``frame`` at every shift, downsample, patch-normalize (eq. 3.2–3.3).

    The shift moves the cut window at working resolution (``+Δrow`` = down, ``+Δcol`` = right)
    before the downsampling, as the spec requires; every shifted window must lie inside the frame
    (the whole-frame region's border gives the room for ±``border`` px).

    Downsampling is the pixel-area average of ``cv2.resize(..., INTER_AREA)`` (each output pixel
    is the mean of the input area it covers, fractional edge pixels weighted by coverage), read
    for all shifts at once off one integral image; it equals OpenCV's float ``INTER_AREA`` result
    to ~1e-10, and is patch-normalized before the single rounding to ``uint8`` (OpenCV's ``uint8``
    resize would round twice). The box sums are computed exactly in integers (the box edges are
    rational, see :class:`_IntegerSampler`; whole-pixel boxes, like the motion region's, from a
    map of box sums at every offset of a small crop; a float64 path takes over for frames
    beyond ~8 Mpx), with the same bytes out as the float64 bilinear reads they replaced:
    median 0.50 ms against 0.78 ms for the 9 whole-frame shifts of a 640 × 480 frame, about
    0.2 ms against 0.8 ms for the motion region at 25 shifts, one core here
    (``benchmarks/fmpr_timing.py``); nine ``cv2.resize`` calls take ~5 ms.

    Args:
        frame: ``(h, w) uint8`` luma frame at working resolution.
        region: what to cut and what to reduce it to.
        shifts: ``(n_shift, 2)`` integer ``(Δrow, Δcol)`` pairs (see :func:`shift_grid`).

    Returns:
        ``(n_shift, out_height · out_width) uint8``, row-major images.

    Raises:
        ValueError: on a bad frame or shifts, or a shifted window that leaves the frame.
    """
    shifts = _checked_shifts(frame, shifts)
    kind, plan = _plan(frame.shape, region, shifts.tobytes())
    if kind == "box":
        tiles = _box_means(frame, region, plan)
        return _normalize_tiles(tiles, region.out_height, region.out_width)
    if kind == "float":
        return _float_descriptors(frame, region, shifts)
    sampler, order = plan
    grid = _normalize_tiles(_int_means(frame, region, sampler), region.out_height, region.out_width)
    return grid if order is None else grid[order]


def _checked_shifts(frame: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """``shifts`` as ``(n_shift, 2) int64`` after checking them and the luma ``frame``."""
    check_luma(frame)
    shifts = np.asarray(shifts)
    if shifts.ndim != 2 or shifts.shape[1] != 2 or not np.issubdtype(shifts.dtype, np.integer):
        raise ValueError(f"shifts must be an (n_shift, 2) integer array, got shape {shifts.shape}")
    if len(shifts) == 0:
        raise ValueError("at least one shift is needed (the zero shift is [[0, 0]])")
    return shifts.astype(np.int64, copy=False)


def region_descriptors_permuted(
    frame: np.ndarray, region: RegionSpec, shifts: np.ndarray
) -> np.ndarray:
    """:func:`region_descriptors` with every image's values in one fixed order that depends
    only on the frame size, the region and the shifts (patch-tile order on the exact paths,
    row-major on the float fallback): for comparisons that sum over the pixels (APD), which
    give the same values in any common order, without the final reordering copy.

    Returns:
        ``(n_shift, out_height · out_width) uint8``.
    """
    shifts = _checked_shifts(frame, shifts)
    kind, plan = _plan(frame.shape, region, shifts.tobytes())
    oh, ow = region.out_height, region.out_width
    if kind == "box":
        return _normalize_tiles(_box_means(frame, region, plan), oh, ow, row_major=False)
    if kind == "float":
        return _float_descriptors(frame, region, shifts)
    sampler, order = plan
    grid = _normalize_tiles(_int_means(frame, region, sampler), oh, ow, row_major=False)
    return grid if order is None else grid[order]


@functools.lru_cache(maxsize=64)
def _plan(frame_shape: tuple[int, ...], region: RegionSpec, shift_bytes: bytes) -> tuple[str, Any]:
    """How :func:`region_descriptors` samples ``region`` at these shifts (checked once per
    frame size, region and shift set): ``("box", ...)`` for whole-pixel boxes over a small
    crop, ``("int", (sampler, order))`` for the exact integer path (``order`` picks the
    requested shifts from the sampled grid, ``None`` when they are the grid in
    :func:`shift_grid` order), ``("float", None)`` where ``int32`` could overflow."""
    shifts = np.frombuffer(shift_bytes, np.int64).reshape(-1, 2)
    fh, fw = frame_shape
    rows = region.row + shifts[:, 0]
    cols = region.col + shifts[:, 1]
    if (
        rows.min() < 0
        or cols.min() < 0
        or rows.max() + region.height > fh
        or cols.max() + region.width > fw
    ):
        raise ValueError(
            f"region rows {region.row}..{region.row + region.height - 1}, cols "
            f"{region.col}..{region.col + region.width - 1} shifted by up to "
            f"{np.abs(shifts).max(axis=0).tolist()} px (row, col) leaves the {fw}x{fh} frame"
        )
    box = _box_indices(region, tuple(map(tuple, shifts.tolist())))
    if box is not None:
        return "box", box
    row_shifts, row_pos = np.unique(shifts[:, 0], return_inverse=True)
    col_shifts, col_pos = np.unique(shifts[:, 1], return_inverse=True)
    sampler = _integer_sampler(
        (fh, fw), region, tuple(row_shifts.tolist()), tuple(col_shifts.tolist())
    )
    if sampler is None:
        return "float", None
    order = row_pos.ravel() * len(col_shifts) + col_pos.ravel()
    full = len(order) == sampler.n_rows * sampler.n_cols
    return "int", (
        sampler,
        None if full and np.array_equal(order, np.arange(len(order))) else order,
    )


def _float_descriptors(frame: np.ndarray, region: RegionSpec, shifts: np.ndarray) -> np.ndarray:
    """The float64 path of :func:`region_descriptors` (bilinear reads of a float integral):
    for frames or boxes too large for the exact ``int32`` path."""
    fh, fw = frame.shape
    idx, weights = _area_sampler((fh, fw), region)
    padded = cv2.copyMakeBorder(frame, 0, 1, 0, 1, cv2.BORDER_CONSTANT, value=0)
    integral = cv2.integral(padded, sdepth=cv2.CV_64F).ravel()
    offsets = shifts[:, 0] * (fw + 2) + shifts[:, 1]
    corners = np.take(integral, idx[None] + offsets[:, None, None, None])
    edges = np.einsum("nkyx,kyx->nyx", corners, weights)  # area integral up to each box edge
    boxes = np.diff(np.diff(edges, axis=1), axis=2)
    means = boxes * (region.out_height * region.out_width / (region.height * region.width))
    return patch_normalize(means, region.patch).reshape(len(shifts), region.dim)


# ---- the registered whole-frame descriptor ------------------------------------------------------


@dataclass(frozen=True)
class LowResConfig:
    """Whole-frame low-resolution normalized descriptor (``fmpr.md`` §1, §9)."""

    # (width, height) every frame is resized to before cutting; source: 640x480 (fmpr.md §9).
    working_size: tuple[int, int] = (640, 480)
    # px cut from every side at working size, and the room for the shifts; source: 5 px (§1).
    border: int = 5
    # (width, height) of the downsampled region; source: 64x48 = 3072 values (§1).
    out_size: tuple[int, int] = (64, 48)
    # patch-normalization side n at output resolution; source: 8 px (§1).
    patch: int = 8
    # query search window s in px at working size; source: 5 px (eq. 3.2-3.3, §9).
    max_shift: int = 5
    # grid step of the query shifts, px; not published (source: every px), measured: results §8.3.
    shift_step: int = 5

    def __post_init__(self) -> None:
        if self.max_shift < 0 or self.shift_step < 1:
            raise ValueError(
                f"need max_shift >= 0 and shift_step >= 1, got {self.max_shift}, {self.shift_step}"
            )
        if self.border < self.max_shift:
            raise ValueError(
                f"border ({self.border} px) must be >= max_shift ({self.max_shift} px): the "
                "shifted window has to stay inside the frame"
            )
        # Builds (and so validates) the region: border vs. frame, output size vs. patch.
        RegionSpec.whole_frame(self.working_size, self.border, self.out_size, self.patch)


@DESCRIPTORS.register("lowres", LowResConfig)
class LowResDescriptor(DescriptorBase):
    """Low-resolution patch-normalized whole frame, APD with a query-side shift search (FMPR §1).

    ``describe`` gives the zero-shift reference vector ``(dim,) uint8``; ``describe_query`` the
    vectors at every shift of :func:`shift_grid` ``(n_shift, dim)`` (zero shift in the middle
    row); ``distances`` (inherited) is the minimum APD over the shifts, 0..255.
    """

    metric = "l1"
    dtype: np.dtype[Any]  # uint8 here; the base class starts from float32

    def __init__(self, config: LowResConfig) -> None:
        super().__init__(config)
        self.region = RegionSpec.whole_frame(
            config.working_size, config.border, config.out_size, config.patch
        )
        self.shifts = shift_grid(config.max_shift, config.shift_step)
        self._zero = np.zeros((1, 2), np.int64)
        self.dim = self.region.dim
        self.dtype = np.dtype(np.uint8)

    def _working(self, frame: np.ndarray) -> np.ndarray:
        return resize_to(check_luma(frame), self.config.working_size)

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """Reference descriptor of one ``(h, w) uint8`` frame → ``(dim,) uint8`` (zero shift)."""
        return region_descriptors(self._working(frame), self.region, self._zero)[0]

    def describe_query(self, frame: np.ndarray) -> np.ndarray:
        """Query descriptors at every shift → ``(n_shift, dim) uint8``."""
        return region_descriptors(self._working(frame), self.region, self.shifts)
