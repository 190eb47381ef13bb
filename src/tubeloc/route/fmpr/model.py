"""What FMPR's offline route learning stores in a route map, and how it is read back.

This module is the contract between the offline builder (:mod:`tubeloc.route.fmpr`, ``fmpr.md``
§2–§6) and the online matcher (:mod:`tubeloc.match.fmpr`, §7–§8). :class:`FmprModel` is the
in-memory form; :meth:`FmprModel.save_into` writes it into a :class:`RouteMap` (which then goes to
its SQLite file) and :meth:`FmprModel.from_route_map` reads it back. Layout inside the map:

* ``frames`` table: every frame of the reference traversal, ``motion`` = ``normal`` / ``stop`` /
  ``dead_slow`` / ``tunnel`` (§2);
* the ``lowres`` descriptor set (whole-frame descriptor of §1) holds the *reference frames* only
  (normal motion, §3); its ``frame_index`` maps rows back to original frames;
* ``meta["fmpr"]``: scalars (thresholds, ``AVG d_ref``, ``L_key``, k-means centres, build config);
* ``arrays["fmpr/..."]``: per-frame motion curves, per-reference ``d_r`` and accumulated APD,
  potential key frames and their ``θ_p``;
* ``keyframes`` table + ``arrays["keyframe/<id>/..."]``: each key frame's effectiveness maps,
  patches and their 169 offline-shifted HOG vectors, and a thumbnail for ``tubeloc map show``.

Shared geometry (used identically offline and online, so the two sides compare like with like):
:func:`patch_vector` (HOG of a patch rectangle at working resolution) and :func:`patch_shifts`
(the offline shift grid of §6).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from tubeloc.errors import DataError
from tubeloc.route.routemap import KeyFrame, RouteMap

#: HOG layout of ``fmpr.md`` §6 / table 3.1.
CELL = 8  # px
BLOCK = 32  # px (4 x 4 cells)
NBINS = 9  # unsigned orientation bins
BLOCK_DIM = NBINS * (BLOCK // CELL) ** 2  # 144
GRID = (15, 20)  # block rows, cols tiling a 640 x 480 frame without overlap
ROI = (slice(1, 14), slice(1, 19))  # the inner 13 x 18 = 234 blocks


@dataclass
class Patch:
    """One feature patch of a key frame (§6): a rectangle of effective blocks.

    Attributes:
        id: index within its key frame.
        bbox_blocks: ``(row0, col0, row1, col1)`` in the full 15 x 20 block grid, end exclusive.
        blocks: ``(n, 2) int`` the effective blocks of the 4-connected component (grid coords).
        effectiveness: mean mixed effectiveness ``E_M`` of its blocks.
        shifted: ``(169, dim) float32`` unit HOG vectors of the patch cut out at every offline
            shift (:func:`patch_shifts`, row order), ``dim = 144 · blocks in the rectangle``.
    """

    id: int
    bbox_blocks: tuple[int, int, int, int]
    blocks: np.ndarray
    effectiveness: float
    shifted: np.ndarray

    @property
    def bbox_px(self) -> tuple[int, int, int, int]:
        """``(y0, x0, y1, x1)`` at working resolution (end exclusive)."""
        r0, c0, r1, c1 = self.bbox_blocks
        return r0 * BLOCK, c0 * BLOCK, r1 * BLOCK, c1 * BLOCK


@dataclass
class KeyFrameModel:
    """One official key frame (§5–§6).

    Attributes:
        id: key-frame number in route order (0, 1, ...).
        ref_row: row in the reference descriptor set.
        frame_index: original frame index.
        d_r: its motion-region change (§4).
        theta: ``θ_p = VAR d_p / AVG d_p`` (eq. 3.8).
        patches: its feature patches (may be empty: then only stage 1 can recognize it).
        e_local, e_global, e_mixed: ``(15, 20) float32`` effectiveness maps (NaN outside the RoI).
        effective: ``(15, 20) bool`` the effective blocks.
        thumbnail: ``(h, w) uint8`` small luma image for visual explanations (may be empty).
        apd_near: mean ``d_{p,i}`` (whole-frame APD with search window, 0..255) to the reference
            rows right around it (``1 <= |i − p| <=`` the builder's ``ss_near_radius``): the
            APD scale of "the same place" on this route (per-key-frame SS bounds, eq. 3.21).
            NaN when unknown (maps built before it was stored).
        apd_far: ``AVG d_p`` over the rows outside its neighbourhood (eq. 3.6): the APD scale of
            "another place". NaN when unknown.
    """

    id: int
    ref_row: int
    frame_index: int
    d_r: float
    theta: float
    patches: list[Patch] = field(default_factory=list)
    e_local: np.ndarray = field(default_factory=lambda: np.full(GRID, np.nan, np.float32))
    e_global: np.ndarray = field(default_factory=lambda: np.full(GRID, np.nan, np.float32))
    e_mixed: np.ndarray = field(default_factory=lambda: np.full(GRID, np.nan, np.float32))
    effective: np.ndarray = field(default_factory=lambda: np.zeros(GRID, bool))
    thumbnail: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint8))
    apd_near: float = math.nan
    apd_far: float = math.nan


@dataclass
class FmprModel:
    """Everything FMPR learned offline about one route (besides the reference descriptors).

    Attributes:
        params: scalars: ``t_stop``, ``t_dead_slow``, ``t_tunnel`` (motion thresholds, §2),
            ``avg_d_ref`` (eq. 3.4), ``l_key`` (eq. 3.5), ``kmeans_centres`` ([low, high], §5),
            ``working_size`` [w, h], ``descriptor_key`` (the lowres set the matcher must use),
            ``build_config`` (the builder's resolved config) and anything else the builder adds.
            Read by the online matcher (:mod:`tubeloc.match.fmpr`) when present: the motion
            settings ``motion_max_shift``, ``motion_shift_step``, ``motion_window``,
            ``motion_region`` (a :class:`~tubeloc.describe.lowres.RegionSpec` as a dict), and
            ``frame_size`` [w, h] (optional: the reference traversal's original frame size; the
            matcher warns when query frames differ from it).
        motion_d: ``(n_frames,) float32`` ``d_i`` of frame ``i`` against ``i − 1`` (NaN for 0).
        motion_d_tube: ``(n_frames,) float32`` tube-smoothed ``d_{i,tube}``.
        mean_intensity: ``(n_frames,) float32`` (tunnel detection).
        d_ref: ``(n_ref,) float32`` ``d_r`` of each reference frame (rows of the lowres set).
        accumulated_apd: ``(n_ref,) float32`` running sum of ``d_r`` (distance along the route).
        candidates: ``(n_cand,) int64`` reference rows of the potential key frames (§4 order).
        candidate_theta: ``(n_cand,) float32`` their ``θ_p`` (NaN if not evaluated).
        keyframes: official key frames in route order.
    """

    params: dict[str, Any]
    motion_d: np.ndarray
    motion_d_tube: np.ndarray
    mean_intensity: np.ndarray
    d_ref: np.ndarray
    accumulated_apd: np.ndarray
    candidates: np.ndarray
    candidate_theta: np.ndarray
    keyframes: list[KeyFrameModel] = field(default_factory=list)

    _ARRAYS = ("motion_d", "motion_d_tube", "mean_intensity", "d_ref", "accumulated_apd",
               "candidates", "candidate_theta")  # fmt: skip

    def save_into(self, route: RouteMap) -> None:
        """Write this model into ``route`` (replacing an earlier FMPR model there)."""
        for name in [k for k in route.arrays if k.startswith(("fmpr/", "keyframe/"))]:
            del route.arrays[name]
        route.meta["fmpr"] = _jsonable(self.params)
        for name in self._ARRAYS:
            route.arrays[f"fmpr/{name}"] = np.asarray(getattr(self, name))
        route.arrays["fmpr/patch_shifts"] = patch_shifts()
        route.keyframes = []
        for kf in self.keyframes:
            attrs = {
                "d_r": float(kf.d_r),
                "theta": float(kf.theta),
                # None where unknown: the JSON stays standard
                "apd_near": _finite_or_none(kf.apd_near),
                "apd_far": _finite_or_none(kf.apd_far),
                "patches": [
                    {"id": p.id, "bbox_blocks": list(map(int, p.bbox_blocks)),
                     "effectiveness": float(p.effectiveness)}
                    for p in kf.patches
                ],
            }  # fmt: skip
            route.keyframes.append(KeyFrame(kf.id, int(kf.frame_index), int(kf.ref_row), attrs))
            base = f"keyframe/{kf.id}"
            for name in ("e_local", "e_global", "e_mixed"):
                route.arrays[f"{base}/{name}"] = np.asarray(getattr(kf, name), np.float32)
            route.arrays[f"{base}/effective"] = np.asarray(kf.effective, np.uint8)
            route.arrays[f"{base}/thumbnail"] = np.asarray(kf.thumbnail, np.uint8)
            for p in kf.patches:
                route.arrays[f"{base}/patch/{p.id}/shifted"] = np.asarray(p.shifted, np.float32)
                route.arrays[f"{base}/patch/{p.id}/blocks"] = np.asarray(p.blocks, np.int64)

    @classmethod
    def from_route_map(cls, route: RouteMap) -> FmprModel:
        """Read the model back; :class:`DataError` when the map was not built with FMPR."""
        if "fmpr" not in route.meta:
            raise DataError(
                "route map was not built with FMPR (rebuild it with "
                "'tubeloc map build SOURCE -o MAP --method fmpr')"
            )
        try:
            arrays = {n: route.arrays[f"fmpr/{n}"] for n in cls._ARRAYS}
            keyframes = []
            for kf in route.keyframes:
                base = f"keyframe/{kf.id}"
                patches = [
                    Patch(int(p["id"]), _bbox(p["bbox_blocks"]),
                          route.arrays[f"{base}/patch/{p['id']}/blocks"],
                          float(p["effectiveness"]),
                          route.arrays[f"{base}/patch/{p['id']}/shifted"])
                    for p in kf.attrs.get("patches", [])
                ]  # fmt: skip
                keyframes.append(KeyFrameModel(
                    kf.id, kf.ref_row, kf.frame_index, float(kf.attrs["d_r"]),
                    float(kf.attrs["theta"]), patches,
                    route.arrays[f"{base}/e_local"], route.arrays[f"{base}/e_global"],
                    route.arrays[f"{base}/e_mixed"], route.arrays[f"{base}/effective"].astype(bool),
                    route.arrays[f"{base}/thumbnail"],
                    _float_or_nan(kf.attrs.get("apd_near")),
                    _float_or_nan(kf.attrs.get("apd_far")),
                ))  # fmt: skip
        except KeyError as exc:
            raise DataError(f"route map's FMPR model is incomplete (missing {exc})") from None
        return cls(dict(route.meta["fmpr"]), keyframes=keyframes, **arrays)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _float_or_nan(value: Any) -> float:
    return math.nan if value is None else float(value)


def _bbox(values: Any) -> tuple[int, int, int, int]:
    r0, c0, r1, c1 = (int(v) for v in values)
    return r0, c0, r1, c1


def _jsonable(obj: Any) -> Any:
    return json.loads(
        json.dumps(obj, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    )


def patch_shifts(max_shift: int = 24, step: int = 4) -> np.ndarray:
    """Offline feature shifts ``(Δrow, Δcol)`` in px: ``[−24, 24]²`` step 4 → ``(169, 2)`` (§6).

    Row-major over ``Δrow`` then ``Δcol``; the zero shift is row 84 (the middle).
    """
    k = max_shift // step
    offsets = step * np.arange(-k, k + 1, dtype=np.int64)
    rows, cols = np.meshgrid(offsets, offsets, indexing="ij")
    return np.stack([rows.ravel(), cols.ravel()], axis=1)


_HOG_CACHE: dict[tuple[int, int], cv2.HOGDescriptor] = {}


def _hog_for(width: int, height: int) -> cv2.HOGDescriptor:
    key = (width, height)
    if key not in _HOG_CACHE:
        _HOG_CACHE[key] = cv2.HOGDescriptor(
            (width, height), (BLOCK, BLOCK), (BLOCK, BLOCK), (CELL, CELL), NBINS
        )
    return _HOG_CACHE[key]


def patch_vector(
    frame: np.ndarray, bbox_px: tuple[int, int, int, int], shift: tuple[int, int] = (0, 0)
) -> np.ndarray:
    """HOG vector of a patch rectangle of a working-resolution luma frame (§6, eq. 3.17).

    The rectangle ``bbox_px = (y0, x0, y1, x1)`` (multiples of 32 px) is moved by ``shift =
    (Δrow, Δcol)`` and clipped into the frame (at a border the window slides inward, so every
    version has the full size); OpenCV's HOG (8 px cells, 9 unsigned bins, 32 px blocks without
    overlap, L2-Hys per block) is computed on that window with one pixel of real context around
    it (so gradients at the window edge are those of the frame). The concatenated block vectors
    are L2-normalized: the cosine similarity of two patch vectors is their dot product.

    Args:
        frame: ``(h, w) uint8`` at working resolution (640 x 480 by default).
        bbox_px: patch rectangle; ``shift``: offset applied to it.

    Returns:
        ``(dim,) float32`` unit vector, ``dim = 144 · (y1 − y0)/32 · (x1 − x0)/32``.
    """
    y0, x0, y1, x1 = bbox_px
    h, w = y1 - y0, x1 - x0
    if h <= 0 or w <= 0 or h % BLOCK or w % BLOCK:
        raise ValueError(f"patch rectangle {bbox_px} must have sides that are multiples of {BLOCK}")
    fh, fw = frame.shape[:2]
    if h > fh or w > fw:
        raise ValueError(f"patch {w}x{h} does not fit a {fw}x{fh} frame")
    top = int(np.clip(y0 + shift[0], 0, fh - h))
    left = int(np.clip(x0 + shift[1], 0, fw - w))
    # One pixel of context where the frame has it; the window starts at (pad_top, pad_left).
    pt, pl = (1 if top > 0 else 0), (1 if left > 0 else 0)
    pb, pr = (1 if top + h < fh else 0), (1 if left + w < fw else 0)
    crop = np.ascontiguousarray(frame[top - pt : top + h + pb, left - pl : left + w + pr])
    vec = np.asarray(_hog_for(w, h).compute(crop, (BLOCK, BLOCK), (0, 0), ((pl, pt),))).ravel()
    norm = float(np.linalg.norm(vec))
    return (vec / norm if norm > 0 else vec).astype(np.float32)


# ---- motion types (§2), shared by the offline builder and the online tracker ----------------

MOTION_NORMAL, MOTION_DEAD_SLOW, MOTION_STOP, MOTION_TUNNEL = (
    "normal",
    "dead_slow",
    "stop",
    "tunnel",
)


def tube_smooth(d: np.ndarray, window: int, causal: bool) -> np.ndarray:
    """``d_{i,tube}``: mean of ``d`` over a window of frames around ``i`` (§2), NaN-aware.

    Args:
        d: ``(n,)`` motion-region APD per frame (NaN where undefined, e.g. the first frame).
        window: number of frames averaged (>= 1).
        causal: ``True`` = frames ``i − window + 1 .. i`` (online); ``False`` = centred on ``i``
            (offline; ``window // 2`` before, the rest after), clipped at the ends.

    Returns:
        ``(n,) float32``; NaN only where the whole window is NaN.
    """
    x = np.asarray(d, np.float64)
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    valid = np.isfinite(x)
    c_sum = np.concatenate(([0.0], np.cumsum(np.where(valid, x, 0.0))))
    c_cnt = np.concatenate(([0], np.cumsum(valid)))
    n = x.shape[0]
    idx = np.arange(n)
    if causal:
        lo, hi = np.maximum(idx - window + 1, 0), idx + 1
    else:
        lo = np.maximum(idx - window // 2, 0)
        hi = np.minimum(lo + window, n)
        lo = np.maximum(hi - window, 0)
    cnt = c_cnt[hi] - c_cnt[lo]
    out = np.full(n, np.nan)
    np.divide(c_sum[hi] - c_sum[lo], cnt, out=out, where=cnt > 0)
    return out.astype(np.float32)


def classify_motion(
    d_tube: np.ndarray,
    t_stop: float,
    t_dead_slow: float,
    mean_intensity: np.ndarray | None = None,
    t_tunnel: float | None = None,
) -> list[str]:
    """Motion type per frame (§2): ``d_tube < T_stop`` → stop, ``< T_dead-slow`` → dead_slow,
    else normal; a frame darker than ``t_tunnel`` (mean intensity) is ``tunnel`` (it carries no
    features and is treated like a stop). NaN ``d_tube`` (no previous frame) counts as normal.
    """
    if not t_stop <= t_dead_slow:
        raise ValueError(f"need T_stop <= T_dead-slow, got {t_stop} > {t_dead_slow}")
    d = np.asarray(d_tube, np.float64)
    out = np.full(d.shape[0], MOTION_NORMAL, dtype=object)
    out[d < t_dead_slow] = MOTION_DEAD_SLOW
    out[d < t_stop] = MOTION_STOP
    if mean_intensity is not None and t_tunnel is not None:
        out[np.asarray(mean_intensity) < t_tunnel] = MOTION_TUNNEL
    return [str(v) for v in out]
