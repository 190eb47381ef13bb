"""PSNR / SSIM / L1 known answers and the LPIPS/FID refusal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tubeloc.errors import ConfigError
from tubeloc.inpaint.metrics import (
    MAX_PSNR,
    image_metrics,
    l1_percent,
    psnr,
    refuse_backbone_metric,
    ssim,
)


@pytest.fixture
def image(rng: np.random.Generator) -> np.ndarray:
    return rng.random((32, 40, 3)).astype(np.float32) * 0.8


def test_psnr_known_answers(image: np.ndarray) -> None:
    assert psnr(image + 0.1, image) == pytest.approx(20.0, abs=1e-4)  # MSE 0.01
    assert psnr(image + 0.01, image) == pytest.approx(40.0, abs=1e-3)
    assert psnr(image, image) == MAX_PSNR
    u8 = np.full((8, 8, 3), 100, np.uint8)
    assert psnr(u8 + np.uint8(51), u8) == pytest.approx(-20 * math.log10(0.2), abs=1e-6)


def test_hole_metrics_use_only_the_hole(image: np.ndarray) -> None:
    mask = np.zeros(image.shape[:2], bool)
    mask[:8] = True
    pred = image.copy()
    pred[mask] += 0.1
    assert psnr(pred, image, mask) == pytest.approx(20.0, abs=1e-4)
    whole = psnr(pred, image)
    assert whole == pytest.approx(20.0 + 10 * math.log10(4), abs=1e-3)  # 1/4 of the pixels
    assert l1_percent(pred, image, mask) == pytest.approx(10.0, abs=1e-4)
    assert l1_percent(pred, image) == pytest.approx(2.5, abs=1e-4)
    assert math.isnan(psnr(pred, image, np.zeros_like(mask)))


def test_ssim_known_answers(image: np.ndarray) -> None:
    assert ssim(image, image) == pytest.approx(1.0)
    assert ssim(np.clip(image + 0.3 * (image - 0.4), 0, 1), image) < 1.0
    noisy = np.clip(image + np.random.default_rng(0).normal(0, 0.2, image.shape), 0, 1)
    assert ssim(noisy, image) < ssim(np.clip(image + 0.02, 0, 1), image)
    # constant images differing by c: SSIM = luminance term (2 m1 m2 + C1) / (m1² + m2² + C1)
    a, b = np.full((16, 16, 3), 0.5), np.full((16, 16, 3), 0.6)
    c1 = 0.01**2
    expected = (2 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1)
    assert ssim(a, b) == pytest.approx(expected, rel=1e-6)


def test_image_metrics_keys_and_errors(image: np.ndarray) -> None:
    mask = np.zeros(image.shape[:2], bool)
    mask[3:9, 4:20] = True
    m = image_metrics(image, image, mask)
    assert set(m) == {"psnr", "ssim", "l1_percent", "psnr_hole", "l1_percent_hole"}
    assert m["l1_percent"] == 0 and m["ssim"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="differ in shape"):
        psnr(image, image[:-1])
    with pytest.raises(ValueError, match="uint8 or float"):
        psnr(image.astype(np.int32), image.astype(np.int32))
    with pytest.raises(ValueError, match="mask"):
        psnr(image, image, mask[:-1])


def test_backbone_metrics_refused() -> None:
    with pytest.raises(ConfigError, match="LPIPS needs AlexNet or VGG-16"):
        refuse_backbone_metric("lpips")
    with pytest.raises(ConfigError, match=r"FID needs the Inception-v3.*got w\.pt"):
        refuse_backbone_metric("fid", "w.pt")
