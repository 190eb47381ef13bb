"""Gated inpainting network with Multi-Dilation Fusion Blocks and an auxiliary
contextual-attention branch (2021 journal submission; spec ``inpaint.md`` §3).

Generator ``G``: gated-conv encoder (concat(``I_in``, ``M``), missing pixels 0) to ``128·w``
channels at ``H/4``, four MDFBs (or the SD / SDFB ablations), gated decoder back to RGB → ``I_c``;
``I_out = I_c ⊙ M + I_in ⊙ (1 − M)``.

MDFB: six parallel gated 3 × 3 convs with increasing dilation give ``F1..F6``; neighbours fuse
progressively near to far (``F_{2,1} = fuse(F2, F1)``, ``F_{3,1} = fuse(F3, F_{2,1})``, …
five fusion
blocks, each concat + 3 × 3 conv); the five fused maps are concatenated and convolved into a residue
added to the block input.

Auxiliary branch (training only unless ``concat_aux``): contextual attention (Yu et al. 2018) over
the encoder features — known-region 3 × 3 patches as filters, softmax over known patches, hole
patches rebuilt as weighted sums — then convs and a 2 × 2 max-pool to ``F_a`` (``512·w`` channels
at ``H/8``, 512 × 32 × 32 for 256 input at full width); the losses pull ``F_a`` towards the frozen
autoencoder's ``EN(I_gt)`` and ``DE(F_a)`` towards ``I_gt``.

Unpublished choices: encoder/decoder layer list follows DeepFill v2's coarse network (5 × 5 stem,
two stride-2 gated convs, nearest ×2 upsampling in the decoder); MDFB branches produce ``C/2``
channels and each fusion outputs ``C/2``; CA uses 3 × 3 patches and softmax scale 10 (DeepFill).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from tubeloc.inpaint.generators.mdfb import SD_RATES, MDFBConfig
from tubeloc.inpaint.nets.layers import GatedConv2d, act, conv, small_init_


class MDFB(nn.Module):
    """Multi-dilation fusion block (spec §3). Shapes ``(B, C, H, W)`` → ``(B, C, H, W)``."""

    def __init__(self, channels: int, rates: tuple[int, ...]) -> None:
        super().__init__()
        part = max(channels // 2, 2)
        self.branches = nn.ModuleList(GatedConv2d(channels, part, 3, dilation=d) for d in rates)
        self.fusions = nn.ModuleList(
            nn.Sequential(conv(2 * part, part, 3), act()) for _ in range(len(rates) - 1)
        )
        self.residue = conv(part * (len(rates) - 1), channels, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = [b(x) for b in self.branches]
        fused = []
        current = features[0]
        for feature, fusion in zip(features[1:], self.fusions, strict=True):
            current = fusion(torch.cat([feature, current], dim=1))  # F_{k,1} = fuse(F_k, F_{k-1,1})
            fused.append(current)
        return x + self.residue(torch.cat(fused, dim=1))


def contextual_attention(
    features: torch.Tensor, mask: torch.Tensor, softmax_scale: float = 10.0
) -> torch.Tensor:
    """Patch-based contextual attention over the known region (Yu et al. 2018; spec §3).

    Every 3 × 3 patch of ``features`` that contains no hole pixel is a filter; each position's
    3 × 3 neighbourhood is matched by cosine similarity against all known patches, softmax
    (scaled) over the known patches, and the hole is rebuilt as the attention-weighted sum of
    the known raw patches (overlap-added). Known positions keep their features.

    Args:
        features: (B, C, H, W) float.
        mask: (B, 1, H, W) float, 1 = hole.
        softmax_scale: temperature of the softmax over patches.

    Returns:
        (B, C, H, W) features with the hole filled by attention.
    """
    h, w = features.shape[-2:]
    # replicate padding: border patches hold real values, not zeros
    patches = F.unfold(F.pad(features, (1, 1, 1, 1), mode="replicate"), 3)  # (B, C·9, L)
    padded_mask = F.pad(mask, (1, 1, 1, 1), mode="replicate")
    known = (F.max_pool2d(padded_mask, 3, stride=1) < 0.5).flatten(1)  # (B, L)
    norm = patches / patches.norm(dim=1, keepdim=True).clamp_min(1e-4)
    score = norm.transpose(1, 2) @ norm  # (B, L query, L key)
    any_known = known.any(dim=1, keepdim=True)  # (B, 1)
    allowed = known | ~any_known  # with no known patch at all, attend everywhere
    score = score.masked_fill(~allowed[:, None, :], float("-inf"))
    attention = torch.softmax(score * softmax_scale, dim=-1)
    rebuilt = patches @ attention.transpose(1, 2)  # (B, C·9, L query)
    ones = torch.ones(1, 1, h, w, dtype=features.dtype, device=features.device)
    overlap = F.fold(F.unfold(ones, 3, padding=1), (h, w), 3, padding=1)
    filled = F.fold(rebuilt, (h, w), 3, padding=1) / overlap
    return features * (1.0 - mask) + filled * mask


class AuxBranch(nn.Module):
    """CA + convs + max-pool → ``F_a`` (B, 512·w, H/8, W/8) (spec §3)."""

    def __init__(self, config: MDFBConfig, channels: int) -> None:
        super().__init__()
        self.config = config
        out = config.channels(512)
        self.convs = nn.Sequential(
            conv(channels, config.channels(256), 3),
            act(),
            conv(config.channels(256), out, 3),
            nn.ReLU(),  # F_a is compared with EN's ReLU features (PDL needs non-negative maps)
        )

    def forward(self, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        k = self.config.ca_downsample
        m = F.interpolate(mask, size=features.shape[-2:], mode="nearest")
        if k > 1:
            small = contextual_attention(
                F.avg_pool2d(features, k), F.max_pool2d(m, k), self.config.ca_softmax_scale
            )
            attended = features * (1 - m) + F.interpolate(small, scale_factor=k) * m
        else:
            attended = contextual_attention(features, m, self.config.ca_softmax_scale)
        return F.max_pool2d(self.convs(attended), 2)


class MDFBGenerator(nn.Module):
    """Gated MDFB generator (spec §3).

    Input convention: ``image`` (B, 3, H, W) in [0, 1], ``mask`` (B, 1, H, W), 1 = hole; H, W
    multiples of :attr:`multiple` (8: two stride-2 convs in G, one max-pool in the branch).

    Returns a dict: ``out`` (raw ``I_c``), ``completed`` (``I_out``), ``aux`` (``F_a`` or None;
    only computed when ``with_aux`` or ``concat_aux``).
    """

    def __init__(self, config: MDFBConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or MDFBConfig()
        c32, c64, c128 = cfg.channels(32), cfg.channels(64), cfg.channels(128)
        self.encoder = nn.Sequential(
            GatedConv2d(4, c32, 5),
            GatedConv2d(c32, c64, 3, stride=2),
            GatedConv2d(c64, c64, 3),
            GatedConv2d(c64, c128, 3, stride=2),
            GatedConv2d(c128, c128, 3),
        )
        blocks: list[nn.Module] = []
        for i in range(cfg.n_blocks):
            if cfg.variant == "mdfb":
                blocks.append(MDFB(c128, cfg.rates))
            elif cfg.variant == "sdfb":
                blocks.append(MDFB(c128, (SD_RATES[i % len(SD_RATES)],) * 6))
            elif cfg.variant == "sd":
                blocks.append(GatedConv2d(c128, c128, 3, dilation=SD_RATES[i % len(SD_RATES)]))
            else:
                raise ValueError(f"unknown variant {cfg.variant!r} (valid: mdfb, sd, sdfb)")
        self.blocks = nn.Sequential(*blocks)
        self.aux_branch = AuxBranch(cfg, c128) if cfg.aux else None
        if cfg.concat_aux:
            self.aux_in = nn.Sequential(conv(cfg.channels(512), c128, 1), act())
            self.aux_fuse = GatedConv2d(2 * c128, c128, 3)
        c16 = cfg.channels(16)
        self.decoder = nn.Sequential(
            GatedConv2d(c128, c128, 3),
            nn.Upsample(scale_factor=2, mode="nearest"),
            GatedConv2d(c128, c64, 3),
            GatedConv2d(c64, c64, 3),
            nn.Upsample(scale_factor=2, mode="nearest"),
            GatedConv2d(c64, c32, 3),
            GatedConv2d(c32, c16, 3),
            conv(c16, 3, 3),
        )
        small_init_(self, cfg.init_scale)

    multiple = 8

    def forward(
        self, image: torch.Tensor, mask: torch.Tensor, with_aux: bool | None = None
    ) -> dict[str, torch.Tensor | None]:
        if with_aux is None:
            with_aux = self.training
        valid = 1.0 - mask
        masked = image * valid
        e = self.encoder(torch.cat([masked, mask], dim=1))
        d = self.blocks(e)
        aux = None
        if self.aux_branch is not None and (with_aux or self.config.concat_aux):
            aux = self.aux_branch(e, mask)
        if self.config.concat_aux:
            assert aux is not None
            up = F.interpolate(self.aux_in(aux), size=d.shape[-2:], mode="nearest")
            d = self.aux_fuse(torch.cat([d, up], dim=1))
        out = self.decoder(d)
        return {"out": out, "completed": out * mask + masked, "aux": aux}

    def inpaint(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Test-time graph (no auxiliary branch unless ``concat_aux``): (B, 3, H, W) in [0, 1]."""
        out = self(image, mask, with_aux=False)["out"]
        assert out is not None
        return out.clamp(0.0, 1.0) * mask + image * (1.0 - mask)
