"""Pluggable feature extractors for the perceptual, style and PDL losses (spec ``inpaint.md`` §4).

* ``vgg16`` / ``vgg19``: VGG convolution stacks built here (no torchvision), loaded from a
  torchvision-format state dict the user gives (keys ``features.N.weight`` / ``features.N.bias``;
  ImageNet mean/std normalization applied to inputs in [0, 1]). Without a file they are refused:
  there are no downloads and never random stand-in weights.
* ``autoencoder``: the encoder EN of the project's own autoencoder (``tubeloc train
  autoencoder``), the stand-in when no VGG file is available; its ReLU layers carry VGG-16 names.

Every extractor maps an image batch (B, 3, H, W) in [0, 1] to ``{layer name: (B, C, h, w)}`` and
has a :attr:`description` string that training logs and model cards quote.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.nets.layers import named_outputs

logger = logging.getLogger(__name__)

VGG_CONFIGS: dict[str, tuple[int | str, ...]] = {
    "vgg16": (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512),
    "vgg19": (
        64,
        64,
        "M",
        128,
        128,
        "M",
        256,
        256,
        256,
        256,
        "M",
        512,
        512,
        512,
        512,
        "M",
        512,
        512,
        512,
        512,
    ),
}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class FeatureExtractor(nn.Module):
    """Frozen network returning named ReLU activations (``relu{block}_{index}``)."""

    description: str = ""

    def __init__(self, layers: nn.Sequential, names: list[str], description: str) -> None:
        super().__init__()
        self.layers = layers
        self.names = names
        self.description = description
        self.mean: torch.Tensor | None = None
        self.std: torch.Tensor | None = None
        self.requires_grad_(False)
        self.eval()

    @property
    def available(self) -> list[str]:
        return [n for n in self.names if n.startswith("relu")]

    def forward(self, image: torch.Tensor, wanted: tuple[str, ...]) -> dict[str, torch.Tensor]:
        missing = [w for w in wanted if w not in self.names]
        if missing:
            raise ConfigError(
                f"feature layer {missing[0]!r} not in {self.description} "
                f"(available: {', '.join(self.available)})"
            )
        x = image
        if self.mean is not None and self.std is not None:
            x = (x - self.mean.to(x)) / self.std.to(x)
        return named_outputs(x, self.layers, self.names, wanted)


def _vgg_layers(arch: str) -> tuple[nn.Sequential, list[str], list[int]]:
    layers: list[nn.Module] = []
    names: list[str] = []
    conv_indices: list[int] = []
    in_ch, block, index = 3, 1, 1
    for item in VGG_CONFIGS[arch]:
        if item == "M":
            layers.append(nn.MaxPool2d(2))
            names.append(f"pool{block}")
            block, index = block + 1, 1
        else:
            conv_indices.append(len(layers))
            layers += [nn.Conv2d(in_ch, int(item), 3, padding=1), nn.ReLU()]
            names += [f"conv{block}_{index}", f"relu{block}_{index}"]
            in_ch, index = int(item), index + 1
    return nn.Sequential(*layers), names, conv_indices


def vgg(arch: str, weights: str | Path | None) -> FeatureExtractor:
    """VGG-16/19 features from a torchvision-format state dict file.

    Raises:
        ConfigError: unknown ``arch`` or no weights file given.
        DataError: missing/unreadable file or keys/shapes that do not match ``arch``.
    """
    if arch not in VGG_CONFIGS:
        raise ConfigError(f"unknown VGG {arch!r} (valid: {', '.join(VGG_CONFIGS)})")
    if weights is None:
        raise ConfigError(
            f"{arch} needs a weights file (torchvision state dict, keys features.N.weight); "
            "none can be downloaded here — pass one, or use the 'autoencoder' extractor"
        )
    from tubeloc.safeload import torch_load

    path = Path(weights)
    if not path.is_file():
        raise DataError(f"{arch} weights {path} not found")
    state = torch_load(path, f"{arch} weights")
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    layers, names, conv_indices = _vgg_layers(arch)
    own = {}
    for i in conv_indices:
        for part in ("weight", "bias"):
            key = f"features.{i}.{part}"
            if key not in state:
                raise DataError(f"{arch} weights {path}: key {key} missing")
            expected = tuple(getattr(layers[i], part).shape)
            if tuple(state[key].shape) != expected:
                raise DataError(
                    f"{arch} weights {path}: {key} has shape {tuple(state[key].shape)}, "
                    f"expected {expected}"
                )
            own[f"{i}.{part}"] = state[key]
    layers.load_state_dict(own)
    extractor = FeatureExtractor(layers, names, f"{arch} (ImageNet weights from {path.name})")
    extractor.mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    extractor.std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return extractor


def autoencoder_features(weights: str | Path | None = None) -> FeatureExtractor:
    """EN of the project's autoencoder as a feature extractor (stand-in for VGG, spec §4).

    Args:
        weights: an autoencoder checkpoint (``tubeloc train autoencoder``); ``None`` = the
            shipped ``autoencoder_small.pt``.
    """
    from tubeloc.inpaint.deep import load_autoencoder

    model, path = load_autoencoder(weights)
    encoder = model.encoder
    return FeatureExtractor(
        encoder.features,
        list(encoder.names),
        f"tubeloc autoencoder EN stand-in (width {model.config.width}, {path.name}; "
        "not ImageNet VGG)",
    )


def make_extractor(name: str, weights: str | Path | None = None) -> FeatureExtractor:
    """``vgg16`` | ``vgg19`` | ``autoencoder`` (see the module docstring)."""
    if name in VGG_CONFIGS:
        extractor = vgg(name, weights)
    elif name == "autoencoder":
        extractor = autoencoder_features(weights)
    else:
        raise ConfigError(f"unknown feature extractor {name!r} (valid: vgg16, vgg19, autoencoder)")
    logger.info("feature extractor: %s", extractor.description)
    return extractor
