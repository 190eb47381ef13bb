"""CALC's HOG target equals OpenCV's HOGDescriptor on the 160 x 120 image."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubeloc.nn.hog_target import HOG_DIM, hog_targets


def test_equals_cv2_hogdescriptor(rng: np.random.Generator) -> None:
    images = rng.integers(0, 256, (3, 120, 160), dtype=np.uint8)
    images[1] = cv2.GaussianBlur(images[1], (7, 7), 2)
    got = hog_targets(images)
    hog = cv2.HOGDescriptor((16, 32), (16, 16), (16, 16), (8, 8), 2)
    for k in range(3):
        np.testing.assert_array_equal(got[k], hog.compute(images[k]).ravel())
    assert got.shape == (3, HOG_DIM) == (3, 3648)


def test_numpy_backend_agrees(rng: np.random.Generator) -> None:
    images = rng.integers(0, 256, (2, 120, 160), dtype=np.uint8)
    np.testing.assert_allclose(hog_targets(images, "numpy"), hog_targets(images), atol=1e-5)


def test_other_sizes_are_resized_first(rng: np.random.Generator) -> None:
    images = rng.integers(0, 256, (1, 240, 320), dtype=np.uint8)
    small = cv2.resize(images[0], (160, 120), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(hog_targets(images)[0], hog_targets(small[None])[0])


def test_bad_batch_is_refused() -> None:
    with pytest.raises(ValueError, match=r"\(n, h, w\) uint8"):
        hog_targets(np.zeros((120, 160), np.uint8))
