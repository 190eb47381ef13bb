"""Fixtures for the descriptor-network tests: tiny smooth images grouped by place."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch


def smooth_images(rng: np.random.Generator, n: int, size: tuple[int, int] = (320, 240)) -> list:
    """``n`` blurred-noise ``uint8`` images ``(h, w)`` (structure at several scales)."""
    w, h = size
    out = []
    for _ in range(n):
        coarse = rng.random((h // 16, w // 16)).astype(np.float32)
        fine = rng.random((h // 4, w // 4)).astype(np.float32)
        image = cv2.resize(coarse, (w, h)) * 0.7 + cv2.resize(fine, (w, h)) * 0.3
        out.append(np.clip(image * 255, 0, 255).astype(np.uint8))
    return out


@pytest.fixture
def tiny_data(rng: np.random.Generator):
    """12 places seen twice (the second recording darker and noisier) + 8 single images."""
    from tubeloc.nn.data import TrainingData

    base = smooth_images(rng, 20)
    images, place, member, position, source = [], [], [], [], []
    for k in range(12):
        second = np.clip(base[k] * 0.6 + rng.normal(0, 5, base[k].shape), 0, 255)
        for m, image in enumerate((base[k], second.astype(np.uint8))):
            images.append(image)
            place.append(k)
            member.append(m)
            position.append(k)
            source.append(0)
    for k in range(12, 20):
        images.append(base[k])
        place.append(k)
        member.append(0)
        position.append(k - 12)
        source.append(1)
    arr = np.asarray
    return TrainingData(
        np.stack(images),
        arr(place, np.int64),
        arr(source, np.int64),
        arr(position, np.int64),
        arr(member, np.int64),
        [{"spec": "pairs", "images": 24}, {"spec": "singles", "images": 8}],
        0,
    )


@pytest.fixture
def encoder_file(tmp_path: Path) -> Path:
    """A randomly initialized encoder saved in the tubeloc weights format."""
    from tubeloc.nn.calc import CalcEncoder
    from tubeloc.nn.weights import save_encoder

    torch.manual_seed(3)
    return save_encoder(tmp_path / "enc.pt", CalcEncoder(), {"test": True}, overwrite=False)
