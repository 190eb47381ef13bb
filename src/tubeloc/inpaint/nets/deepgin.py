"""DeepGIN: coarse generator G1 + refinement generator G2 (ECCV-W 2020; spec ``inpaint.md`` §2).

G1 (input concat(``I_in``, ``M``), 4 channels): 7 × 7 conv to ``ngf/2``, three 4 × 4 stride-2
convs (``ngf, 2ngf, 4ngf``), six SPD ResNet blocks (``r = 8``), three (bilinear ×2 + 3 × 3 conv)
steps to ``ngf/2``, 7 × 7 conv to RGB → ``I_coarse``; valid pixels are copied back.

G2 (input concat(completed coarse image, ``M``)): 7 × 7 conv to ``ngf/2`` (not published; mirrors
G1), four 4 × 4 stride-2 convs to ``8ngf`` at ``H/16``; six SPD blocks (``r = 4``) with a
non-local block after the third (SA); MSSA: non-local blocks on channel-reduced (1 × 1) encoder
skips at ``H/8`` and ``H/4`` concatenated into the decoder; back projection (BP) at ``H/4``:
``I_out ← I_out + σ(w) · up4(I_lr − down4(I_out))`` with a learned weight map ``w``.

Unpublished choices (documented so the parameter count matches the source's 42.9 M / 8.2 M at
``ngf = 64``): G2's stem and decoder mirror G1's (7 × 7 stem, bilinear + 3 × 3 up-steps, 7 × 7
output); the MSSA skips are reduced to half their channels; after each skip concatenation one
3 × 3 conv fuses back to the decoder width; ``I_lr`` and the BP weight map come from 3 × 3 convs.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from tubeloc.inpaint.generators.deepgin import DeepGINConfig
from tubeloc.inpaint.nets.layers import NonLocalBlock, act, conv, small_init_

SPD_RATES_8 = (1, 2, 3, 4, 5, 6, 8, 10)  # spec §2, r = 8 (G1)
SPD_RATES_4 = (2, 3, 4, 5)  # spec §2, r = 4 (G2)


class ResBlock(nn.Module):
    """Residual block: SPD (parallel dilated 3 × 3 convs, concat, 3 × 3 fusion), or a plain /
    dilated two-conv ResNet block for the ablation (spec §2; all cost 18·C² weights).

    Shapes: ``(B, C, H, W)`` → ``(B, C, H, W)``.
    """

    def __init__(self, channels: int, kind: str, rates: tuple[int, ...], dilated_rate: int = 2):
        super().__init__()
        self.kind = kind
        if kind == "spd":
            if channels % len(rates):
                raise ValueError(f"SPD block: {channels} channels not divisible by r={len(rates)}")
            part = channels // len(rates)
            self.branches = nn.ModuleList(conv(channels, part, 3, dilation=d) for d in rates)
            self.fuse = conv(part * len(rates), channels, 3)
        elif kind in ("standard", "dilated"):
            rate = dilated_rate if kind == "dilated" else 1
            self.conv1 = conv(channels, channels, 3, dilation=rate)
            self.conv2 = conv(channels, channels, 3)
        else:
            raise ValueError(f"unknown block {kind!r} (valid: standard, dilated, spd)")
        self.act = act()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "spd":
            y = torch.cat([self.act(b(x)) for b in self.branches], dim=1)
            return x + self.fuse(y)
        return x + self.conv2(self.act(self.conv1(x)))


def _up(in_ch: int, out_ch: int) -> nn.Sequential:
    """Bilinear ×2 upsample + 3 × 3 conv + LeakyReLU (spec §2)."""
    return nn.Sequential(
        nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
        conv(in_ch, out_ch, 3),
        act(),
    )


class CoarseGenerator(nn.Module):
    """G1: ``(B, 4, H, W)`` (image, mask) → ``(B, 3, H, W)`` raw coarse image (spec §2)."""

    def __init__(self, config: DeepGINConfig) -> None:
        super().__init__()
        g = config.ngf
        self.encoder = nn.Sequential(
            conv(4, g // 2, 7),
            act(),
            conv(g // 2, g, 4, stride=2),
            act(),
            conv(g, 2 * g, 4, stride=2),
            act(),
            conv(2 * g, 4 * g, 4, stride=2),
            act(),
        )
        self.blocks = nn.Sequential(
            *(
                ResBlock(4 * g, config.block, SPD_RATES_8, config.dilated_rate)
                for _ in range(config.n_blocks)
            )
        )
        self.decoder = nn.Sequential(
            _up(4 * g, 2 * g), _up(2 * g, g), _up(g, g // 2), conv(g // 2, 3, 7)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.blocks(self.encoder(x)))


class RefineGenerator(nn.Module):
    """G2 with SA / MSSA and back projection (spec §2).

    Forward: ``(B, 4, H, W)`` → ``(I_out (B,3,H,W), I_lr (B,3,H/4,W/4) or None)``.
    """

    def __init__(self, config: DeepGINConfig) -> None:
        super().__init__()
        g = config.ngf
        self.config = config
        self.stem = nn.Sequential(conv(4, g // 2, 7), act())
        self.down1 = nn.Sequential(conv(g // 2, g, 4, stride=2), act())  # H/2
        self.down2 = nn.Sequential(conv(g, 2 * g, 4, stride=2), act())  # H/4 (64 for 256)
        self.down3 = nn.Sequential(conv(2 * g, 4 * g, 4, stride=2), act())  # H/8 (32)
        self.down4 = nn.Sequential(conv(4 * g, 8 * g, 4, stride=2), act())  # H/16 (16)
        half = config.n_blocks // 2
        self.blocks_a = nn.Sequential(
            *(ResBlock(8 * g, config.block, SPD_RATES_4, config.dilated_rate) for _ in range(half))
        )
        self.attention = NonLocalBlock(8 * g) if config.attention != "none" else nn.Identity()
        self.blocks_b = nn.Sequential(
            *(
                ResBlock(8 * g, config.block, SPD_RATES_4, config.dilated_rate)
                for _ in range(config.n_blocks - half)
            )
        )
        self.mssa = config.attention == "mssa"
        self.up1 = _up(8 * g, 4 * g)  # → H/8
        self.up2 = _up(4 * g, 2 * g)  # → H/4
        if self.mssa:
            self.skip32 = nn.Sequential(nn.Conv2d(4 * g, 2 * g, 1), NonLocalBlock(2 * g))
            self.fuse32 = nn.Sequential(conv(4 * g + 2 * g, 4 * g, 3), act())
            self.skip64 = nn.Sequential(nn.Conv2d(2 * g, g, 1), NonLocalBlock(g))
            self.fuse64 = nn.Sequential(conv(2 * g + g, 2 * g, 3), act())
        self.up3 = _up(2 * g, g)  # → H/2
        self.up4 = _up(g, g // 2)  # → H
        self.to_rgb = conv(g // 2, 3, 7)
        if config.back_projection:
            self.to_lr = conv(2 * g, 3, 3)  # I_lr at H/4
            self.weight_map = conv(g // 2, 1, 3)  # BP weight map (sigmoid)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        s = self.stem(x)
        d1 = self.down1(s)
        d2 = self.down2(d1)
        d3 = self.down3(d2)
        y = self.down4(d3)
        y = self.blocks_b(self.attention(self.blocks_a(y)))
        y = self.up1(y)
        if self.mssa:
            y = self.fuse32(torch.cat([y, self.skip32(d3)], dim=1))
        y = self.up2(y)
        if self.mssa:
            y = self.fuse64(torch.cat([y, self.skip64(d2)], dim=1))
        image_lr = self.to_lr(y) if self.config.back_projection else None
        y = self.up4(self.up3(y))
        out = self.to_rgb(y)
        if image_lr is not None:
            down = F.avg_pool2d(out, 4)
            residual = F.interpolate(
                image_lr - down, scale_factor=4, mode="bilinear", align_corners=False
            )
            out = out + torch.sigmoid(self.weight_map(y)) * residual
        return out, image_lr


class DeepGIN(nn.Module):
    """DeepGIN generator pair (spec ``inpaint.md`` §2).

    Input convention: ``image`` (B, 3, H, W) float in [0, 1] with holes, ``mask`` (B, 1, H, W)
    float, 1 = hole; H and W multiples of :attr:`multiple` (8 coarse-only, 16 with G2).
    Missing pixels of the input are set to 0 (spec notation; ``I_in``).

    Returns a dict: ``coarse`` (raw G1 output), ``out`` (raw final output, = coarse when
    coarse-only), ``lr`` (I_lr at H/4 or None), ``completed`` (final output with valid pixels
    copied from ``image``).
    """

    def __init__(self, config: DeepGINConfig | None = None) -> None:
        super().__init__()
        self.config = config or DeepGINConfig()
        self.coarse = CoarseGenerator(self.config)
        self.refine = None if self.config.coarse_only else RefineGenerator(self.config)
        small_init_(self, self.config.init_scale)

    @property
    def multiple(self) -> int:
        """H and W must be multiples of this (the network's total stride)."""
        return 8 if self.config.coarse_only else 16

    def forward(self, image: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor | None]:
        valid = 1.0 - mask
        masked = image * valid
        coarse = self.coarse(torch.cat([masked, mask], dim=1))
        coarse_completed = coarse * mask + masked
        if self.refine is None:
            return {"coarse": coarse, "out": coarse, "lr": None, "completed": coarse_completed}
        out, image_lr = self.refine(torch.cat([coarse_completed, mask], dim=1))
        return {"coarse": coarse, "out": out, "lr": image_lr, "completed": out * mask + masked}

    def inpaint(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Test-time graph: completed image clamped to [0, 1], (B, 3, H, W)."""
        completed = self(image, mask)["completed"]
        assert completed is not None
        return completed.clamp(0.0, 1.0) * mask + image * (1.0 - mask)
