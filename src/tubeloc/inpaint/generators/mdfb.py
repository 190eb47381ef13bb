"""The gated MDFB model's recipe (spec ``inpaint.md`` §3): config, losses, D, schedule, shipping.

The network itself is :class:`tubeloc.inpaint.nets.mdfb.MDFBGenerator` (torch, imported on use).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from tubeloc.inpaint.generators.base import GENERATORS, GeneratorRecipe, Outputs, Schedule, Scores

__all__ = ["MDFB_RATES", "SD_RATES", "MDFBConfig", "MDFBLossWeights", "MDFBRecipe"]

MDFB_RATES = (1, 2, 3, 4, 6, 8, 10)  # spec §3: seven rates listed for six convs
SD_RATES = (2, 4, 8, 16)  # spec §3: SD / SDFB rates for blocks 1-4


@dataclass(frozen=True)
class MDFBConfig:
    """Gated MDFB generator configuration (spec ``inpaint.md`` §3; ablation table in targets)."""

    width: float = 1.0  # channel multiplier; 1.0 = 128 channels at H/4 (spec §3)
    variant: Literal["mdfb", "sd", "sdfb"] = "mdfb"  # spec §3 ablations SD / SDFB
    rates: tuple[int, ...] = MDFB_RATES[:6]  # MDFB dilation rates; spec §3, our default first 6
    n_blocks: int = 4  # number of MDFBs; spec §3 "Four MDFBs"
    aux: bool = True  # build the auxiliary CA branch (used in training); spec §3
    concat_aux: bool = False  # "concatenate D_a" reading: keep CA at test time; spec §3, off
    ca_downsample: int = 1  # CA on features pooled by this factor (1 = at H/4); memory option
    ca_softmax_scale: float = 10.0  # CA softmax temperature; DeepFill v1, not in the source
    init_scale: float = 1.0  # Kaiming-normal scale; not published for this model, chosen 1.0

    def __post_init__(self) -> None:
        if self.width <= 0:
            raise ValueError(f"width must be > 0, got {self.width}")
        if self.variant == "mdfb" and len(self.rates) != 6:
            raise ValueError(f"MDFB needs six rates, got {self.rates}")
        if self.concat_aux and not self.aux:
            raise ValueError("concat_aux needs aux=True")

    def channels(self, base: int) -> int:
        """``base`` channels scaled by :attr:`width` (at least 4, even)."""
        return max(4, 2 * round(base * self.width / 2))


@dataclass(frozen=True)
class MDFBLossWeights:
    """λs of the MDFB model's total loss (spec §3)."""

    hole: float = 1.0  # L1 weight on missing pixels of I_c and I_a; spec §3
    valid: float = 1.2  # L1 weight on valid pixels of I_c and I_a; spec §3
    adv: float = 0.005  # hinge adversarial; spec §3
    pd_aux: float = 0.01  # λ_a of L_a,PD (F_a vs EN(I_gt)); spec §3
    pd_main: float = 0.005  # λ_m of L_m,PD (φ = relu4_2 of I_out vs I_gt); spec §3
    tv: float = 0.1  # TV on I_out; spec §3


@GENERATORS.register("mdfb", MDFBConfig)
class MDFBRecipe(GeneratorRecipe):
    """Gated MDFB network with an auxiliary contextual-attention branch (spec §3)."""

    config: MDFBConfig
    loss_weights = MDFBLossWeights
    # spec §3: 5 warm-up epochs, 95 with D, lr 1e-4 halved at epochs 20, 40, 60, 80;
    # lr_d not published (4e-4, as DeepGIN)
    schedule = Schedule(warmup_epochs=5.0, gan_epochs=95.0, lr_g=1e-4, lr_d=4e-4)
    weights = "mdfb_small.pt"
    card = "docs/models/mdfb_small.md"
    summary_keys = ("width", "variant")

    def build(self) -> Any:
        from tubeloc.inpaint.nets.mdfb import MDFBGenerator

        return MDFBGenerator(self.config)

    def build_discriminator(self) -> Any:
        from tubeloc.inpaint.nets.discriminators import DiscriminatorConfig, SNPatchGAN

        # SN-PatchGAN on the image alone; ndf scales with the width (64·w; not published)
        return SNPatchGAN(DiscriminatorConfig(ndf=max(8, round(64 * self.config.width))))

    def generator_loss(
        self, context: Any, outputs: Outputs, image: Any, mask: Any, fake_scores: Scores | None
    ) -> dict[str, Any]:
        """L1 on I_c and on the aux branch's DE(F_a); with D also the PDL of F_a vs EN(I_gt) and
        of relu4_2 features of I_out vs I_gt, hinge and TV (spec §3, eq. 4.11-4.14)."""
        import torch

        L, w, config = context.losses, context.weights, context.config
        terms: dict[str, Any] = {}
        terms["l1"] = L.masked_l1(outputs["out"], image, mask, w.hole, w.valid)
        aux = outputs.get("aux")
        if aux is not None:
            ae = context.autoencoder()
            image_aux = ae.decoder(aux)
            terms["l1_aux"] = L.masked_l1(image_aux, image, mask, w.hole, w.valid)
            if fake_scores is not None:
                with torch.no_grad():
                    target = ae.encoder(image)
                terms["pd_aux"] = w.pd_aux * L.projected_distribution_loss(
                    aux, target, config.pdl_form, config.pdl_normalize
                )
        if fake_scores is not None:
            ext = context.extractor()
            f_gt = ext(image, ("relu4_2",))["relu4_2"].detach()
            f_out = ext(outputs["completed"], ("relu4_2",))["relu4_2"]
            terms["pd_main"] = w.pd_main * L.projected_distribution_loss(
                f_out, f_gt, config.pdl_form, config.pdl_normalize
            )
            terms["adv"] = w.adv * L.hinge_g(fake_scores)
            terms["tv"] = w.tv * L.tv_loss(outputs["completed"])
        return terms

    def lr_factor(self, epoch: float, warmup_epochs: float, gan_epochs: float) -> float:
        """Halved at epochs 20, 40, 60, 80 of 100 (spec §3), scaled to the run's total."""
        total = warmup_epochs + gan_epochs
        scale = total / 100.0 if total > 0 else 1.0
        halvings = sum(epoch >= m * scale for m in (20, 40, 60, 80))
        return float(0.5**halvings)

    def auto_strategy(self, long_side: int, native: int) -> tuple[str, str] | None:
        if long_side <= 2 * native:
            return "direct", f"MDFB runs {2 * native} in one pass"
        return "tile", f"MDFB tiles large images ({native} px tiles)"

    def parameter_parts(self, network: Any) -> dict[str, Any]:
        from tubeloc.inpaint.nets.layers import count_parameters

        if network.aux_branch is None:
            return {}
        aux = count_parameters(network.aux_branch)
        total = count_parameters(network)
        return {
            "aux branch (training only)": aux,
            "test-time generator": total - (0 if network.config.concat_aux else aux),
        }
