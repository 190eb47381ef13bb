"""DeepGIN's recipe (ECCV-W 2020; spec ``inpaint.md`` §2): config, losses, D, schedule, shipping.

The network itself is :class:`tubeloc.inpaint.nets.deepgin.DeepGIN` (torch, imported on use).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from tubeloc.inpaint.generators.base import GENERATORS, GeneratorRecipe, Outputs, Schedule, Scores

__all__ = ["DeepGINConfig", "DeepGINLossWeights", "DeepGINRecipe"]


@dataclass(frozen=True)
class DeepGINConfig:
    """DeepGIN generator configuration (spec ``inpaint.md`` §2, ablation table 4.1)."""

    ngf: int = 64  # base width; spec §2 "Base width ngf = 64"
    block: Literal["standard", "dilated", "spd"] = "spd"  # residual block type; table 4.1
    attention: Literal["none", "sa", "mssa"] = "mssa"  # G2 attention; table 4.1 (SA / MSSA)
    back_projection: bool = True  # BP at H/4 with learned weight map; table 4.1 "+BP"
    coarse_only: bool = False  # G1 only (8.2 M at ngf 64); table 4.1 "coarse-only"
    n_blocks: int = 6  # residual blocks in each generator; spec §2 "six SPD blocks"
    dilated_rate: int = 2  # rate of the "dilated" ablation block; not published, chosen 2
    init_scale: float = 0.1  # Kaiming normal × 0.1; spec §2 "small initialization"

    def __post_init__(self) -> None:
        if self.ngf < 8 or self.ngf % 8:
            raise ValueError(f"ngf must be a positive multiple of 8, got {self.ngf}")


@dataclass(frozen=True)
class DeepGINLossWeights:
    """λs of DeepGIN's total loss (spec §2, eq. 4.1-4.7)."""

    hole: float = 5.0  # λ_hole on missing pixels in every L1 pair; spec §2
    valid: float = 1.0  # weight of valid pixels in every L1 pair; spec §2 ("+ L1(valid)")
    adv: float = 0.001  # λ_adv, hinge over both discriminators; spec §2
    perceptual: float = 0.05  # λ_perceptual (VGG-19 relu1_1..relu5_1); spec §2
    style: float = 80.0  # λ_style (Gram / C·H·W); spec §2
    tv: float = 0.1  # λ_tv on I_compltd; spec §2


# spec §2: the perceptual / style layers (VGG-19); an extractor without some of them uses the rest
PERCEPTUAL_LAYERS = ("relu1_1", "relu2_1", "relu3_1", "relu4_1", "relu5_1")


@GENERATORS.register("deepgin", DeepGINConfig)
class DeepGINRecipe(GeneratorRecipe):
    """DeepGIN: coarse G1 + refinement G2 (SPD blocks, MSSA, back projection; spec §2)."""

    config: DeepGINConfig
    loss_weights = DeepGINLossWeights
    # spec §2: warm-up 10 epochs, 100 with D, lr 1e-4 / 4e-4, constant 10 epochs then linear→0
    schedule = Schedule(warmup_epochs=10.0, gan_epochs=100.0, lr_g=1e-4, lr_d=4e-4)
    train_subsample = True  # spec §2 "sub-sample image": one phase of a 2·size image per step
    weights = "deepgin_small.pt"
    card = "docs/models/deepgin_small.md"
    summary_keys = ("ngf", "block", "attention", "back_projection", "coarse_only")

    def build(self) -> Any:
        from tubeloc.inpaint.nets.deepgin import DeepGIN

        return DeepGIN(self.config)

    def build_discriminator(self) -> Any:
        from tubeloc.inpaint.nets.discriminators import DeepGINDiscriminator, DiscriminatorConfig

        # two conditional PatchGANs; small generators get small ones (ndf = ngf; not published)
        return DeepGINDiscriminator(DiscriminatorConfig(ndf=int(self.config.ngf)))

    def discriminator_scores(self, discriminator: Any, masked: Any, image: Any) -> Scores:
        return list(discriminator(masked, image))  # conditional on the network's input

    def generator_loss(
        self, context: Any, outputs: Outputs, image: Any, mask: Any, fake_scores: Scores | None
    ) -> dict[str, Any]:
        """L1 over (I_coarse, I_gt), (I_out, I_gt), (I_lr, I_gt↓4); with D also hinge,
        perceptual and style on I_out and I_compltd, and TV on I_compltd (eq. 4.1-4.7)."""
        import torch.nn.functional as F

        L, w = context.losses, context.weights
        terms: dict[str, Any] = {}
        l1 = L.masked_l1(outputs["coarse"], image, mask, w.hole, w.valid)
        if outputs["coarse"] is not outputs["out"]:
            l1 = l1 + L.masked_l1(outputs["out"], image, mask, w.hole, w.valid)
        if outputs["lr"] is not None:
            l1 = l1 + L.masked_l1(outputs["lr"], F.avg_pool2d(image, 4), mask, w.hole, w.valid)
        terms["l1"] = l1
        if fake_scores is not None:
            ext = context.extractor()
            layers = tuple(name for name in PERCEPTUAL_LAYERS if name in ext.names)
            f_gt = {k: v.detach() for k, v in ext(image, layers).items()}
            f_out = ext(outputs["out"], layers)
            f_comp = ext(outputs["completed"], layers)
            terms["adv"] = w.adv * L.hinge_g(fake_scores)
            terms["perceptual"] = w.perceptual * (
                L.perceptual_loss(f_out, f_gt) + L.perceptual_loss(f_comp, f_gt)
            )
            terms["style"] = w.style * (L.style_loss(f_out, f_gt) + L.style_loss(f_comp, f_gt))
            terms["tv"] = w.tv * L.tv_loss(outputs["completed"])
        return terms

    def lr_factor(self, epoch: float, warmup_epochs: float, gan_epochs: float) -> float:
        """Constant through the warm-up and the first 10 GAN epochs, then linear decay to 0 at
        the end (spec §2)."""
        total = warmup_epochs + gan_epochs
        start = warmup_epochs + min(10.0, gan_epochs)
        if epoch <= start or total <= start:
            return 1.0
        return max(0.0, 1.0 - (epoch - start) / (total - start))

    def auto_strategy(self, long_side: int, native: int) -> tuple[str, str] | None:
        return "subsample", "DeepGIN's sub-sampling scheme for large images"

    def parameter_parts(self, network: Any) -> dict[str, Any]:
        from tubeloc.inpaint.nets.layers import count_parameters

        parts: dict[str, Any] = {"coarse (G1)": count_parameters(network.coarse)}
        if network.refine is not None:
            parts["refinement (G2)"] = count_parameters(network.refine)
        parts["source"] = "42.9 M full (SPD-MSSA-BP), 8.2 M coarse-only at ngf 64"
        return parts
