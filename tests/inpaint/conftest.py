"""Fixtures of the inpainting tests: a fake deep inpainter honouring the contract (no torch)."""

from __future__ import annotations

import numpy as np
import pytest


class MeanInpainter:
    """Fills each hole with the mean of the valid pixels; records the batch shapes it saw.

    Honours the deep-inpainter contract of :mod:`tubeloc.inpaint.deep`: ``name``,
    ``native_size``, ``multiple`` and ``__call__(float32 (B, H, W, 3), bool (B, H, W))``; it
    asserts the size constraint, so a strategy that forgets the padding fails.
    """

    def __init__(self, name: str = "fake", native_size: int = 64, multiple: int = 8) -> None:
        self.name = name
        self.native_size = native_size
        self.multiple = multiple
        self.calls: list[tuple[int, ...]] = []

    def __call__(self, images: np.ndarray, masks: np.ndarray) -> np.ndarray:
        assert images.dtype == np.float32 and images.ndim == 4 and images.shape[3] == 3
        assert masks.dtype == bool and masks.shape == images.shape[:3]
        assert images.shape[1] % self.multiple == 0 and images.shape[2] % self.multiple == 0
        self.calls.append(images.shape)
        out = images.copy()
        for i in range(len(images)):
            valid = ~masks[i]
            fill = images[i][valid].mean(axis=0) if valid.any() else np.full(3, 0.5, np.float32)
            out[i][masks[i]] = fill
            out[i][valid] = 0.0  # garbage outside the hole: the caller must composite
        return out


@pytest.fixture
def fake_inpainter() -> MeanInpainter:
    return MeanInpainter()


@pytest.fixture
def make_fake():
    return MeanInpainter
