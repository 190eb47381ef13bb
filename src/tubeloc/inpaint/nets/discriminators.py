"""Discriminators (spec ``inpaint.md`` §2, §3), spectral normalization after every conv.

* :class:`PatchDiscriminator` / :class:`DeepGINDiscriminator`: conditional PatchGAN on
  concat(``I_in``, ``I``) with 4 × 4 kernels and an ``H/4 × W/4 × c`` output; DeepGIN uses two, at
  the input size and at half size (average-pooled input).
* :class:`SNPatchGAN`: DeepFill v2's SN-PatchGAN on ``I`` alone (not conditional), 5 × 5 kernels,
  four stride-2 convs → 16 × 16 map for a 256 input.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from tubeloc.inpaint.nets.layers import NEGATIVE_SLOPE, sn_conv


@dataclass(frozen=True)
class DiscriminatorConfig:
    """Discriminator widths (not published; chosen as the usual PatchGAN ndf = 64)."""

    ndf: int = 64  # base width
    out_channels: int = 1  # the ``c`` of the H/4 × W/4 × c map (not published, chosen 1)


class PatchDiscriminator(nn.Module):
    """Conditional PatchGAN: (B, 6, H, W) → (B, c, H/4, W/4) (spec §2)."""

    def __init__(self, config: DiscriminatorConfig, in_ch: int = 6) -> None:
        super().__init__()
        d = config.ndf
        self.net = nn.Sequential(
            sn_conv(in_ch, d, 4, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(d, 2 * d, 4, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(2 * d, 4 * d, 4, 1),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(4 * d, config.out_channels, 4, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class DeepGINDiscriminator(nn.Module):
    """Two conditional PatchGANs at full and half size (spec §2).

    ``forward(masked_input, image)`` with both (B, 3, H, W) → list of two maps
    (B, c, H/4, W/4) and (B, c, H/8, W/8).
    """

    def __init__(self, config: DiscriminatorConfig | None = None) -> None:
        super().__init__()
        config = config or DiscriminatorConfig()
        self.scale_full = PatchDiscriminator(config)
        self.scale_half = PatchDiscriminator(config)

    def forward(self, masked_input: torch.Tensor, image: torch.Tensor) -> list[torch.Tensor]:
        x = torch.cat([masked_input, image], dim=1)
        return [self.scale_full(x), self.scale_half(F.avg_pool2d(x, 2))]


class SNPatchGAN(nn.Module):
    """SN-PatchGAN (DeepFill v2): (B, 3, H, W) → [(B, c, H/16, W/16)] (spec §3)."""

    def __init__(self, config: DiscriminatorConfig | None = None) -> None:
        super().__init__()
        config = config or DiscriminatorConfig()
        d = config.ndf
        self.net = nn.Sequential(
            sn_conv(3, d, 5, 1),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(d, 2 * d, 5, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(2 * d, 4 * d, 5, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(4 * d, 4 * d, 5, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(4 * d, 4 * d, 5, 2),
            nn.LeakyReLU(NEGATIVE_SLOPE),
            sn_conv(4 * d, config.out_channels, 3, 1),
        )

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        return [self.net(image)]
