"""A toy third inpainting generator, written the way a real one is added: this one file.

Importing it registers ``toy`` in ``GENERATORS`` (the decorator below is the registration
line); nothing else in tubeloc is touched, and :mod:`test_toy_generator` runs it through
``inpaint()``, every large-image strategy, the CLI, training and ONNX export. A real model
would live in ``src/tubeloc/inpaint/generators/<name>.py`` (network in ``nets/<name>.py``, torch
imported inside ``build``) plus one import line in ``generators/__init__.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from tubeloc.inpaint.generators import GENERATORS, GeneratorRecipe, Outputs, Schedule, Scores


@dataclass(frozen=True)
class ToyConfig:
    """Toy generator settings."""

    width: int = 8  # hidden channels; chosen small so a step takes milliseconds

    def __post_init__(self) -> None:
        if self.width < 1:
            raise ValueError(f"width must be >= 1, got {self.width}")


@dataclass(frozen=True)
class ToyLossWeights:
    """λs of the toy loss: masked L1 plus a hinge adversarial term."""

    hole: float = 1.0  # L1 weight of hole pixels
    valid: float = 1.0  # L1 weight of valid pixels
    adv: float = 0.01  # hinge adversarial weight


class ToyNet(nn.Module):
    """Conv (stride 2) → conv → nearest ×2 → conv to RGB: (B, 3, H, W), (B, 1, H, W) → dict."""

    multiple = 2

    def __init__(self, config: ToyConfig) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.body = nn.Sequential(
            nn.Conv2d(4, w, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(w, w, 3, padding=1),
            nn.ReLU(),
            nn.Upsample(scale_factor=2, mode="nearest"),
            nn.Conv2d(w, 3, 3, padding=1),
            nn.Sigmoid(),
        )

    def forward(self, image: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        masked = image * (1.0 - mask)
        out = self.body(torch.cat([masked, mask], dim=1))
        return {"out": out, "completed": out * mask + masked}

    def inpaint(self, image: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        out = self(image, mask)["out"]
        return out.clamp(0.0, 1.0) * mask + image * (1.0 - mask)


class ToyDiscriminator(nn.Module):
    """One stride-2 conv to a score map: (B, 3, H, W) → [(B, 1, H/2, W/2)]."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(3, width, 3, stride=2, padding=1), nn.LeakyReLU(0.2), nn.Conv2d(width, 1, 1)
        )

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        return [self.body(image)]


@GENERATORS.register("toy", ToyConfig)
class ToyRecipe(GeneratorRecipe):
    """Toy generator for the tests: three convs, an unconditional one-conv discriminator."""

    config: ToyConfig
    loss_weights = ToyLossWeights
    schedule = Schedule(warmup_epochs=1.0, gan_epochs=1.0, lr_g=1e-3, lr_d=1e-3)
    native_size = 32
    summary_keys = ("width",)

    def build(self) -> Any:
        return ToyNet(self.config)

    def build_discriminator(self) -> Any:
        return ToyDiscriminator(self.config.width)

    def generator_loss(
        self, context: Any, outputs: Outputs, image: Any, mask: Any, fake_scores: Scores | None
    ) -> dict[str, Any]:
        L, w = context.losses, context.weights
        terms = {"l1": L.masked_l1(outputs["out"], image, mask, w.hole, w.valid)}
        if fake_scores is not None:
            terms["adv"] = w.adv * L.hinge_g(fake_scores)
        return terms
