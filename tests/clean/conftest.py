"""Tiny textured scenes with a known object for the cleaning tests (fixed seeds)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest


def scene(seed: int = 0, size: tuple[int, int] = (160, 120)) -> np.ndarray:
    """A textured BGR background: smooth colour blobs plus fine texture (uint8)."""
    rng = np.random.default_rng(seed)
    w, h = size
    coarse = rng.random((h // 8, w // 8, 3)).astype(np.float32)
    base = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.random((h, w, 1)).astype(np.float32) * 0.35
    img = np.clip((0.25 + 0.5 * base + fine) * 255, 0, 255)
    return img.astype(np.uint8)


def with_object(image: np.ndarray, box: tuple[int, int, int, int], colour=(30, 30, 200)):
    """``image`` with a flat box ``(row0, row1, col0, col1)`` pasted in; returns (image, mask)."""
    out = image.copy()
    r0, r1, c0, c1 = box
    out[r0:r1, c0:c1] = colour
    mask = np.zeros(image.shape[:2], bool)
    mask[r0:r1, c0:c1] = True
    return out, mask


@pytest.fixture
def pair() -> dict[str, np.ndarray]:
    """A reference background, a query of the same place shifted by 2 px with other light and
    an object; its true object mask and true background."""
    background = scene(3)
    query_bg = np.roll(background, 2, axis=1)
    query_bg = np.clip(query_bg.astype(np.float32) * 0.8 + 10, 0, 255).astype(np.uint8)
    query, mask = with_object(query_bg, (40, 80, 50, 100))
    return {"reference": background, "query": query, "mask": mask, "truth": query_bg}
