"""Building blocks shared by the inpainting generators and discriminators (spec ``inpaint.md``).

* :func:`conv` — replicate-padded convolution ("same" size for stride 1, exact ``/stride`` for
  stride 2 with even kernels), as DeepGIN uses (spec §2).
* :func:`small_init_` — Kaiming-normal initialization scaled by 0.1 (ESRGAN / DeepGIN, spec §2).
* :class:`GatedConv2d` — ``φ(conv_f(x)) · σ(conv_g(x))`` (DeepFill v2, Yu et al. 2019; spec §3).
* :class:`NonLocalBlock` — Wang et al. 2018 embedded-Gaussian non-local block with the output
  1 × 1 convolution initialized to zero so the block starts as the identity (spec §2).
* :func:`sn_conv` — spectral-normalized convolution for the discriminators (Miyato et al. 2018).

No normalization layers anywhere (spec §2: removed to avoid artefacts, as in ESRGAN).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

NEGATIVE_SLOPE = 0.2  # LeakyReLU slope, spec §2 ("LeakyReLU(0.2)")


def _same_padding(kernel: int, stride: int, dilation: int) -> tuple[int, int, int, int]:
    """(left, right, top, bottom) padding giving ``ceil(size / stride)`` outputs."""
    total = dilation * (kernel - 1) + 1 - stride
    total = max(total, 0)
    before = total // 2
    after = total - before
    return before, after, before, after


class PaddedConv2d(nn.Module):
    """Conv2d with explicit (possibly asymmetric) replicate/zero padding to "same" size.

    Args:
        in_ch, out_ch: channels.
        kernel: square kernel size.
        stride: 1 or 2 (output ``ceil(H / stride)``).
        dilation: dilation rate.
        pad_mode: ``"replicate"`` (generators, spec §2) or ``"zeros"`` (discriminators).
        bias: add a bias.

    Shapes: ``(B, in_ch, H, W)`` → ``(B, out_ch, ceil(H/stride), ceil(W/stride))``.
    """

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel: int,
        stride: int = 1,
        dilation: int = 1,
        pad_mode: str = "replicate",
        bias: bool = True,
    ) -> None:
        super().__init__()
        self.padding = _same_padding(kernel, stride, dilation)
        self.pad_mode = pad_mode
        self.conv = nn.Conv2d(in_ch, out_ch, kernel, stride, 0, dilation, bias=bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if any(self.padding):
            if self.pad_mode == "replicate":  # valid for any pad size (unlike reflect)
                x = F.pad(x, self.padding, mode="replicate")
            else:
                x = F.pad(x, self.padding, mode="constant", value=0.0)
        return self.conv(x)


def conv(
    in_ch: int, out_ch: int, kernel: int = 3, stride: int = 1, dilation: int = 1
) -> PaddedConv2d:
    """A replicate-padded "same" convolution (spec §2)."""
    return PaddedConv2d(in_ch, out_ch, kernel, stride, dilation, pad_mode="replicate")


def act() -> nn.LeakyReLU:
    """LeakyReLU(0.2) (spec §2)."""
    return nn.LeakyReLU(NEGATIVE_SLOPE, inplace=False)


def small_init_(module: nn.Module, scale: float = 0.1) -> nn.Module:
    """Kaiming-normal init scaled by ``scale`` on every conv of ``module``; biases zero.

    Spec §2 ("small initialization (Kaiming normal scaled by 0.1)", as in ESRGAN). Modules
    marked ``_zero_init`` (the non-local output convolutions) are left at zero.
    """
    for m in module.modules():
        if isinstance(m, nn.Conv2d) and not getattr(m, "_zero_init", False):
            nn.init.kaiming_normal_(m.weight, a=NEGATIVE_SLOPE, nonlinearity="leaky_relu")
            with torch.no_grad():
                m.weight.mul_(scale)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
    return module


class GatedConv2d(nn.Module):
    """Gated convolution ``φ(conv_f(x)) · σ(conv_g(x))`` (DeepFill v2; spec §3).

    Args:
        in_ch, out_ch: channels.
        kernel, stride, dilation: as :class:`PaddedConv2d`.
        activation: apply ``φ`` = LeakyReLU(0.2); ``False`` for the last layer.

    Shapes: ``(B, in_ch, H, W)`` → ``(B, out_ch, ceil(H/stride), ceil(W/stride))``.
    """

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel: int = 3,
        stride: int = 1,
        dilation: int = 1,
        activation: bool = True,
    ) -> None:
        super().__init__()
        # one conv producing both the feature and the gate halves (same parameters as two)
        self.conv = PaddedConv2d(in_ch, 2 * out_ch, kernel, stride, dilation)
        self.activation = activation
        self.out_ch = out_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feature, gate = self.conv(x).split(self.out_ch, dim=1)
        if self.activation:
            feature = F.leaky_relu(feature, NEGATIVE_SLOPE)
        return feature * torch.sigmoid(gate)


class NonLocalBlock(nn.Module):
    """Non-local (self-attention) block, embedded Gaussian (Wang et al. 2018; spec §2).

    ``θ, φ, g`` are 1 × 1 convs to ``C / 2``; attention ``softmax(θᵀφ)`` over all positions;
    the output 1 × 1 conv back to ``C`` is zero-initialized; residual connection.

    Shapes: ``(B, C, H, W)`` → ``(B, C, H, W)``.

    The ``(HW, HW)`` attention matrix is computed ``chunk`` query rows at a time once it would
    exceed :attr:`max_elements` entries per image (our choice, 2**24 = 64 MB in float32): the
    result is the same (softmax runs over the keys of each query row), the memory bounded — a
    1024 × 1024 image in one pass puts 65 536 positions into DeepGIN's 64-scale block, whose
    full matrix would need 17 GB.
    """

    max_elements = 1 << 24

    def __init__(self, channels: int) -> None:
        super().__init__()
        inner = max(channels // 2, 1)
        self.theta = nn.Conv2d(channels, inner, 1)
        # no bias on φ: θᵀb_φ is constant over keys, so softmax ignores it (a dead parameter)
        self.phi = nn.Conv2d(channels, inner, 1, bias=False)
        self.g = nn.Conv2d(channels, inner, 1)
        self.out = nn.Conv2d(inner, channels, 1)
        self.out._zero_init = True  # type: ignore[assignment]
        nn.init.zeros_(self.out.weight)
        assert self.out.bias is not None
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        theta = self.theta(x).flatten(2).transpose(1, 2)  # (B, HW, C/2)
        phi = self.phi(x).flatten(2)  # (B, C/2, HW)
        g = self.g(x).flatten(2).transpose(1, 2)  # (B, HW, C/2)
        n = h * w
        if n * n <= self.max_elements:
            attended = torch.softmax(theta @ phi, dim=-1) @ g  # (B, HW, HW) @ (B, HW, C/2)
        else:
            step = max(1, self.max_elements // n)
            rows = [theta[:, i : i + step] for i in range(0, n, step)]
            attended = torch.cat([torch.softmax(r @ phi, dim=-1) @ g for r in rows], dim=1)
        y = attended.transpose(1, 2).reshape(b, -1, h, w)
        return x + self.out(y)


def sn_conv(
    in_ch: int, out_ch: int, kernel: int, stride: int = 1, pad_mode: str = "zeros"
) -> nn.Module:
    """Spectral-normalized "same" convolution (Miyato et al. 2018; spec §2, §3 discriminators)."""
    layer = PaddedConv2d(in_ch, out_ch, kernel, stride, pad_mode=pad_mode)
    nn.utils.parametrizations.spectral_norm(layer.conv)  # registers the parametrization in place
    return layer


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def named_outputs(
    x: torch.Tensor, layers: nn.Sequential, names: list[str], wanted: tuple[str, ...]
) -> dict[str, torch.Tensor]:
    """Run ``layers`` in order; the outputs of those whose name is in ``wanted``.

    Stops after the last one needed. ``names[i]`` names ``layers[i]`` (feature taps of the
    perceptual and style losses: the VGG extractor and our autoencoder's encoder).
    """
    result: dict[str, torch.Tensor] = {}
    for layer, name in zip(layers, names, strict=True):
        x = layer(x)
        if name in wanted:
            result[name] = x
            if len(result) == len(wanted):
                break
    return result
