"""CALC's HOG target (``deep.md`` §1) for batches of training images.

``cv2.HOGDescriptor((16, 32), (16, 16), (16, 16), (8, 8), 2).compute`` on the 160 × 120 image
(window stride = the cell, ``compute()``'s default): 19 × 12 windows × 2 blocks × 2 cells ×
2 bins, laid out as OpenCV does, 3 648 values in [0, 1]. The computation itself lives in
:func:`tubeloc.hogmath.calc_hog` (OpenCV, or a numpy reimplementation tested equal to it);
this module batches it for training. Measured on one core here: OpenCV 0.37 ms per image against
0.64 ms for the numpy path (``docs/results.md`` §7.1), so OpenCV is the default.
"""

from __future__ import annotations

import numpy as np

from tubeloc.hogmath import Backend, calc_hog

__all__ = ["HOG_DIM", "hog_targets"]

HOG_DIM = 3648


def hog_targets(images: np.ndarray, backend: Backend = "opencv") -> np.ndarray:
    """HOG targets of a batch.

    Args:
        images: ``(n, 120, 160) uint8`` (other sizes are resized to 160 × 120 first).
        backend: ``"opencv"`` or ``"numpy"`` (same values, see :mod:`tubeloc.hogmath`).

    Returns:
        ``(n, 3648) float32``.

    Raises:
        ValueError: on a batch that is not ``(n, h, w) uint8``.
    """
    if images.ndim != 3 or images.dtype != np.uint8:
        raise ValueError(
            f"images must be an (n, h, w) uint8 batch, got shape {images.shape} {images.dtype}"
        )
    out = np.empty((len(images), HOG_DIM), np.float32)
    for k, image in enumerate(images):
        out[k] = calc_hog(np.ascontiguousarray(image), backend)
    return out
