"""Building blocks: padded convs, gated conv, non-local block, small init, spectral norm."""

from __future__ import annotations

import pytest
import torch

from tubeloc.inpaint.nets.layers import (
    GatedConv2d,
    NonLocalBlock,
    PaddedConv2d,
    count_parameters,
    small_init_,
    sn_conv,
)


@pytest.mark.parametrize(
    ("kernel", "stride", "dilation"), [(3, 1, 1), (7, 1, 1), (4, 2, 1), (3, 1, 10)]
)
def test_padded_conv_shapes(kernel: int, stride: int, dilation: int) -> None:
    layer = PaddedConv2d(3, 5, kernel, stride, dilation)
    y = layer(torch.rand(1, 3, 32, 32))
    assert y.shape == (1, 5, 32 // stride, 32 // stride)


def test_replicate_padding_known_answer() -> None:
    # a 3 × 3 box filter over a constant image with replicate padding stays constant at the border
    layer = PaddedConv2d(1, 1, 3)
    with torch.no_grad():
        layer.conv.weight.fill_(1.0 / 9)
        layer.conv.bias.zero_()
    y = layer(torch.full((1, 1, 8, 8), 2.0))
    assert torch.allclose(y, torch.full_like(y, 2.0))


def test_gated_conv_is_feature_times_gate() -> None:
    layer = GatedConv2d(2, 3, 3)
    x = torch.rand(1, 2, 8, 8)
    raw = layer.conv(x)
    expected = torch.nn.functional.leaky_relu(raw[:, :3], 0.2) * torch.sigmoid(raw[:, 3:])
    assert torch.allclose(layer(x), expected)
    assert count_parameters(layer) == 2 * (2 * 3 * 9 + 3)


def test_non_local_starts_as_identity_and_learns() -> None:
    block = NonLocalBlock(8)
    x = torch.rand(2, 8, 6, 6)
    assert torch.equal(block(x), x)  # zero-initialized output conv
    block(x).square().sum().backward()
    assert block.out.weight.grad is not None and block.out.weight.grad.abs().sum() > 0


def test_non_local_in_row_chunks_equals_the_full_matrix(monkeypatch) -> None:
    torch.manual_seed(0)
    block = NonLocalBlock(4)
    torch.nn.init.normal_(block.out.weight)  # not the identity, so attention shows
    x = torch.rand(2, 4, 6, 5)  # 30 positions: 900 entries
    full = block(x)
    monkeypatch.setattr(NonLocalBlock, "max_elements", 64)  # 2 query rows per chunk
    chunked = block(x)
    assert not torch.equal(full, x)
    assert torch.allclose(chunked, full, atol=1e-6)


def test_small_init_scales_weights_and_keeps_zero_init() -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(64, 64, 3), NonLocalBlock(4))
    reference = torch.nn.Conv2d(64, 64, 3)
    torch.nn.init.kaiming_normal_(reference.weight, a=0.2, nonlinearity="leaky_relu")
    small_init_(net, 0.1)
    ratio = net[0].weight.detach().std() / reference.weight.detach().std()
    assert 0.08 < float(ratio) < 0.12
    assert not net[1].out.weight.any()


def test_spectral_norm_bounds_the_operator() -> None:
    torch.manual_seed(0)
    layer = sn_conv(4, 4, 3)
    for _ in range(20):  # power iterations converge in training mode
        layer(torch.rand(1, 4, 8, 8))
    weight = layer.conv.weight.detach().reshape(4, -1)
    assert abs(float(torch.linalg.matrix_norm(weight, ord=2)) - 1.0) < 0.05
