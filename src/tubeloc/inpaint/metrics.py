"""Inpainting quality metrics (``eval.md`` "Inpainting"): PSNR, SSIM, mean L1 %, on the hole too.

All metrics take the *completed* image (valid pixels already copied back) and the ground truth as
``float (H, W, 3)`` in ``[0, 1]`` (``uint8`` is accepted and divided by 255), data range 1:

* PSNR (dB) = ``10 log10(1 / MSE)`` over all pixels and channels; ``psnr_hole`` over the hole's
  pixels only (the valid pixels of a composite are exact, so whole-image PSNR grows as the hole
  shrinks — the hole figure compares across hole sizes).
* SSIM (Wang et al. 2004): Gaussian window σ = 1.5 (11 × 11), population covariance, constants
  K1 = 0.01, K2 = 0.03 — the original definition, via scikit-image, averaged over the channels.
* Mean L1 error in percent of the range: ``100 · mean |a − b|`` (the source's "L1 (%)");
  ``l1_percent_hole`` on the hole only.

LPIPS and FID need ImageNet-trained backbones (AlexNet/VGG plus LPIPS's linear layers;
Inception-v3 for FID) whose weights cannot be downloaded here and which this build does not
implement: :func:`refuse_backbone_metric` refuses them with the reason rather than computing a
number with stand-in weights that would look comparable to published ones.
"""

from __future__ import annotations

import math

import numpy as np

from tubeloc.errors import ConfigError

__all__ = [
    "METRIC_NAMES",
    "image_metrics",
    "l1_percent",
    "psnr",
    "refuse_backbone_metric",
    "ssim",
]

METRIC_NAMES = ("psnr", "ssim", "l1_percent", "psnr_hole", "l1_percent_hole")
MAX_PSNR = 100.0  # PSNR reported for identical images (instead of +inf, so means stay finite)


def _as_float(image: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{what} must be uint8 or float in [0, 1], got {a.dtype}")
    return a.astype(np.float64)


def _pair(pred: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, t = _as_float(pred, "prediction"), _as_float(target, "target")
    if p.shape != t.shape:
        raise ValueError(f"prediction {p.shape} and target {t.shape} differ in shape")
    if p.ndim not in (2, 3):
        raise ValueError(f"images must be (H, W) or (H, W, C), got {p.shape}")
    return p, t


def _hole_values(diff: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return diff
    m = np.asarray(mask, bool)
    if m.shape != diff.shape[:2]:
        raise ValueError(f"mask {m.shape} does not match the image {diff.shape[:2]}")
    return diff[m]


def psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio in dB (data range 1), on the ``mask`` pixels when given.

    Returns:
        ``10 log10(1 / MSE)``; :data:`MAX_PSNR` when MSE is 0; ``nan`` for an empty mask.
    """
    p, t = _pair(pred, target)
    values = _hole_values(p - t, mask)
    if values.size == 0:
        return float("nan")
    mse = float(np.mean(values * values))
    return MAX_PSNR if mse <= 1e-10 else min(MAX_PSNR, 10.0 * math.log10(1.0 / mse))


def l1_percent(pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean absolute error in percent of the range, on the ``mask`` pixels when given."""
    p, t = _pair(pred, target)
    values = _hole_values(np.abs(p - t), mask)
    return float("nan") if values.size == 0 else 100.0 * float(np.mean(values))


def ssim(pred: np.ndarray, target: np.ndarray) -> float:
    """Structural similarity (Wang et al. 2004; Gaussian σ = 1.5), mean over pixels/channels."""
    from skimage.metrics import structural_similarity

    p, t = _pair(pred, target)
    if min(p.shape[:2]) < 7:
        raise ValueError(f"SSIM needs images of at least 7 × 7, got {p.shape[:2]}")
    return float(
        structural_similarity(
            p,
            t,
            data_range=1.0,
            channel_axis=2 if p.ndim == 3 else None,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
        )
    )


def image_metrics(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """All metrics of :data:`METRIC_NAMES` for one completed image.

    Args:
        pred: completed image ``(H, W, 3)``, float in [0, 1] or uint8.
        target: ground truth, same shape.
        mask: ``bool (H, W)``, ``True`` = hole.
    """
    return {
        "psnr": psnr(pred, target),
        "ssim": ssim(pred, target),
        "l1_percent": l1_percent(pred, target),
        "psnr_hole": psnr(pred, target, mask),
        "l1_percent_hole": l1_percent(pred, target, mask),
    }


def refuse_backbone_metric(name: str, weights: str | None = None) -> None:
    """Refuse LPIPS / FID: they need real ImageNet backbones, never stand-in weights.

    Raises:
        ConfigError: always, naming what the metric needs.
    """
    needs = {
        "lpips": "AlexNet or VGG-16 ImageNet weights plus the LPIPS v0.1 linear-layer weights",
        "fid": "the Inception-v3 weights of the FID reference implementation (pt_inception)",
    }
    key = name.lower()
    if key not in needs:
        raise ConfigError(f"unknown metric {name!r} (valid: {', '.join(METRIC_NAMES)})")
    given = f" (got {weights})" if weights else ""
    raise ConfigError(
        f"{key.upper()} needs {needs[key]}{given}; this build has no {key.upper()} backbone "
        "implementation, and numbers from stand-in weights would not be comparable, so it is "
        "not computed"
    )
