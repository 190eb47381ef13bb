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
    "OpenCVConfig",
    "OpenCVInpainter",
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
