"""Inpainting losses (spec inpaint.md eq. 4.1-4.7, 4.11-4.14): known answers on tiny tensors."""

from __future__ import annotations

import pytest
import torch

from tubeloc.inpaint import losses


def test_masked_l1_weights_hole_and_valid() -> None:
    prediction = torch.zeros(1, 1, 2, 2)
    target = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]])
    mask = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])
    # hole error 1 (one pixel), valid errors 2 + 3 + 4 = 9; both means over 4 elements
    value = losses.masked_l1(prediction, target, mask, hole_weight=5.0, valid_weight=1.2)
    assert float(value) == pytest.approx(5.0 * 1 / 4 + 1.2 * 9 / 4)


def test_masked_l1_resizes_the_mask_for_low_resolution_pairs() -> None:
    mask = torch.zeros(1, 1, 8, 8)
    mask[..., :4, :4] = 1.0
    value = losses.masked_l1(torch.ones(1, 3, 2, 2), torch.zeros(1, 3, 2, 2), mask, 5.0, 1.0)
    assert float(value) == pytest.approx(5.0 * 0.25 + 1.0 * 0.75)


def test_hinge_known_answers() -> None:
    real = [torch.tensor([2.0, 0.0]), torch.tensor([0.5])]
    fake = [torch.tensor([-2.0, 0.0]), torch.tensor([1.0])]
    # D: mean(relu(1 - real)) + mean(relu(1 + fake)) per discriminator
    expected = (0.0 + 1.0) / 2 + (0.0 + 1.0) / 2 + 0.5 + 2.0
    assert float(losses.hinge_d(real, fake)) == pytest.approx(expected)
    assert float(losses.hinge_g(fake)) == pytest.approx(1.0 - 1.0)  # -(mean(-2, 0)) - mean(1)


def test_gram_and_style_known_answers() -> None:
    features = torch.tensor([[[[1.0, 2.0]], [[0.0, 1.0]]]])  # (1, C=2, H=1, W=2)
    gram = losses.gram(features)
    expected = torch.tensor([[[5.0, 2.0], [2.0, 1.0]]]) / (2 * 1 * 2)
    assert torch.allclose(gram, expected)
    style = losses.style_loss({"a": features}, {"a": torch.zeros_like(features)})
    assert float(style) == pytest.approx(float(expected.abs().mean()))
    assert float(losses.style_loss({"a": features}, {"a": features})) == 0.0


def test_perceptual_known_answer() -> None:
    a = {"x": torch.ones(1, 2, 2, 2), "y": torch.zeros(1, 1, 4, 4)}
    b = {"x": torch.zeros(1, 2, 2, 2), "y": torch.full((1, 1, 4, 4), 0.5)}
    assert float(losses.perceptual_loss(a, b)) == pytest.approx(1.0 + 0.5)


def test_tv_known_answer() -> None:
    image = torch.tensor([[[[0.0, 1.0], [0.0, 1.0]]]])
    assert float(losses.tv_loss(image)) == pytest.approx(1.0)  # dx mean 1, dy mean 0
    assert float(losses.tv_loss(torch.ones(1, 3, 5, 5))) == 0.0


@pytest.mark.parametrize("form", ["cumulative", "sorted"])
@pytest.mark.parametrize("normalize", [False, True])
def test_pdl_is_zero_for_equal_inputs(form: str, normalize: bool) -> None:
    a = torch.rand(2, 3, 4, 4, generator=torch.Generator().manual_seed(0))
    assert float(losses.projected_distribution_loss(a, a.clone(), form, normalize)) == 0.0


def test_pdl_known_answers() -> None:
    a = torch.tensor([[[[1.0, 0.0, 0.0]]]])  # one channel, HW = 3
    b = torch.tensor([[[[0.0, 0.0, 1.0]]]])
    # cumulative: A = [1, 1, 1], B = [0, 0, 1] → |1| + |1| + 0 = 2
    assert float(losses.projected_distribution_loss(a, b, "cumulative")) == pytest.approx(2.0)
    assert float(losses.projected_distribution_loss(a, b, "cumulative", True)) == pytest.approx(
        2 / 3
    )
    # sorted: both sort to [0, 0, 1] → the value distributions are equal
    assert float(losses.projected_distribution_loss(a, b, "sorted")) == 0.0
    c = torch.tensor([[[[2.0, 0.0, 0.0]]]])
    assert float(losses.projected_distribution_loss(a, c, "sorted")) == pytest.approx(1 / 3)


def test_pdl_sums_channels_and_averages_batch() -> None:
    a = torch.zeros(2, 2, 1, 2)
    b = torch.zeros(2, 2, 1, 2)
    b[0, :, 0, 0] = 1.0  # sample 0, both channels: cumulative diffs [1, 1] → 2 per channel
    assert float(losses.projected_distribution_loss(a, b)) == pytest.approx((2 * 2 + 0) / 2)


def test_pdl_rejects_shape_mismatch_and_bad_form() -> None:
    with pytest.raises(ValueError, match="equal shapes"):
        losses.projected_distribution_loss(torch.zeros(1, 1, 2, 2), torch.zeros(1, 2, 2, 2))
    with pytest.raises(ValueError, match="form"):
        losses.projected_distribution_loss(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), "x")  # type: ignore[arg-type]


def test_default_weights_are_the_source_values() -> None:
    from tubeloc.inpaint.generators import GENERATORS

    d = GENERATORS.entry("deepgin").cls.loss_weights()
    assert (d.hole, d.adv, d.perceptual, d.style, d.tv) == (5.0, 0.001, 0.05, 80.0, 0.1)
    m = GENERATORS.entry("mdfb").cls.loss_weights()
    assert (m.hole, m.valid, m.adv, m.pd_aux, m.pd_main, m.tv) == (
        1.0,
        1.2,
        0.005,
        0.01,
        0.005,
        0.1,
    )
