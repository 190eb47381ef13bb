"""Aligning a matched reference frame to a query frame of another traversal.

Two views of one place from two drives differ by the camera's pose (a lateral offset, a few
decimetres along the route, a little yaw) and by their appearance (sun, dusk, night, weather).
The alignment works on a low-resolution pair (``width`` px wide) in two steps:

1. a **homography** from binary features (ORB or AKAZE, OpenCV) on contrast-equalized luma,
   ratio-tested and fitted by RANSAC (USAC MAGSAC where OpenCV has it); it takes out the yaw
   and the bulk of the forward offset; optionally (``ecc``) refined by ECC (Evangelidis &
   Psarakis 2008, :func:`cv2.findTransformECC`) on the contrast-normalized pair over the
   unmasked pixels — all pixels vote, not only the features that survive the hole;
2. a **dense residual flow** (OpenCV's DIS optical flow) between the query and the
   homography-warped reference, both *locally contrast-normalized* so that a change of light
   looks like no motion; it takes out the parallax a plane cannot (near facades, kerbs, poles).

Pixels the caller marks as unreliable (a hole to fill, known objects of the reference) are left
out of the feature fit, and their flow — grown by ``hole_margin_px``, where DIS patches still
see the object — is replaced by one carried in from their surroundings (``hole_flow``), so a
removed car is filled with the background that *surrounds* it in the reference, not with
whatever DIS matched the car to:

* ``spread`` — normalized convolution at growing scales (:func:`fill_field`): a weighted mean
  of the nearest known flow;
* ``membrane`` — harmonic interpolation (:func:`membrane_fill`): linear between the sides of
  the hole, as the parallax of a slanted plane is;
* ``edge`` — the known correspondences are interpolated over the *reference* image, along its
  edges (EpicFlow's edge-aware interpolation, Revaud et al. 2015, OpenCV ``ximgproc``), and the
  result is inverted for the hole by fixed-point iteration: a tree trunk half hidden by a bus
  keeps the parallax of its visible half instead of taking that of the facade around the bus.

The defaults here are the map-difference masks' (:mod:`tubeloc.clean.mapdiff`); the
reference fill sets its own (:class:`tubeloc.clean.fill.ReferenceFillConfig`).

The result maps every query pixel to a reference position at full resolution
(:class:`Alignment`: ``map_x``, ``map_y`` for :func:`cv2.remap`) and says where the reference
covers the query (:meth:`Alignment.warp` returns the warped reference and its coverage).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

__all__ = [
    "HOLE_FLOWS",
    "AlignConfig",
    "Alignment",
    "align",
    "fill_field",
    "local_normalize",
    "membrane_fill",
    "to_gray",
]

log = logging.getLogger(__name__)
_cv: Any = cv2  # OpenCV's stubs lack some contrib names and overloads


HoleFlow = Literal["spread", "membrane", "edge"]
HOLE_FLOWS = ("spread", "membrane", "edge")


@dataclass(frozen=True)
class AlignConfig:
    """How a reference frame is aligned to a query frame (module docstring)."""

    width: int = 320  # working width in px (height by aspect); chosen: 12 ms DIS, enough texture
    features: Literal["orb", "akaze"] = "orb"  # binary features (OpenCV); ORB is 3x faster
    n_features: int = 2000  # ORB features per image (OpenCV's default is 500; more for RANSAC)
    ratio: float = 0.8  # Lowe's ratio test on the two nearest Hamming neighbours
    min_inliers: int = 20  # fewer RANSAC inliers: identity instead of a homography
    ransac_px: float = 3.0  # RANSAC reprojection threshold at the working width
    flow: bool = True  # dense residual flow after the homography (parallax)
    flow_preset: Literal["ultrafast", "fast", "medium"] = "medium"  # DIS preset (OpenCV)
    normalize_sigma: float = 4.0  # local contrast normalization window (px at working width)
    hole_flow: HoleFlow = "spread"  # how the flow is carried into masked pixels (see module)
    hole_margin_px: int = 2  # masked pixels grown by this (working width) before the flow fill
    ecc: bool = False  # refine the homography by ECC on the unmasked pixels (after RANSAC)

    def __post_init__(self) -> None:
        if self.width < 32:
            raise ValueError(f"width must be >= 32, got {self.width}")
        if self.features not in ("orb", "akaze"):
            raise ValueError(f"features must be 'orb' or 'akaze', got {self.features!r}")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.n_features < 10 or self.min_inliers < 4:
            raise ValueError("n_features must be >= 10 and min_inliers >= 4")
        if self.flow_preset not in ("ultrafast", "fast", "medium"):
            raise ValueError(f"unknown flow_preset {self.flow_preset!r}")
        if self.ransac_px <= 0 or self.normalize_sigma <= 0:
            raise ValueError("ransac_px and normalize_sigma must be > 0")
        if self.hole_flow not in HOLE_FLOWS:
            raise ValueError(f"hole_flow must be one of {HOLE_FLOWS}, got {self.hole_flow!r}")
        if self.hole_margin_px < 0:
            raise ValueError(f"hole_margin_px must be >= 0, got {self.hole_margin_px}")


@dataclass
class Alignment:
    """Where each query pixel is in the reference (full resolution).

    Attributes:
        map_x, map_y: ``(H, W) float32`` reference column / row of every query pixel (for
            :func:`cv2.remap`), in the reference's own pixel grid.
        homography: ``(3, 3) float64`` query → reference at full resolution (identity when the
            fit failed).
        inliers: RANSAC inliers of the homography (0 when it failed).
        reference_shape: ``(h, w)`` of the reference frame.
    """

    map_x: np.ndarray
    map_y: np.ndarray
    homography: np.ndarray
    inliers: int
    reference_shape: tuple[int, int]

    def warp(
        self, reference: np.ndarray, reference_valid: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The reference seen from the query: ``(warped, covered)``.

        Args:
            reference: ``(h, w)`` or ``(h, w, c)`` image in the reference's grid.
            reference_valid: ``bool (h, w)``, False where the reference must not be used (its own
                objects); ``None`` = everywhere.

        Returns:
            ``warped`` in the query's grid (same dtype) and ``covered``, ``bool (H, W)``: the
            query pixel maps inside the reference and onto a valid reference pixel.
        """
        if reference.shape[:2] != self.reference_shape:
            raise ValueError(
                f"reference is {reference.shape[:2]}, the alignment was made for "
                f"{self.reference_shape}"
            )
        warped = cv2.remap(
            reference, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        h, w = self.reference_shape
        inside = (self.map_x >= 0) & (self.map_x <= w - 1) & (self.map_y >= 0)
        inside &= self.map_y <= h - 1
        if reference_valid is not None:
            valid = cv2.remap(
                reference_valid.astype(np.uint8),
                self.map_x,
                self.map_y,
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            inside &= valid > 0
        return warped, inside


def to_gray(image: np.ndarray) -> np.ndarray:
    """``uint8`` luma of a 2-D or 3-channel image (channel order does not matter much here)."""
    if image.ndim == 2:
        return image if image.dtype == np.uint8 else np.clip(image, 0, 255).astype(np.uint8)
    gray = cv2.cvtColor(np.ascontiguousarray(image[:, :, :3]), cv2.COLOR_BGR2GRAY)
    return np.asarray(gray)


def local_normalize(gray: np.ndarray, sigma: float) -> np.ndarray:
    """Local contrast normalization ``(x − G∗x) / sqrt(G∗(x − G∗x)² + ε)``, float32.

    Invariant to a locally constant gain and offset of the light, so two traversals under other
    light look alike where their content is the same.
    """
    x = gray.astype(np.float32)
    mean = cv2.GaussianBlur(x, (0, 0), sigma)
    centred = x - mean
    var = cv2.GaussianBlur(centred * centred, (0, 0), sigma)
    return centred / np.sqrt(var + 4.0)  # ε: a std of 2 grey levels (sensor noise)


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur; one of ``sigma >= 8`` on a 4x smaller copy (a blur that wide has no
    detail a 4x grid loses; ~10x faster). Shape and channels as ``image``."""
    h, w = image.shape[:2]
    if sigma < 8.0 or min(h, w) < 32:
        out = cv2.GaussianBlur(image, (0, 0), sigma)
    else:
        small = cv2.resize(image, (max(1, w // 4), max(1, h // 4)), interpolation=cv2.INTER_AREA)
        out = cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma / 4), (w, h))
    out = np.asarray(out, np.float32)
    return out[..., None] if out.ndim == 2 and image.ndim == 3 else out


def _fill_inputs(
    field: np.ndarray, known: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The fills' common start: ``field`` as float32, ``known`` as bool, and the answer when
    there is nothing to fill (a copy: every pixel known) or nothing to fill from (zeros)."""
    field = np.asarray(field, np.float32)
    known = np.asarray(known, bool)
    if known.all():
        return field, known, field.copy()
    if not known.any():
        return field, known, np.zeros_like(field)
    return field, known, None


def fill_field(
    field: np.ndarray, known: np.ndarray, sigmas: tuple[float, ...] = (2.0, 6.0, 18.0, 54.0)
) -> np.ndarray:
    """Replace the values of ``field`` where ``known`` is False by those of their surroundings.

    Normalized convolution (Knutsson & Westin 1993) at growing Gaussian scales: each unknown
    pixel takes the weighted mean of the known ones at the smallest scale whose support reaches
    it (weight sum above 5 % of a full neighbourhood); what no scale reaches takes the mean of
    all known values.

    Args:
        field: ``(H, W)`` or ``(H, W, c)`` float32.
        known: ``bool (H, W)``.

    Returns:
        float32 array like ``field``; known pixels unchanged.
    """
    field, known, trivial = _fill_inputs(field, known)
    if trivial is not None:
        return trivial
    out = field.copy()
    weight = known.astype(np.float32)
    values = field * (weight[..., None] if field.ndim == 3 else weight)
    todo = ~known
    for sigma in sigmas:
        w = _blur(weight, sigma)
        v = _blur(values, sigma)
        if v.ndim == 2 and field.ndim == 3:
            v = v[..., None]
        ok = todo & (w > 0.05)
        if ok.any():
            denom = w[ok][..., None] if field.ndim == 3 else w[ok]
            out[ok] = v[ok] / denom
            todo &= ~ok
        if not todo.any():
            return out
    mean = field[known].mean(axis=0)
    out[todo] = mean
    return out


def membrane_fill(field: np.ndarray, known: np.ndarray, iterations: int = 40) -> np.ndarray:
    """Harmonic (membrane) interpolation: unknown pixels of ``field`` solve Laplace's equation
    with the known pixels as boundary values (coarse to fine: the solution of a 2x smaller
    problem starts each level, then ``iterations`` Jacobi sweeps).

    Unlike :func:`fill_field` (a weighted mean whose scale jumps with the distance to the
    boundary), the membrane varies linearly between opposite sides of a hole, as the flow of a
    slanted plane (the road, a facade) seen across a parallax does.

    Args:
        field: ``(H, W)`` or ``(H, W, c)`` float32.
        known: ``bool (H, W)``.

    Returns:
        float32 array like ``field``; known pixels unchanged.
    """
    field, known, trivial = _fill_inputs(field, known)
    if trivial is not None:
        return trivial
    squeeze = field.ndim == 2
    values = field[..., None] if squeeze else field
    out = _membrane(values, known, iterations)
    return out[..., 0] if squeeze else out


def _membrane(values: np.ndarray, known: np.ndarray, iterations: int) -> np.ndarray:
    h, w = known.shape
    unknown = ~known
    if min(h, w) > 16 and unknown.mean() > 0.002:
        # the coarser problem: known where any known pixel falls in the 2x2 block
        size = ((w + 1) // 2, (h + 1) // 2)
        weight = known.astype(np.float32)
        sv = cv2.resize(values * weight[..., None], size, interpolation=cv2.INTER_AREA)
        sw = cv2.resize(weight, size, interpolation=cv2.INTER_AREA)
        sv = sv.reshape(size[1], size[0], -1)
        small_known = sw > 0.2
        small = np.zeros_like(sv)
        small[small_known] = sv[small_known] / sw[small_known, None]
        coarse = _membrane(small, small_known, iterations)
        start = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, -1)
    else:
        start = np.broadcast_to(values[known].mean(axis=0), values.shape).copy()
    out = np.where(known[..., None], values, start).astype(np.float32)
    kernel = np.array([[0, 0.25, 0], [0.25, 0, 0.25], [0, 0.25, 0]], np.float32)
    fixed = known[..., None]
    for _ in range(iterations):
        avg = cv2.filter2D(out, -1, kernel, borderType=cv2.BORDER_REPLICATE)
        out = np.where(fixed, values, avg.reshape(out.shape))
    return out


def _edge_fill(
    mapped: np.ndarray, known: np.ndarray, guide: np.ndarray, step: int = 3, sweeps: int = 8
) -> np.ndarray:
    """Hole positions from the *reference's* edges (EpicFlow's edge-aware interpolation,
    Revaud et al. 2015, OpenCV ``ximgproc``): the known query → reference correspondences are
    interpolated over the reference image as a reference → query displacement, geodesically
    along its edges (a tree trunk half hidden by a bus takes the parallax of its visible half,
    not that of the facade around the bus), then inverted for the hole pixels by fixed-point
    iteration ``p_r ← p_q − D(p_r)`` started at ``mapped``. ``guide``: the reference at the
    working size (uint8, 1 or 3 channels)."""
    hq, wq = known.shape
    rows, cols = np.mgrid[0:hq:step, 0:wq:step]
    rows, cols = rows.ravel(), cols.ravel()
    pos = mapped[rows, cols]
    ok = known[rows, cols] & (pos[:, 0] >= 0) & (pos[:, 0] <= wq - 1)
    ok &= (pos[:, 1] >= 0) & (pos[:, 1] <= hq - 1)
    # OpenCV's interpolator keeps one seed per reference pixel and reads the K nearest seeds of
    # every seed without checking that K exist (fewer: an out-of-bounds read, a crash): one
    # correspondence per rounded reference pixel, and K no larger than their number.
    pos, cols, rows = pos[ok], cols[ok], rows[ok]
    seed = np.minimum((pos + 0.5).astype(np.int64), [wq - 1, hq - 1])
    _, first = np.unique(seed[:, 1] * wq + seed[:, 0], return_index=True)
    if len(first) < 16:
        return mapped
    ref_points = np.ascontiguousarray(pos[first], np.float32)
    query_points = np.stack([cols[first], rows[first]], axis=1).astype(np.float32)
    interpolator = _cv.ximgproc.createEdgeAwareInterpolator()
    interpolator.setK(min(128, len(first)))  # 128: OpenCV's default
    interpolator.setUsePostProcessing(False)
    guide = np.ascontiguousarray(guide)
    forward = interpolator.interpolate(guide, ref_points, guide, query_points)  # D(p_r)
    unknown = ~known[..., None]
    cols_f, rows_f = np.meshgrid(np.arange(wq, dtype=np.float32), np.arange(hq, dtype=np.float32))
    target = np.stack([cols_f, rows_f], axis=-1)
    p = mapped.copy()
    for _ in range(sweeps):
        d = cv2.remap(
            forward, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        p = np.where(unknown, 0.5 * p + 0.5 * (target - d), mapped)  # damped: small folds
    return p.astype(np.float32)


def _working(image: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    gray = to_gray(image)
    h, w = gray.shape
    scale = min(1.0, width / w)
    if scale < 1.0:
        size = (max(8, round(w * scale)), max(8, round(h * scale)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    return gray, scale


def _mask_at(mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask, bool)
    if m.shape != shape:
        m = cv2.resize(m.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        m = m > 0
    return m


def _features(config: AlignConfig) -> Any:
    if config.features == "akaze":
        return _cv.AKAZE_create()
    return _cv.ORB_create(nfeatures=config.n_features, fastThreshold=7)


def _homography(
    query: np.ndarray,
    reference: np.ndarray,
    query_mask: np.ndarray | None,
    reference_mask: np.ndarray | None,
    config: AlignConfig,
) -> tuple[np.ndarray, int]:
    """Query → reference homography at working resolution (identity, 0 when it fails)."""
    clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(4, 4))
    q, r = clahe.apply(query), clahe.apply(reference)
    detector = _features(config)
    qm = None if query_mask is None else (~query_mask).astype(np.uint8) * 255
    rm = None if reference_mask is None else (~reference_mask).astype(np.uint8) * 255
    kq, dq = detector.detectAndCompute(q, qm)
    kr, dr = detector.detectAndCompute(r, rm)
    identity = np.eye(3)
    if dq is None or dr is None or len(kq) < config.min_inliers or len(kr) < 2:
        return identity, 0
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = matcher.knnMatch(dq, dr, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < config.ratio * p[1].distance]
    if len(good) < config.min_inliers:
        return identity, 0
    src = np.array([kq[m.queryIdx].pt for m in good], np.float32)
    dst = np.array([kr[m.trainIdx].pt for m in good], np.float32)
    method = int(getattr(cv2, "USAC_MAGSAC", cv2.RANSAC))
    H, inl = _cv.findHomography(src, dst, method, config.ransac_px, maxIters=2000)
    n_in = int(inl.sum()) if inl is not None else 0
    if H is None or n_in < config.min_inliers or not np.isfinite(H).all():
        return identity, 0
    # A homography that folds or shrinks the view by more than 2x is a wrong fit.
    corners = np.array(
        [[0, 0], [q.shape[1], 0], [q.shape[1], q.shape[0]], [0, q.shape[0]]], np.float32
    )
    warped = cv2.perspectiveTransform(corners[None], H)[0]
    area = cv2.contourArea(warped)
    full = q.shape[0] * q.shape[1]
    if not 0.5 * full < area < 2.0 * full or not cv2.isContourConvex(warped):
        return identity, 0
    return H, n_in


def _ecc(
    query: np.ndarray,
    reference: np.ndarray,
    H: np.ndarray,
    query_mask: np.ndarray | None,
    sigma: float,
) -> np.ndarray:
    """``H`` refined by ECC (Evangelidis & Psarakis 2008) on the contrast-normalized pair, over
    the unmasked query pixels; ``H`` itself when ECC does not converge."""
    q = local_normalize(query, sigma)
    r = local_normalize(reference, sigma)
    mask = None if query_mask is None else (~query_mask).astype(np.uint8)
    # ECC warps its input into the template's grid by the inverse map: template = query.
    warp = np.asarray(H, np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-5)
    try:
        _, refined = _cv.findTransformECC(q, r, warp, cv2.MOTION_HOMOGRAPHY, criteria, mask, 5)
    except cv2.error:
        return H
    refined = np.asarray(refined, np.float64)
    if not np.isfinite(refined).all():
        return H
    return refined / refined[2, 2]


_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def _normalized_u8(gray: np.ndarray, sigma: float) -> np.ndarray:
    n = local_normalize(gray, sigma)
    return np.clip(n * 40.0 + 128.0, 0, 255).astype(np.uint8)


def align(
    query: np.ndarray,
    reference: np.ndarray,
    config: AlignConfig | None = None,
    *,
    query_mask: np.ndarray | None = None,
    reference_mask: np.ndarray | None = None,
) -> Alignment:
    """Align ``reference`` to ``query`` (module docstring).

    Args:
        query: ``(H, W)`` or ``(H, W, 3)`` uint8 query frame (full resolution).
        reference: ``(h, w)`` or ``(h, w, 3)`` uint8 reference frame (any size, e.g. a
            thumbnail of the route map).
        config: settings (defaults: :class:`AlignConfig`).
        query_mask: ``bool (H, W)`` pixels of the query not to align on (a hole, an object);
            their flow comes from their surroundings.
        reference_mask: ``bool (h, w)`` pixels of the reference not to align on.

    Returns:
        The :class:`Alignment` (full query resolution, reference pixel grid).
    """
    config = config or AlignConfig()
    if query.ndim not in (2, 3) or reference.ndim not in (2, 3):
        raise ValueError(f"expected images, got shapes {query.shape} and {reference.shape}")
    H_full, W_full = query.shape[:2]
    h_ref, w_ref = reference.shape[:2]
    q, _ = _working(query, config.width)
    # The reference at the query's working size, so that one homography relates the two grids.
    r = cv2.resize(to_gray(reference), (q.shape[1], q.shape[0]), interpolation=cv2.INTER_AREA)
    qm = _mask_at(query_mask, q.shape)
    rm = _mask_at(reference_mask, r.shape)
    H, inliers = _homography(q, r, qm, rm, config)
    if config.ecc:
        H = _ecc(q, r, H, qm, config.normalize_sigma)
    hq, wq = q.shape
    cols, rows = np.meshgrid(np.arange(wq, dtype=np.float32), np.arange(hq, dtype=np.float32))
    pts = np.stack([cols, rows], axis=-1).reshape(-1, 1, 2)
    mapped = cv2.perspectiveTransform(pts, H).reshape(hq, wq, 2).astype(np.float32)
    if config.flow:
        warped = cv2.remap(
            r, mapped[..., 0], mapped[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        dis = _cv.DISOpticalFlow_create(_DIS_PRESETS[config.flow_preset])
        flow = dis.calc(
            _normalized_u8(q, config.normalize_sigma),
            _normalized_u8(warped, config.normalize_sigma),
            None,
        )
        unknown = np.zeros((hq, wq), bool) if qm is None else qm.copy()
        if rm is not None:
            unknown |= (
                cv2.remap(rm.astype(np.uint8), mapped[..., 0], mapped[..., 1], cv2.INTER_NEAREST)
                > 0
            )
        if unknown.any() and config.hole_flow == "spread":
            m = config.hole_margin_px
            grown = cv2.dilate(unknown.astype(np.uint8), np.ones((2 * m + 1,) * 2, np.uint8)) > 0
            flow = fill_field(flow, ~grown)
        elif unknown.any():
            m = config.hole_margin_px
            grown = cv2.dilate(unknown.astype(np.uint8), np.ones((2 * m + 1,) * 2, np.uint8)) > 0
            flow = membrane_fill(flow, ~grown)
        # mapped(p + flow(p)): the residual moves the point in the warped reference's grid.
        total_x = cv2.remap(
            mapped[..., 0],
            cols + flow[..., 0],
            rows + flow[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        total_y = cv2.remap(
            mapped[..., 1],
            cols + flow[..., 0],
            rows + flow[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        mapped = np.stack([total_x, total_y], axis=-1).astype(np.float32)
        if config.hole_flow == "edge" and unknown.any():
            guide = reference if reference.ndim == 2 else reference[:, :, :3]
            guide = cv2.resize(guide, (wq, hq), interpolation=cv2.INTER_AREA)
            mapped = _edge_fill(mapped, ~grown, guide)
    # Working grid → full query grid; working reference grid → the reference's own grid.
    sx_ref, sy_ref = w_ref / wq, h_ref / hq
    if (hq, wq) != (H_full, W_full):
        mapped = np.asarray(
            cv2.resize(mapped, (W_full, H_full), interpolation=cv2.INTER_LINEAR), np.float32
        )
    # pixel centres: working coordinate c covers full-res (c + 0.5) * s - 0.5
    map_x = (mapped[..., 0] + 0.5) * sx_ref - 0.5
    map_y = (mapped[..., 1] + 0.5) * sy_ref - 0.5
    S_q = np.diag([wq / W_full, hq / H_full, 1.0])
    S_r = np.diag([sx_ref, sy_ref, 1.0])
    H_full_res = S_r @ H @ S_q
    return Alignment(
        map_x.astype(np.float32), map_y.astype(np.float32), H_full_res, inliers, (h_ref, w_ref)
    )
