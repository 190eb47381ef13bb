"""DeepGIN generators (spec inpaint.md §2): variants, gradients, composite, parameter counts."""

from __future__ import annotations

import pytest
import torch

from tubeloc.inpaint.nets import DeepGIN, DeepGINConfig, count_parameters
from tubeloc.inpaint.nets.deepgin import ResBlock

from .conftest import assert_all_grads, wake_attention

VARIANTS = [
    {},  # SPD + MSSA + BP (the full model)
    {"block": "standard"},
    {"block": "dilated"},
    {"attention": "none"},
    {"attention": "sa"},
    {"back_projection": False},
    {"coarse_only": True},
    {"block": "standard", "attention": "none", "back_projection": False},
]


@pytest.mark.parametrize(
    "overrides", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "full"
)
def test_forward_backward_every_parameter(batch: tuple, overrides: dict) -> None:
    image, mask = batch
    net = DeepGIN(DeepGINConfig(ngf=8, **overrides))
    wake_attention(net)
    out = net(image, mask)
    assert out["coarse"].shape == image.shape
    assert out["completed"].shape == image.shape
    if overrides.get("coarse_only") or overrides.get("back_projection") is False:
        assert out["lr"] is None
    else:
        assert out["lr"].shape == (2, 3, 16, 16)
    loss = (out["out"] - image).abs().mean() + out["coarse"].abs().mean()
    if out["lr"] is not None:
        loss = loss + out["lr"].abs().mean()
    loss.backward()
    assert_all_grads(net)


def test_composite_equals_input_outside_the_mask(batch: tuple) -> None:
    image, mask = batch
    net = DeepGIN(DeepGINConfig(ngf=8)).eval()
    with torch.no_grad():
        done = net.inpaint(image, mask)
        completed = net(image, mask)["completed"]
    valid = mask.expand_as(image) == 0
    assert torch.equal(done[valid], image[valid])
    assert torch.equal(completed[valid], image[valid])
    assert float(done.min()) >= 0.0 and float(done.max()) <= 1.0


def test_hole_content_is_not_read(batch: tuple) -> None:
    # whatever is under the hole must not change the output (I_in has the hole zeroed)
    image, mask = batch
    net = DeepGIN(DeepGINConfig(ngf=8)).eval()
    noisy = image + mask * torch.rand_like(image)
    with torch.no_grad():
        assert torch.equal(net.inpaint(noisy, mask), net.inpaint(image, mask))


def test_spd_block_costs_no_more_than_a_plain_block() -> None:
    spd = ResBlock(64, "spd", (1, 2, 3, 4, 5, 6, 8, 10))
    plain = ResBlock(64, "standard", ())
    assert count_parameters(spd) <= count_parameters(plain) + 64 * 8
    with pytest.raises(ValueError, match="divisible"):
        ResBlock(60, "spd", (1, 2, 3, 4, 5, 6, 8, 10))


@pytest.mark.parametrize(("coarse_only", "published"), [(False, 42.9e6), (True, 8.2e6)])
def test_parameter_count_matches_the_source(coarse_only: bool, published: float) -> None:
    with torch.device("meta"):
        net = DeepGIN(DeepGINConfig(ngf=64, coarse_only=coarse_only))
    count = count_parameters(net)
    assert abs(count - published) / published < 0.03, count


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="ngf"):
        DeepGINConfig(ngf=12)
    with pytest.raises(ValueError, match="block"):
        DeepGIN(DeepGINConfig(ngf=8, block="bogus"))  # type: ignore[arg-type]
