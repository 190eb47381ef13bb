"""The CALC-style convolutional autoencoder (``deep.md`` §1; Merrill & Huang, RSS 2018).

Encoder (the descriptor network), for one ``(1, 120, 160)`` grayscale input in [0, 1]:

=====  ===================  ============  ===============================================
layer  kernel / stride/pad  out channels  then
=====  ===================  ============  ===============================================
conv1  5 / 2 / 4            64            ReLU, max-pool 3 / 2 (ceil mode), LRN(5, 1e-4, 0.75)
conv2  4 / 1 / 2            128           ReLU, max-pool 3 / 2 (ceil mode), LRN(5, 1e-4, 0.75)
conv3  3 / 1 / 0            4             ReLU, flatten → 4 × 14 × 19 = 1 064
=====  ===================  ============  ===============================================

Spatial sizes: 120 × 160 → conv1 62 × 82 → pool 31 × 41 → conv2 32 × 42 → pool 16 × 21 →
conv3 14 × 19 (Caffe's ceil-mode pooling; floor mode would give 13 × 18).
The LRN divides ``alpha`` by the window size as Caffe's LRN (and ``torch.nn.LocalResponseNorm``)
does, so the published (size 5, α 1e-4, β 0.75, k 1) carry over unchanged; it is computed as a
fixed banded 1 × 1 convolution over the squared activations (:class:`ChannelLRN`), equal to
``torch.nn.LocalResponseNorm`` to float rounding (tested) and 2-3× faster to train on a CPU,
and it exports to plain ONNX ``Conv``/``Pow``/``Div`` nodes.

Decoder (training only): fc 1 064 → sigmoid → fc 2 048 → sigmoid → fc ``D_hog`` → sigmoid; the
loss is the (squared) Euclidean distance to the HOG vector of the paired image
(:mod:`tubeloc.nn.hog_target`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from tubeloc.errors import DataError

__all__ = [
    "DESCRIPTOR_DIM",
    "HOG_DIM",
    "INPUT_NORMS",
    "INPUT_SIZE",
    "CalcAutoencoder",
    "CalcDecoder",
    "CalcEncoder",
    "ChannelLRN",
    "InputLCN",
    "check_encoder_state",
    "encoder_shapes",
]

INPUT_SIZE = (160, 120)  # (width, height) of the network input (deep.md §1)
DESCRIPTOR_DIM = 4 * 14 * 19  # 1 064 values (deep.md §1)
HOG_DIM = 3648  # CALC's HOG target length on 160 × 120 (deep.md §1)


class ChannelLRN(nn.Module):
    """Cross-channel local response normalization as a banded 1 × 1 convolution.

    ``y = x / (k + alpha / size * sum_{|c' - c| <= size // 2} x_{c'}^2) ** beta`` — the same
    function as ``torch.nn.LocalResponseNorm(size, alpha, beta, k)`` (zero padding over the
    channel axis, odd ``size``); the window sum is one matrix product with a fixed ``(C, C)``
    band instead of torch's padded 3-D average pool, whose backward pass dominated a CPU
    training step. The band is a non-persistent buffer: weights files are unchanged.
    """

    def __init__(
        self, channels: int, size: int = 5, alpha: float = 1e-4, beta: float = 0.75, k: float = 1.0
    ) -> None:
        super().__init__()
        if size % 2 != 1:
            raise ValueError(f"LRN size must be odd, got {size}")
        idx = torch.arange(channels)
        band = ((idx[:, None] - idx[None, :]).abs() <= size // 2).float() * (alpha / size)
        self.register_buffer("band", band.view(channels, channels, 1, 1), persistent=False)
        self.size, self.alpha, self.beta, self.k = size, alpha, beta, k

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        band: torch.Tensor = self.band.to(dtype=x.dtype)  # type: ignore[assignment]
        return x / (self.k + nn.functional.conv2d(x * x, band)).pow(self.beta)


INPUT_NORMS = ("none", "lcn")


class InputLCN(nn.Module):
    """Local contrast normalization of the input image (our addition; ``input_norm="lcn"``).

    ``y = clip(0.5 + gain · (x − m) / sqrt(v + eps), 0, 1)`` with ``m`` and ``v`` the Gaussian-
    weighted local mean and variance of ``x`` (σ = ``sigma`` pixels of the 160 × 120 input,
    kernel ``2 · ceil(3σ) + 1``, mirrored border as OpenCV's default ``BORDER_REFLECT_101``).
    The output stays in [0, 1] like ``deep.md`` §1's input. Why: the hand-made descriptors that
    survive night (SeqSLAM's patch-normalized low-res image) normalize contrast locally; the
    plain CALC input does not. Measured before training anything (GardensPoint day_right →
    night_right, frames 100–199, single NN, max F1 at tolerance 5): an *untrained* encoder
    scored 0.415 on the plain input and 0.592 on this one. ``sigma`` 8, ``eps`` 1e-3 (a floor of
    ~8 grey levels on the standard deviation, so dark noise is not blown up) and ``gain`` 0.2
    were the first values tried, not tuned. Fixed, non-persistent buffers: weights files hold
    no extra parameters.
    """

    def __init__(self, sigma: float = 8.0, eps: float = 1e-3, gain: float = 0.2) -> None:
        super().__init__()
        radius = math.ceil(3.0 * sigma)
        t = torch.arange(-radius, radius + 1, dtype=torch.float64)
        g = torch.exp(-0.5 * (t / sigma) ** 2)
        g = (g / g.sum()).float()
        # two channels (x and x^2) blurred at once: a grouped conv per axis
        self.register_buffer("kx", g.view(1, 1, 1, -1).repeat(2, 1, 1, 1), persistent=False)
        self.register_buffer("ky", g.view(1, 1, -1, 1).repeat(2, 1, 1, 1), persistent=False)
        self.radius, self.sigma, self.eps, self.gain = radius, sigma, eps, gain

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r = self.radius
        both = torch.cat([x, x * x], dim=1)
        kx: torch.Tensor = self.kx.to(dtype=x.dtype)  # type: ignore[assignment]
        ky: torch.Tensor = self.ky.to(dtype=x.dtype)  # type: ignore[assignment]
        both = nn.functional.pad(both, (r, r, 0, 0), mode="reflect")
        both = nn.functional.conv2d(both, kx, groups=2)
        both = nn.functional.pad(both, (0, 0, r, r), mode="reflect")
        both = nn.functional.conv2d(both, ky, groups=2)
        mean, sq = both[:, :1], both[:, 1:]
        var = torch.clamp(sq - mean * mean, min=0.0)
        return torch.clamp(0.5 + self.gain * (x - mean) / torch.sqrt(var + self.eps), 0.0, 1.0)


class CalcEncoder(nn.Module):
    """The descriptor network of ``deep.md`` §1.

    Input ``(n, 1, 120, 160) float32`` in [0, 1]; output ``(n, 1064) float32`` (ReLU'd, not
    normalized: the descriptor plug-in L2-normalizes it). ``input_norm = "lcn"`` puts
    :class:`InputLCN` in front of conv1 (our addition; ``"none"`` = the source's network); it
    has no weights, so both read the same weights files, and the file's ``meta`` says which the
    weights were trained with (:func:`tubeloc.nn.weights.load_encoder`).
    """

    def __init__(self, input_norm: str = "none") -> None:
        super().__init__()
        if input_norm not in INPUT_NORMS:
            raise ValueError(f"input_norm must be one of {INPUT_NORMS}, got {input_norm!r}")
        self.input_norm = input_norm
        self.lcn = InputLCN() if input_norm == "lcn" else None
        self.conv1 = nn.Conv2d(1, 64, kernel_size=5, stride=2, padding=4)
        self.pool1 = nn.MaxPool2d(kernel_size=3, stride=2, ceil_mode=True)
        self.norm1 = ChannelLRN(64, 5, alpha=1e-4, beta=0.75, k=1.0)
        self.conv2 = nn.Conv2d(64, 128, kernel_size=4, stride=1, padding=2)
        self.pool2 = nn.MaxPool2d(kernel_size=3, stride=2, ceil_mode=True)
        self.norm2 = ChannelLRN(128, 5, alpha=1e-4, beta=0.75, k=1.0)
        self.conv3 = nn.Conv2d(128, 4, kernel_size=3, stride=1, padding=0)
        # He-normal weights, zero biases (not published; our choice by measurement: with
        # PyTorch's default init all four conv3 channels died (ReLU output 0 for every input)
        # within ~10 Adam steps at lr 3e-4, with He init none did).
        for conv in (self.conv1, self.conv2, self.conv3):
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)  # type: ignore[arg-type]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.lcn is not None:
            x = self.lcn(x)
        x = self.norm1(self.pool1(torch.relu(self.conv1(x))))
        x = self.norm2(self.pool2(torch.relu(self.conv2(x))))
        x = torch.relu(self.conv3(x))
        return torch.flatten(x, 1)


class CalcDecoder(nn.Module):
    """Training decoder: fc 1 064 → sigmoid → fc 2 048 → sigmoid → fc ``hog_dim`` → sigmoid."""

    def __init__(self, hog_dim: int = HOG_DIM, code_dim: int = DESCRIPTOR_DIM) -> None:
        super().__init__()
        self.fc1 = nn.Linear(code_dim, 1064)
        self.fc2 = nn.Linear(1064, 2048)
        self.fc3 = nn.Linear(2048, hog_dim)

    def init_output(self, mean_target: torch.Tensor) -> None:
        """Start the output at the mean target: ``fc3.bias = logit(mean)``, ``fc3.weight`` / 10.

        Not published; our choice by measurement: together with the encoder's He init it keeps
        the encoder's ReLU units alive through the first steps, whose large loss otherwise
        drives them all to zero.
        """
        mean = mean_target.clamp(1e-3, 1 - 1e-3)
        with torch.no_grad():
            self.fc3.bias.copy_(torch.log(mean / (1 - mean)))
            self.fc3.weight.mul_(0.1)

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        x = torch.sigmoid(self.fc1(code))
        x = torch.sigmoid(self.fc2(x))
        return torch.sigmoid(self.fc3(x))


class CalcAutoencoder(nn.Module):
    """Encoder + decoder; ``forward`` returns the predicted HOG ``(n, hog_dim)`` in (0, 1)."""

    def __init__(self, hog_dim: int = HOG_DIM, input_norm: str = "none") -> None:
        super().__init__()
        self.encoder = CalcEncoder(input_norm)
        self.decoder = CalcDecoder(hog_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))


def encoder_shapes() -> dict[str, tuple[int, ...]]:
    """Parameter name → shape of a :class:`CalcEncoder` (what a weights file must hold)."""
    return {k: tuple(v.shape) for k, v in CalcEncoder().state_dict().items()}


def check_encoder_state(state: Mapping[str, Any], where: str) -> None:
    """Raise :class:`DataError` naming expected vs. found when ``state`` is not a CALC encoder.

    Args:
        state: a state dict (name → tensor/array).
        where: the file it came from, for the message.
    """
    expected = encoder_shapes()
    missing = [k for k in expected if k not in state]
    if missing:
        found = ", ".join(sorted(state)[:6]) or "nothing"
        raise DataError(
            f"{where}: not a CALC encoder: missing {', '.join(missing[:3])} (found {found})"
        )
    for key, shape in expected.items():
        got = tuple(state[key].shape)
        if got != shape:
            raise DataError(f"{where}: wrong architecture: {key} has shape {got}, expected {shape}")
    extra = sorted(set(state) - set(expected))
    if extra:
        raise DataError(
            f"{where}: unexpected parameters for a CALC encoder: {', '.join(extra[:3])}"
        )
