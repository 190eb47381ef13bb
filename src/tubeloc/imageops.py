"""General image helpers, written once: luma conversion and validation, resizing, reading files.

Every method of tubeloc works on luma (``fmpr.md``; the frame sources yield it by default), so
colour frames are reduced the same way everywhere: OpenCV's BGR(A) → gray conversion
(``Y = 0.299 R + 0.587 G + 0.114 B``, rounded). Sizes are ``(width, height)`` as in OpenCV.

* :func:`to_luma` — channel reduction only, any dtype;
* :func:`as_luma` — a validated ``uint8`` luma of a descriptor's input (2-D or BGR);
* :func:`check_luma` — validation of an input that must already be a 2-D ``uint8`` luma;
* :func:`resize_to` — a frame at a size: unchanged when it is, ``INTER_AREA`` when shrinking,
  ``INTER_LINEAR`` (or another kernel) when enlarging, or one named kernel
  (:data:`INTERPOLATION`);
* :func:`read_image` — an image file as OpenCV reads it, checked first (truncation, corruption,
  declared size: :mod:`tubeloc.imagefile`), with one-line :class:`DataError` s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from tubeloc.errors import DataError

__all__ = [
    "INTERPOLATION",
    "as_luma",
    "check_luma",
    "read_image",
    "resize_to",
    "to_luma",
]

# Resize kernels by name (config fields and CLI flags name them; OpenCV flags are ints).
INTERPOLATION = {
    "area": cv2.INTER_AREA,
    "linear": cv2.INTER_LINEAR,
    "cubic": cv2.INTER_CUBIC,
    "lanczos": cv2.INTER_LANCZOS4,
    "nearest": cv2.INTER_NEAREST,
}

Interpolation = Literal["area", "linear", "cubic", "lanczos", "nearest"]

_READ_FLAGS = {
    "color": cv2.IMREAD_COLOR,
    "gray": cv2.IMREAD_GRAYSCALE,
    "unchanged": cv2.IMREAD_UNCHANGED,
}


def to_luma(image: np.ndarray) -> np.ndarray:
    """The luma of ``image``: channel reduction only (the dtype is kept, nothing is validated).

    ``(h, w)`` is returned as it is, ``(h, w, 1)`` as its one channel (a view), ``(h, w, 3)`` BGR
    and ``(h, w, 4)`` BGRA through OpenCV's gray conversion. Other shapes are returned unchanged
    for the caller's own check (OpenCV rejects them when converting).
    """
    if image.ndim == 3:
        if image.shape[2] == 1:
            return image[:, :, 0]
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(image, code)
    return image


def as_luma(frame: np.ndarray) -> np.ndarray:
    """A ``(h, w) uint8`` luma of ``frame`` (``(h, w)``, ``(h, w, 1)`` or BGR ``(h, w, 3)`` uint8).

    A 2-D frame is returned as it is (no copy).

    Raises:
        ValueError: another dtype or shape, or an empty frame.
    """
    f = np.asarray(frame)
    if f.dtype != np.uint8:
        raise ValueError(f"expected a uint8 frame, got {f.dtype}")
    if f.ndim == 3 and f.shape[2] in (1, 3):
        return to_luma(f)
    if f.ndim != 2 or min(f.shape) == 0:
        raise ValueError(f"expected a (h, w) or (h, w, 3) frame, got shape {f.shape}")
    return f


def check_luma(frame: np.ndarray, what: str = "frame") -> np.ndarray:
    """Validate a luma frame: a 2-D ``uint8`` array ``(h, w)``; returns it unchanged.

    Args:
        frame: the array to check.
        what: its name in the error message (``"frame"``, ``"image"`` ...).

    Raises:
        ValueError: naming the expected and the actual dtype/shape.
    """
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{what} must be a numpy array, got {type(frame).__name__}")
    if frame.ndim != 2:
        raise ValueError(f"{what} must be a 2-D luma image (h, w), got shape {frame.shape}")
    if frame.dtype != np.uint8:
        raise ValueError(f"{what} must be uint8, got {frame.dtype}")
    return frame


def resize_to(
    frame: np.ndarray,
    size: tuple[int, int],
    interpolation: Interpolation | None = None,
    *,
    enlarge: Interpolation = "linear",
) -> np.ndarray:
    """``frame`` at ``size = (width, height)``: unchanged (no copy) when it already is.

    Args:
        frame: ``(h, w)`` or ``(h, w, c)`` array of any dtype OpenCV resizes.
        size: target ``(width, height)``.
        interpolation: one kernel of :data:`INTERPOLATION` for every resize; ``None`` picks
            ``INTER_AREA`` when shrinking (no aliasing; by pixel count) and ``enlarge`` when
            enlarging — what the frame sources do (:mod:`tubeloc.io.frames`).
        enlarge: the kernel for enlarging when ``interpolation`` is ``None``.

    Raises:
        KeyError: an unknown kernel name.
    """
    w, h = size
    if frame.shape[1] == w and frame.shape[0] == h:
        return frame
    if interpolation is None:
        shrink = w * h < frame.shape[0] * frame.shape[1]
        flag = cv2.INTER_AREA if shrink else INTERPOLATION[enlarge]
    else:
        flag = INTERPOLATION[interpolation]
    return cv2.resize(frame, (w, h), interpolation=flag)


def read_image(
    path: str | Path,
    mode: Literal["color", "gray", "unchanged"] = "color",
    *,
    rgb: bool = False,
    what: str = "image",
) -> np.ndarray:
    """Read an image file through OpenCV.

    Args:
        path: the file.
        mode: ``"color"`` — ``(h, w, 3) uint8`` (gray and alpha images converted);
            ``"gray"`` — ``(h, w) uint8``; ``"unchanged"`` — as stored (bit depth, channels and
            alpha kept).
        rgb: channel order RGB(A) instead of OpenCV's BGR(A) (a contiguous copy).
        what: the file's role in the error messages (``"image"``, ``"mask"`` ...).

    Raises:
        DataError: ``"{what} {path} not found"`` or ``"{what} {path} is not a readable image:
            REASON"`` (truncated, corrupt, a declared size beyond ``TUBELOC_MAX_IMAGE_PIXELS``).
    """
    from tubeloc import imagefile

    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} {p} not found")
    try:
        data = imagefile.read(p, _READ_FLAGS[mode])
    except imagefile.ImageFault as exc:
        raise DataError(f"{what} {p} is not a readable image: {exc}") from None
    if rgb and data.ndim == 3 and data.shape[2] in (3, 4):
        data = np.ascontiguousarray(data[:, :, [2, 1, 0, 3][: data.shape[2]]])
    return data
