"""Inpainting losses (spec ``inpaint.md`` §2 eq. 4.1-4.7, §3 eq. 4.11-4.14).

All losses take ``(B, C, H, W)`` float tensors; masks are ``(B, 1, H, W)`` with 1 = hole.
How a model combines them, and the source's λs, are in its recipe
(:mod:`tubeloc.inpaint.generators`: ``DeepGINLossWeights``, ``MDFBLossWeights``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import torch
from torch.nn import functional as F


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
