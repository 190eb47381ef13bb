"""Classical inpainting peers (``eval.md``): OpenCV Telea / Navier–Stokes, skimage biharmonic.

Each is registered in ``CLASSICAL`` with a frozen config and has the same callable interface as
the deep inpainters of :mod:`tubeloc.inpaint.deep`: attributes ``name``, ``native_size`` (``None``:
any size works directly) and ``multiple`` (1), and
``__call__(images float32 (B, H, W, 3) RGB [0, 1], masks bool (B, H, W)) -> float32 (B, H, W, 3)``
with the valid pixels copied back exactly.

* ``telea`` — Telea 2004, "An image inpainting technique based on the fast marching method"
  (``cv2.inpaint(..., cv2.INPAINT_TELEA)``).
* ``ns`` — Bertalmío, Bertozzi, Sapiro 2001, "Navier–Stokes, fluid dynamics, and image and video
  inpainting" (``cv2.INPAINT_NS``).
* ``biharmonic`` — Damelin & Hoang 2018, biharmonic-equation inpainting
  (``skimage.restoration.inpaint_biharmonic``, one channel axis, independent hole regions solved
  separately).
* ``shiftmap`` — He & Sun 2012, "Statistics of patch offsets for image completion": exemplar-based
  completion by a graph-cut over the dominant patch offsets (OpenCV contrib
  ``xphoto.inpaint(..., INPAINT_SHIFTMAP)``, on CIE Lab as its documentation asks).
* ``fsr`` — Genser, Seiler, Kaup 2018, "Frequency selective reconstruction" (OpenCV contrib
  ``xphoto.inpaint(..., INPAINT_FSR_FAST)``; ``quality = "best"`` is about 30x slower).

The two exemplar methods need OpenCV's contrib modules (``opencv-contrib-python-headless``, the
core dependency); with a plain OpenCV build they raise a :class:`~tubeloc.errors.DataError`.

OpenCV's ``inpaint`` works on 8-bit images, so Telea / NS fill the hole from the image rounded to
8 bits; the valid pixels of the returned image are the caller's exact float values. An image with
no valid pixel at all (a tile inside a large hole) is filled with mid-gray.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from tubeloc.registry import Registry

__all__ = [
    "CLASSICAL",
    "BiharmonicConfig",
    "BiharmonicInpainter",
    "FsrConfig",
    "FsrInpainter",
    "OpenCVConfig",
    "OpenCVInpainter",
    "ShiftMapConfig",
    "ShiftMapInpainter",
    "check_batch",
]

CLASSICAL: Registry[Any] = Registry("classical inpainting method")


def check_batch(images: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate an inpainter batch: ``images (B, H, W, 3)`` float, ``masks (B, H, W)`` bool.

    Raises:
        ValueError: naming the expected and the actual shapes/dtypes.
    """
    images = np.asarray(images)
    masks = np.asarray(masks)
    if images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"images must be (B, H, W, 3), got {images.shape}")
    if not np.issubdtype(images.dtype, np.floating):
        raise ValueError(f"images must be float in [0, 1], got {images.dtype}")
    if masks.shape != images.shape[:3]:
        raise ValueError(f"masks must be {images.shape[:3]} (B, H, W), got {masks.shape}")
    return images.astype(np.float32, copy=False), masks.astype(bool, copy=False)


@dataclass(frozen=True)
class OpenCVConfig:
    """OpenCV ``inpaint`` (Telea / Navier–Stokes)."""

    radius: float = 3.0  # neighbourhood radius in px (inpaintRadius; OpenCV's documented example)


class OpenCVInpainter:
    """OpenCV ``cv2.inpaint`` on 8-bit RGB; subclasses fix the flag."""

    name = "opencv"
    native_size: int | None = None  # works at any size
    multiple = 1
    flag = cv2.INPAINT_TELEA

    def __init__(self, config: OpenCVConfig) -> None:
        if config.radius <= 0:
            raise ValueError(f"radius must be > 0, got {config.radius}")
        self.config = config

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        return _each_image(images, masks, self._fill)

    def _fill(self, image: np.ndarray, mask: np.ndarray) -> np.ndarray:
        u8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
        filled = cv2.inpaint(u8, mask.astype(np.uint8), self.config.radius, self.flag)
        return filled.astype(np.float32) / 255.0


@CLASSICAL.register("telea", OpenCVConfig)
class TeleaInpainter(OpenCVInpainter):
    """OpenCV fast-marching inpainting (Telea 2004)."""

    flag = cv2.INPAINT_TELEA


@CLASSICAL.register("ns", OpenCVConfig)
class NSInpainter(OpenCVInpainter):
    """OpenCV Navier–Stokes inpainting (Bertalmío et al. 2001)."""

    flag = cv2.INPAINT_NS


@dataclass(frozen=True)
class BiharmonicConfig:
    """scikit-image ``inpaint_biharmonic``."""

    split_into_regions: bool = True  # solve each hole region separately (same result, faster)


@CLASSICAL.register("biharmonic", BiharmonicConfig)
class BiharmonicInpainter:
    """scikit-image biharmonic inpainting (Damelin & Hoang 2018)."""

    native_size: int | None = None
    multiple = 1

    def __init__(self, config: BiharmonicConfig) -> None:
        self.config = config

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        from skimage.restoration import inpaint_biharmonic

        def fill(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
            filled = inpaint_biharmonic(
                image.astype(np.float64),
                mask,
                split_into_regions=self.config.split_into_regions,
                channel_axis=-1,
            )
            return np.clip(filled, 0.0, 1.0).astype(np.float32)

        return _each_image(images, masks, fill)


@dataclass(frozen=True)
class ShiftMapConfig:
    """OpenCV xphoto shift-map inpainting (no settings of its own)."""


@dataclass(frozen=True)
class FsrConfig:
    """OpenCV xphoto frequency-selective reconstruction."""

    quality: str = "fast"  # "fast" (INPAINT_FSR_FAST) or "best" (INPAINT_FSR_BEST, ~30x slower)

    def __post_init__(self) -> None:
        if self.quality not in ("fast", "best"):
            raise ValueError(f"quality must be 'fast' or 'best', got {self.quality!r}")


def _xphoto() -> Any:
    xphoto = getattr(cv2, "xphoto", None)
    if xphoto is None or not hasattr(xphoto, "inpaint"):
        from tubeloc.errors import DataError

        raise DataError(
            "this OpenCV has no contrib modules (cv2.xphoto): install "
            "'opencv-contrib-python-headless<5' in place of 'opencv-python-headless'"
        )
    return xphoto


class _XPhotoInpainter:
    """OpenCV contrib ``xphoto.inpaint`` on 8-bit images; subclasses fix the algorithm."""

    native_size: int | None = None
    multiple = 1
    lab = False

    def __init__(self, config: Any) -> None:
        self.config = config

    def _flag(self, xphoto: Any) -> int:
        raise NotImplementedError

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        xphoto = _xphoto()
        flag = self._flag(xphoto)

        def fill(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
            u8 = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
            src = cv2.cvtColor(u8, cv2.COLOR_RGB2LAB) if self.lab else u8
            valid = np.where(mask, 0, 255).astype(np.uint8)  # xphoto: non-zero = known
            dst = src.copy()
            xphoto.inpaint(src, valid, dst, flag)
            if self.lab:
                dst = cv2.cvtColor(dst, cv2.COLOR_LAB2RGB)
            return dst.astype(np.float32) / 255.0

        return _each_image(images, masks, fill)


@CLASSICAL.register("shiftmap", ShiftMapConfig)
class ShiftMapInpainter(_XPhotoInpainter):
    """Exemplar-based shift-map completion (He & Sun 2012), OpenCV contrib xphoto."""

    lab = True

    def _flag(self, xphoto: Any) -> int:
        return int(xphoto.INPAINT_SHIFTMAP)


@CLASSICAL.register("fsr", FsrConfig)
class FsrInpainter(_XPhotoInpainter):
    """Frequency-selective reconstruction (Genser et al. 2018), OpenCV contrib xphoto."""

    def _flag(self, xphoto: Any) -> int:
        best = self.config.quality == "best"
        return int(xphoto.INPAINT_FSR_BEST if best else xphoto.INPAINT_FSR_FAST)


def _each_image(
    images: np.ndarray, masks: np.ndarray, fill: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> np.ndarray:
    """``fill(image (H, W, 3) float32, mask (H, W) bool) -> (H, W, 3)`` over a checked batch;
    only hole pixels are taken from it. An all-hole image has nothing known to propagate (e.g.
    a tile inside a big hole) and becomes mid-gray; an image without holes is returned as is."""
    images, masks = check_batch(images, masks)
    out = images.copy()
    for i in range(len(images)):
        if not masks[i].any():
            continue
        if masks[i].all():
            out[i] = 0.5
            continue
        out[i][masks[i]] = fill(images[i], masks[i])[masks[i]]
    return out
