"""Inpainting losses (spec ``inpaint.md`` §2 eq. 4.1-4.7, §3 eq. 4.11-4.14).

All losses take ``(B, C, H, W)`` float tensors; masks are ``(B, 1, H, W)`` with 1 = hole.
The λ defaults of the source are collected in :class:`DeepGINLossWeights` and
:class:`MDFBLossWeights`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch.nn import functional as F


@dataclass(frozen=True)
class DeepGINLossWeights:
    """λs of DeepGIN's total loss (spec §2, eq. 4.1-4.7)."""

    hole: float = 5.0  # λ_hole on missing pixels in every L1 pair; spec §2
    valid: float = 1.0  # weight of valid pixels in every L1 pair; spec §2 ("+ L1(valid)")
    adv: float = 0.001  # λ_adv, hinge over both discriminators; spec §2
    perceptual: float = 0.05  # λ_perceptual (VGG-19 relu1_1..relu5_1); spec §2
    style: float = 80.0  # λ_style (Gram / C·H·W); spec §2
    tv: float = 0.1  # λ_tv on I_compltd; spec §2


@dataclass(frozen=True)
class MDFBLossWeights:
    """λs of the MDFB model's total loss (spec §3)."""

    hole: float = 1.0  # L1 weight on missing pixels of I_c and I_a; spec §3
    valid: float = 1.2  # L1 weight on valid pixels of I_c and I_a; spec §3
    adv: float = 0.005  # hinge adversarial; spec §3
    pd_aux: float = 0.01  # λ_a of L_a,PD (F_a vs EN(I_gt)); spec §3
    pd_main: float = 0.005  # λ_m of L_m,PD (φ = relu4_2 of I_out vs I_gt); spec §3
    tv: float = 0.1  # TV on I_out; spec §3


def masked_l1(
    prediction: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    hole_weight: float = 1.0,
    valid_weight: float = 1.0,
) -> torch.Tensor:
    """``hole · mean(|p − t| ⊙ M) + valid · mean(|p − t| ⊙ (1 − M))`` (spec eq. 4.1).

    Both terms are averaged over all elements (the usual PConv/DeepGIN normalization), so a
    larger hole weighs more. ``mask`` is resized (nearest) when ``prediction`` is smaller, as for
    the ``(I_lr, I_gt↓4)`` pair.

    Args:
        prediction, target: (B, C, H, W).
        mask: (B, 1, H', W'), 1 = hole.
    """
    if mask.shape[-2:] != prediction.shape[-2:]:
        mask = F.adaptive_max_pool2d(mask, prediction.shape[-2:])
    error = (prediction - target).abs()
    return hole_weight * (error * mask).mean() + valid_weight * (error * (1.0 - mask)).mean()


def hinge_d(real: Sequence[torch.Tensor], fake: Sequence[torch.Tensor]) -> torch.Tensor:
    """Discriminator hinge loss ``Σ_D mean(relu(1 − D(real))) + mean(relu(1 + D(fake)))``."""
    total = real[0].new_zeros(())
    for r, f in zip(real, fake, strict=True):
        total = total + F.relu(1.0 - r).mean() + F.relu(1.0 + f).mean()
    return total


def hinge_g(fake: Sequence[torch.Tensor]) -> torch.Tensor:
    """Generator hinge loss ``−Σ_D mean(D(fake))`` (spec eq. 4.2)."""
    total = fake[0].new_zeros(())
    for f in fake:
        total = total - f.mean()
    return total


def gram(features: torch.Tensor) -> torch.Tensor:
    """Gram matrix normalized by ``C·H·W``: (B, C, H, W) → (B, C, C) (spec eq. 4.4)."""
    b, c, h, w = features.shape
    flat = features.reshape(b, c, h * w)
    return flat @ flat.transpose(1, 2) / (c * h * w)


def perceptual_loss(
    features_a: Mapping[str, torch.Tensor], features_b: Mapping[str, torch.Tensor]
) -> torch.Tensor:
    """``Σ_layers mean |φ_l(a) − φ_l(b)|`` (each layer normalized by its element count; eq. 4.3)."""
    terms = [F.l1_loss(features_a[k], features_b[k]) for k in features_a]
    return torch.stack(terms).sum()


def style_loss(
    features_a: Mapping[str, torch.Tensor], features_b: Mapping[str, torch.Tensor]
) -> torch.Tensor:
    """``Σ_layers mean |G(φ_l(a)) − G(φ_l(b))|`` with :func:`gram` (eq. 4.4)."""
    terms = [F.l1_loss(gram(features_a[k]), gram(features_b[k])) for k in features_a]
    return torch.stack(terms).sum()


def tv_loss(image: torch.Tensor) -> torch.Tensor:
    """Anisotropic total variation, mean absolute neighbour difference (eq. 4.5)."""
    dx = (image[..., :, 1:] - image[..., :, :-1]).abs().mean()
    dy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean()
    return dx + dy


def projected_distribution_loss(
    a: torch.Tensor,
    b: torch.Tensor,
    form: Literal["cumulative", "sorted"] = "cumulative",
    normalize: bool = False,
) -> torch.Tensor:
    """Projected distribution loss ``Σ_c W1(a^c, b^c)``, averaged over the batch (eq. 4.11-4.14).

    ``cumulative`` (the source's form, default): each channel is flattened to ``HW`` values, the
    cumulative sums ``A``, ``B`` are taken and ``W1 = Σ_i |A_i − B_i|``. ``sorted`` (Delbracio et
    al. 2021): the values are sorted and ``W1 = mean_i |sort(a)_i − sort(b)_i|``, a true 1-D
    Wasserstein-1 distance between the channel's value distributions.

    Args:
        a, b: (B, C, H, W) non-negative feature maps (after a ReLU).
        form: ``"cumulative"`` or ``"sorted"``.
        normalize: divide by ``C·HW`` (cumulative) or ``C`` (sorted). The source's cumulative
            sum grows with ``HW²``-scale values (a 32 × 32 map gives thousands where L1 gives
            ~0.3), so with the published λ it dominates the total; not published, default off.

    Returns:
        scalar tensor.
    """
    if a.shape != b.shape:
        raise ValueError(f"PDL needs equal shapes, got {tuple(a.shape)} and {tuple(b.shape)}")
    fa, fb = a.flatten(2), b.flatten(2)
    if form == "cumulative":
        distance = (fa.cumsum(-1) - fb.cumsum(-1)).abs().sum(-1)
    elif form == "sorted":
        distance = (fa.sort(-1).values - fb.sort(-1).values).abs().mean(-1)
    else:
        raise ValueError(f"PDL form must be 'cumulative' or 'sorted', got {form!r}")
    total = distance.sum(1).mean()
    if normalize:
        total = total / (fa.shape[1] * (fa.shape[2] if form == "cumulative" else 1))
    return total
