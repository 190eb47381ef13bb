"""Reading and preparing user masks: the details users trip over.

* *Polarity.* By default white (high values) = hole, as in NVIDIA's irregular masks, DeepFill,
  LaMa/IOPaint and most projects; ``invert=True`` for MAT-style masks where black = hole.
* *Alpha channel.* An RGBA mask whose colour channels are constant but whose alpha varies is read
  from its alpha channel: transparent = hole unless ``invert`` (a "cut-out" PNG, as painted in
  image editors). Otherwise the colour channels are converted to gray.
* *Antialiased / grayscale / JPEG masks* are thresholded (``threshold`` = share of the range,
  default 0.5), so soft edges and compression noise do not create stray holes.
* *Size mismatch* with the image is an error naming both sizes, unless the caller asks to resize
  (nearest neighbour, so the mask stays binary): :func:`match_size`.
* :func:`dilate` grows the hole (object masks usually miss the object's fringe and shadow),
  :func:`feather` gives a soft ``[0, 1]`` weight for blending a result back into the image.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from tubeloc import imageops
from tubeloc.errors import DataError

__all__ = [
    "as_mask",
    "dilate",
    "feather",
    "match_size",
    "read_mask",
    "resize_mask",
    "write_mask",
]


def as_mask(array: np.ndarray, invert: bool = False, threshold: float = 0.5) -> np.ndarray:
    """Turn a user mask array into ``bool (H, W)`` with ``True`` = hole.

    Args:
        array: ``bool``, ``uint8``/``uint16`` or float (``[0, 1]``) array ``(H, W)``,
            ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)`` (RGBA; see the module docstring).
        invert: ``True`` when black / low values / opaque mark the hole.
        threshold: share of the value range above which a pixel is "white".

    Raises:
        ValueError: on an unsupported shape or dtype, or a threshold outside ``[0, 1]``.
    """
    if not 0.0 <= threshold <= 1.0:  # also refuses NaN
        raise ValueError(f"threshold must be a share of the range in [0, 1], got {threshold}")
    a = np.asarray(array)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.dtype == bool:
        if a.ndim != 2:
            raise ValueError(f"a bool mask must be 2-D (H, W), got shape {a.shape}")
        return ~a if invert else a.copy()
    if a.ndim == 3 and a.shape[2] == 4:
        color, alpha = a[:, :, :3], a[:, :, 3]
        if np.ptp(color) == 0 and np.ptp(alpha) > 0:  # cut-out PNG: transparency marks the hole
            a, invert = alpha, not invert
        else:
            a = color
    if a.ndim == 3 and a.shape[2] == 3:
        a = a.astype(np.float32).mean(axis=2)
    if a.ndim != 2:
        raise ValueError(f"mask must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {a.shape}")
    if a.dtype == np.uint8 or np.asarray(array).dtype == np.uint8:
        top = 255.0
    elif a.dtype == np.uint16 or np.asarray(array).dtype == np.uint16:
        top = 65535.0
    elif np.issubdtype(a.dtype, np.floating):
        top = 1.0 if float(np.nanmax(a, initial=0.0)) <= 1.0 else 255.0
    elif np.issubdtype(a.dtype, np.integer):
        top = 1.0 if int(a.max(initial=0)) <= 1 else 255.0
    else:
        raise ValueError(f"unsupported mask dtype {a.dtype}")
    white = a.astype(np.float32) > threshold * top
    return ~white if invert else white


def read_mask(path: str | Path, invert: bool = False, threshold: float = 0.5) -> np.ndarray:
    """Read a mask image file into ``bool (H, W)`` (``True`` = hole); see :func:`as_mask`.

    Raises:
        DataError: when the file is missing or not a readable image.
    """
    p = Path(path)
    data = imageops.read_image(p, "unchanged", rgb=True, what="mask")  # bit depth, alpha kept
    try:
        return as_mask(data, invert=invert, threshold=threshold)
    except ValueError as exc:
        raise DataError(f"mask {p}: {exc}") from None


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Write ``mask`` as an 8-bit PNG, white (255) = hole, to ``path`` (no overwrite check)."""
    if not cv2.imwrite(str(path), np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8)):
        raise DataError(f"cannot write mask {path}")


def resize_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
    """``mask`` at ``height × width`` by nearest neighbour (stays binary); no copy if equal."""
    if mask.shape == (height, width):
        return mask
    return imageops.resize_to(mask.astype(np.uint8), (width, height), "nearest").astype(bool)


def match_size(
    mask: np.ndarray, shape: tuple[int, ...], resize: bool = False, what: str = "mask"
) -> np.ndarray:
    """Check that ``mask`` is ``shape[:2]``; resize it when ``resize``, else raise.

    Raises:
        DataError: naming both sizes (``W × H``) and the ``--resize-mask`` option.
    """
    height, width = int(shape[0]), int(shape[1])
    if mask.shape[:2] == (height, width):
        return mask
    if not resize:
        raise DataError(
            f"{what} is {mask.shape[1]}×{mask.shape[0]} but the image is {width}×{height} "
            "(use --resize-mask to resize it)"
        )
    return resize_mask(mask, height, width)


#: Largest dilation radius done with a structuring element; larger ones by distance transform.
_KERNEL_MAX = 64


def dilate(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Grow the hole by ``pixels`` (a disk of that radius); ``0`` returns a copy.

    Args:
        mask: ``bool (H, W)``.
        pixels: radius in pixels, ``>= 0``.
    """
    if pixels < 0:
        raise ValueError(f"dilation must be >= 0 pixels, got {pixels}")
    if pixels == 0:
        return mask.copy()
    if pixels > _KERNEL_MAX:
        # A (2r+1)^2 kernel costs memory and time in r^2 (r = 100000 asks for 40 GB): a
        # Euclidean distance transform gives the disk of any radius in O(H W).
        hard = np.asarray(mask, bool)
        if not hard.any():
            return hard.copy()
        distance = cv2.distanceTransform(
            (~hard).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
        )
        return distance <= pixels
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def feather(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Soft hole weight ``float32 (H, W)`` in [0, 1]: 1 inside the hole, ramping to 0 outside.

    The ramp spans ``pixels`` outside the hole edge (a distance transform), so blending
    ``w · result + (1 − w) · image`` keeps the hole fully replaced and hides the seam; ``0``
    gives the hard mask as float.
    """
    if pixels < 0:
        raise ValueError(f"feather width must be >= 0 pixels, got {pixels}")
    hard = np.asarray(mask, bool)
    if pixels == 0 or not hard.any():
        return hard.astype(np.float32)
    distance = cv2.distanceTransform((~hard).astype(np.uint8), cv2.DIST_L2, 5)
    return np.clip(1.0 - distance / float(pixels), 0.0, 1.0).astype(np.float32)
