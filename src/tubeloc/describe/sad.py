"""SeqSLAM's whole-image descriptor: a tiny, patch-normalized thumbnail (``baselines.md`` step 1).

Milford & Wyeth, "SeqSLAM: Visual route-based navigation for sunny summer days and stormy winter
nights", ICRA 2012; defaults of OpenSeqSLAM (Sünderhauf et al., 2013). Pipeline per frame:

1. luma ``uint8`` (a 3-channel BGR frame is converted);
2. optional CLAHE on the *full-size* frame (``clahe_stage = "full"``);
3. resize to ``size`` = ``(width, height)``, 64 × 32 by default (OpenSeqSLAM; the source study
   used 64 × 48), with ``interpolation``;
4. optional CLAHE on the thumbnail (``clahe_stage = "small"``: what public C++ SeqSLAM ports do);
5. patch normalization with side ``patch`` (8): see :func:`patch_normalize`.

Compared with the metric ``"l1"`` (mean absolute difference over the ``width · height`` values,
eq. 3.1 / SeqSLAM's sum of absolute differences divided by the pixel count). Stored as ``uint8``:
``minmax`` maps each patch to 0..255, ``zscore`` stores ``128 + zscore_scale · z`` clipped to
0..255. Measured (one core, 2048 values): a distance row costs 2.2 / 13 ms at 1k / 10k references
in ``uint8`` (OpenCV's SIMD ``absdiff`` path of :func:`tubeloc.describe.base.l1_distances`)
against 8.9 / 88 ms in ``float32``, at a quarter of the memory.

The patch normalization here (:func:`patch_normalize`, with the z-score mode) does what
``tubeloc.describe.lowres.patch_normalize`` does in its min-max mode; they were written in
parallel and should be merged into one shared helper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from tubeloc.describe import DESCRIPTORS
from tubeloc.describe.base import DescriptorBase
from tubeloc.imageops import as_luma, resize_to

PatchNorm = Literal["minmax", "zscore", "none"]


@dataclass(frozen=True)
class SadConfig:
    """Settings of the ``sad`` descriptor (defaults: OpenSeqSLAM unless noted)."""

    # Thumbnail (width, height): 64 x 32 in OpenSeqSLAM; 64 x 48 in the source study.
    size: tuple[int, int] = (64, 32)
    # Resize kernel; "area", OpenCV's closest to OpenSeqSLAM's lanczos3 (measured: results §8.4).
    interpolation: Literal["area", "linear", "cubic", "lanczos", "nearest"] = "area"
    # Contrast-limited adaptive histogram equalization (not in OpenSeqSLAM; C++ ports use it).
    clahe: bool = False
    # CLAHE clip limit (OpenCV's default 40; the C++ reference run used 20).
    clahe_clip: float = 40.0
    # CLAHE tile grid (columns, rows); OpenCV's default 8 x 8.
    clahe_tiles: tuple[int, int] = (8, 8)
    # Where CLAHE runs: on the thumbnail ("small", C++ ports) or on the full frame ("full").
    clahe_stage: Literal["small", "full"] = "small"
    # Patch side of the normalization, in thumbnail pixels (OpenSeqSLAM: 8).
    patch: int = 8
    # Patch normalization (patch_normalize); "minmax" = OpenSeqSLAM mode 0 (measured: results §8.4).
    patch_norm: PatchNorm = "minmax"
    # zscore only: grey levels per standard deviation in the stored uint8 (128 + scale * z).
    zscore_scale: float = 32.0

    def __post_init__(self) -> None:
        w, h = self.size
        if w <= 0 or h <= 0:
            raise ValueError(f"size must be positive, got {self.size}")
        if self.patch <= 0 or (self.patch_norm != "none" and (w % self.patch or h % self.patch)):
            raise ValueError(
                f"size {w}x{h} must be a multiple of patch {self.patch} for patch normalization"
            )
        if self.clahe_clip <= 0 or min(self.clahe_tiles) <= 0:
            raise ValueError("clahe_clip and clahe_tiles must be positive")
        if self.zscore_scale <= 0:
            raise ValueError(f"zscore_scale must be positive, got {self.zscore_scale}")


def patch_normalize(
    image: np.ndarray, side: int, mode: PatchNorm = "minmax", zscore_scale: float = 32.0
) -> np.ndarray:
    """Normalize every ``side × side`` patch of ``image`` independently (vectorized).

    Shared building block of SeqSLAM and FMPR (``fmpr.md`` §1):

    * ``"minmax"``: ``255 · (p − min p) / (max p − min p)``, rounded; a flat patch becomes 0.
    * ``"zscore"``: ``128 + zscore_scale · (p − mean p) / std p`` (population std), rounded and
      clipped to 0..255; a flat patch becomes 128.
    * ``"none"``: the image unchanged.

    Args:
        image: ``(h, w)`` ``uint8`` or float, ``h`` and ``w`` multiples of ``side``.
        side: patch side in pixels.
        mode: see above.
        zscore_scale: grey levels per standard deviation (``"zscore"``).

    Returns:
        ``(h, w) uint8``.

    Raises:
        ValueError: a size that is not a multiple of ``side``, or an unknown mode.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"expected a 2-D image, got shape {img.shape}")
    if mode == "none":
        return img if img.dtype == np.uint8 else np.clip(np.rint(img), 0, 255).astype(np.uint8)
    h, w = img.shape
    if side <= 0 or h % side or w % side:
        raise ValueError(f"image {w}x{h} is not a multiple of patch side {side}")
    blocks = img.astype(np.float32).reshape(h // side, side, w // side, side)
    if mode == "minmax":
        lo = blocks.min(axis=(1, 3), keepdims=True)
        span = blocks.max(axis=(1, 3), keepdims=True) - lo
        scale = np.divide(255.0, span, out=np.zeros_like(span), where=span > 0)
        out = (blocks - lo) * scale
    elif mode == "zscore":
        mean = blocks.mean(axis=(1, 3), keepdims=True)
        std = blocks.std(axis=(1, 3), keepdims=True)
        scale = np.divide(zscore_scale, std, out=np.zeros_like(std), where=std > 1e-6)
        out = 128.0 + (blocks - mean) * scale
    else:
        raise ValueError(f"unknown patch normalization {mode!r} (valid: minmax, zscore, none)")
    return np.clip(np.rint(out), 0, 255).astype(np.uint8).reshape(h, w)


@DESCRIPTORS.register("sad", config=SadConfig)
class SadDescriptor(DescriptorBase):
    """SeqSLAM thumbnail: resize, optional CLAHE, patch normalization; compared by l1 (SAD).

    ``dim = width · height`` ``uint8`` values. Cost per frame: one resize of the full frame
    (plus a full-size CLAHE when ``clahe_stage = "full"``) and O(dim) for the rest.
    """

    metric = "l1"

    def __init__(self, config: SadConfig | None = None) -> None:
        super().__init__(config or SadConfig())
        w, h = self.config.size
        self.dim = w * h
        self.dtype = np.dtype(np.uint8)
        # Constructors only store small state; a CLAHE object is cheap and not thread-safe.
        self._clahe = (
            cv2.createCLAHE(self.config.clahe_clip, tuple(self.config.clahe_tiles))
            if self.config.clahe
            else None
        )

    def thumbnail(self, frame: np.ndarray) -> np.ndarray:
        """The ``(height, width) uint8`` thumbnail before patch normalization."""
        cfg = self.config
        luma = as_luma(frame)
        if self._clahe is not None and cfg.clahe_stage == "full":
            luma = self._clahe.apply(luma)
        small = resize_to(luma, cfg.size, cfg.interpolation)
        if self._clahe is not None and cfg.clahe_stage == "small":
            small = self._clahe.apply(small)
        return small

    def describe(self, frame: np.ndarray) -> np.ndarray:
        """``(dim,) uint8`` descriptor of one frame."""
        cfg = self.config
        return patch_normalize(
            self.thumbnail(frame), cfg.patch, cfg.patch_norm, cfg.zscore_scale
        ).reshape(-1)


@dataclass(frozen=True)
class SadPeerConfig(SadConfig):
    """``sad_peer``: the thumbnail of public C++ SeqSLAM ports (``seqslam_peer``'s descriptor).

    64 x 32 by linear resize, CLAHE (clip 20, OpenCV's default 8 x 8 tiles) on the thumbnail,
    no patch normalization: ``tubeloc.match.seqslam.REFERENCE_RUN["sad"]``.
    """

    interpolation: Literal["area", "linear", "cubic", "lanczos", "nearest"] = "linear"
    clahe: bool = True
    clahe_clip: float = 20.0
    patch_norm: PatchNorm = "none"


@DESCRIPTORS.register("sad_peer", config=SadPeerConfig)
class SadPeerDescriptor(SadDescriptor):
    """SeqSLAM's thumbnail with the C++ ports' CLAHE (8 x 8 tiles on the 64 x 32 thumbnail)."""
