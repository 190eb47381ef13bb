"""Gated MDFB generator (spec inpaint.md §3): variants, aux branch, CA known answer."""

from __future__ import annotations

import pytest
import torch

from tubeloc.inpaint.nets import MDFBConfig, MDFBGenerator, count_parameters
from tubeloc.inpaint.nets.mdfb import MDFB, contextual_attention

from .conftest import assert_all_grads

VARIANTS = [
    {},
    {"variant": "sd"},
    {"variant": "sdfb"},
    {"concat_aux": True},
    {"ca_downsample": 2},
    {"rates": (1, 2, 4, 6, 8, 10)},
]


@pytest.mark.parametrize(
    "overrides", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "mdfb"
)
def test_forward_backward_every_parameter(batch: tuple, overrides: dict) -> None:
    image, mask = batch
    net = MDFBGenerator(MDFBConfig(width=0.125, **overrides)).train()
    out = net(image, mask)
    assert out["out"].shape == image.shape
    assert out["aux"].shape == (2, 64, 8, 8)  # 512·w channels at H/8
    loss = (out["out"] - image).abs().mean() + out["aux"].mean()
    loss.backward()
    assert_all_grads(net)


def test_aux_branch_is_training_only_by_default(batch: tuple) -> None:
    image, mask = batch
    net = MDFBGenerator(MDFBConfig(width=0.125)).eval()
    with torch.no_grad():
        assert net(image, mask)["aux"] is None
        done = net.inpaint(image, mask)
    valid = mask.expand_as(image) == 0
    assert torch.equal(done[valid], image[valid])
    # removing the branch does not change the test-time output
    stripped = MDFBGenerator(MDFBConfig(width=0.125, aux=False)).eval()
    state = {k: v for k, v in net.state_dict().items() if not k.startswith("aux_branch")}
    stripped.load_state_dict(state)
    with torch.no_grad():
        assert torch.equal(stripped.inpaint(image, mask), done)


def test_sd_variant_has_fewer_parameters_than_mdfb() -> None:
    sd = MDFBGenerator(MDFBConfig(width=0.25, variant="sd", aux=False))
    mdfb = MDFBGenerator(MDFBConfig(width=0.25, aux=False))
    assert count_parameters(sd) < count_parameters(mdfb)


def test_mdfb_block_rates_and_residual() -> None:
    block = MDFB(8, (1, 2, 3, 4, 6, 8))
    assert [b.conv.conv.dilation[0] for b in block.branches] == [1, 2, 3, 4, 6, 8]
    assert len(block.fusions) == 5
    with torch.no_grad():
        block.residue.conv.weight.zero_()
        block.residue.conv.bias.zero_()
    x = torch.rand(1, 8, 12, 12)
    assert torch.equal(block(x), x)


def test_contextual_attention_copies_known_patches() -> None:
    # known region holds one constant feature vector; the hole must be rebuilt from it
    features = torch.zeros(1, 3, 10, 10)
    features[:, :, :, :] = torch.tensor([0.2, 0.5, 0.9]).view(1, 3, 1, 1)
    mask = torch.zeros(1, 1, 10, 10)
    mask[:, :, 3:7, 3:7] = 1.0
    corrupted = features * (1 - mask) + mask * 7.0  # garbage in the hole
    filled = contextual_attention(corrupted, mask)
    assert torch.allclose(filled, features, atol=1e-5)


def test_contextual_attention_prefers_similar_patches() -> None:
    # left half value 1, right half value 3 (feature channel 0), channel 1 constant; a hole
    # inside the right half is filled mostly from the right half
    features = torch.ones(1, 2, 12, 12)
    features[:, 0, :, 6:] = 3.0
    mask = torch.zeros(1, 1, 12, 12)
    mask[:, :, 5:7, 9:11] = 1.0
    filled = contextual_attention(features, mask, softmax_scale=50.0)
    assert float(filled[0, 0, 5:7, 9:11].mean()) > 2.5


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="six rates"):
        MDFBConfig(rates=(1, 2, 3))
    with pytest.raises(ValueError, match="concat_aux"):
        MDFBConfig(aux=False, concat_aux=True)
