"""VGG16-like autoencoder: encoder EN and mirror decoder DE (spec ``inpaint.md`` §3, §4).

EN follows VGG-16's convolution list up to ``relu4_3`` (three 2 × 2 max-pools, so a 256 input
gives the 512 × 32 × 32 bottleneck ``E = EN(I_gt)`` that the MDFB auxiliary branch's ``F_a`` is
pulled towards). DE mirrors it with nearest ×2 upsampling. Trained for reconstruction on the
training images (``tubeloc train autoencoder``), EN also serves as the project's stand-in
feature extractor for perceptual / style / PDL losses when no VGG weights file is given (§4).
Widths scale with ``width`` (1.0 = VGG-16's 64…512).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from tubeloc.inpaint.nets.layers import named_outputs

# VGG-16 configuration up to conv4_3 (Simonyan & Zisserman 2015), "M" = 2 × 2 max-pool
VGG16_TO_4_3 = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512)


@dataclass(frozen=True)
class AutoencoderConfig:
    """EN / DE configuration (spec §3: "VGG16-like encoder EN, mirror decoder DE")."""

    width: float = 1.0  # channel multiplier on VGG-16 widths; small CPU models use 0.25


def _scaled(width: float, base: int) -> int:
    return max(4, 2 * round(base * width / 2))


def layer_names(config: tuple = VGG16_TO_4_3) -> list[str]:
    """VGG layer names of the encoder's ReLU outputs (``relu1_1`` … ``relu4_3``)."""
    names, block, index = [], 1, 1
    for item in config:
        if item == "M":
            block, index = block + 1, 1
        else:
            names.append(f"relu{block}_{index}")
            index += 1
    return names


class Encoder(nn.Module):
    """EN: (B, 3, H, W) in [0, 1] → (B, 512·w, H/8, W/8); :meth:`taps` returns named ReLUs."""

    def __init__(self, config: AutoencoderConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        names: list[str] = []
        in_ch = 3
        for item, name in _with_names(VGG16_TO_4_3):
            if item == "M":
                layers.append(nn.MaxPool2d(2))
                names.append("pool")
            else:
                out = _scaled(config.width, int(str(item)))
                layers += [nn.Conv2d(in_ch, out, 3, padding=1), nn.ReLU()]
                names += ["conv", name]
                in_ch = out
        self.features = nn.Sequential(*layers)
        self.names = names
        self.out_channels = in_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)

    def taps(self, x: torch.Tensor, wanted: tuple[str, ...]) -> dict[str, torch.Tensor]:
        """The ReLU outputs named in ``wanted`` (stops after the last one needed)."""
        return named_outputs(x, self.features, self.names, wanted)


def _with_names(config: tuple) -> list[tuple[object, str]]:
    names = iter(layer_names(config))
    return [(item, "pool" if item == "M" else next(names)) for item in config]


class Decoder(nn.Module):
    """DE: (B, 512·w, H/8, W/8) → (B, 3, H, W) (raw; clamp for display)."""

    def __init__(self, config: AutoencoderConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        reverse = [v for v in reversed(VGG16_TO_4_3)]
        in_ch = _scaled(config.width, 512)
        for item in reverse:
            if item == "M":
                layers.append(nn.Upsample(scale_factor=2, mode="nearest"))
            else:
                out = _scaled(config.width, int(item))
                layers += [nn.Conv2d(in_ch, out, 3, padding=1), nn.ReLU()]
                in_ch = out
        layers.append(nn.Conv2d(in_ch, 3, 3, padding=1))
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class Autoencoder(nn.Module):
    """EN + DE; ``forward(x)`` → reconstruction (B, 3, H, W); H, W multiples of 8."""

    multiple = 8

    def __init__(self, config: AutoencoderConfig | None = None) -> None:
        super().__init__()
        self.config = config or AutoencoderConfig()
        self.encoder = Encoder(self.config)
        self.decoder = Decoder(self.config)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))
