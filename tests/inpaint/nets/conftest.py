"""Fixtures of the network tests: tiny fixed-seed image/mask batches (64 × 64)."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.fixture
def batch() -> tuple:
    """(image (2, 3, 64, 64) in [0, 1], mask (2, 1, 64, 64) with a rectangle hole)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    image = torch.from_numpy(rng.random((2, 3, 64, 64), dtype=np.float32))
    mask = torch.zeros(2, 1, 64, 64)
    mask[:, :, 16:40, 20:48] = 1.0
    return image, mask


def wake_attention(module: torch.nn.Module) -> None:
    """Give the zero-initialized non-local output convs small weights.

    At initialization the output conv is zero, so θ, φ, g receive exactly zero gradient on the
    first step (by design: the block starts as the identity); the gradient test needs them live.
    """
    from tubeloc.inpaint.nets.layers import NonLocalBlock

    generator = torch.Generator().manual_seed(1)
    for m in module.modules():
        if isinstance(m, NonLocalBlock):
            with torch.no_grad():
                m.out.weight.copy_(0.1 * torch.randn(m.out.weight.shape, generator=generator))


def assert_all_grads(module: torch.nn.Module) -> None:
    """Every trainable parameter received a finite, not-all-zero gradient."""
    missing = [n for n, p in module.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing, f"no gradient for {missing[:5]}"
    zero = [n for n, p in module.named_parameters() if p.grad is not None and not p.grad.any()]
    assert not zero, f"all-zero gradient for {zero[:5]}"
    bad = [
        n
        for n, p in module.named_parameters()
        if p.grad is not None and not p.grad.isfinite().all()
    ]
    assert not bad, f"non-finite gradient for {bad[:5]}"
