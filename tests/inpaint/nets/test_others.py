"""Autoencoder EN/DE and discriminators (spec inpaint.md §2-§3)."""

from __future__ import annotations

import torch

from tubeloc.inpaint.nets import (
    Autoencoder,
    AutoencoderConfig,
    DeepGINDiscriminator,
    DiscriminatorConfig,
    SNPatchGAN,
)
from tubeloc.inpaint.nets.autoencoder import layer_names

from .conftest import assert_all_grads


def test_autoencoder_shapes_names_and_gradients(batch: tuple) -> None:
    image, _ = batch
    net = Autoencoder(AutoencoderConfig(width=0.125))
    code = net.encoder(image)
    assert code.shape == (2, 64, 8, 8)  # 512·w × H/8: the F_a target shape
    assert net(image).shape == image.shape
    taps = net.encoder.taps(image, ("relu1_1", "relu4_2"))
    assert taps["relu1_1"].shape == (2, 8, 64, 64) and taps["relu4_2"].shape == (2, 64, 8, 8)
    assert float(taps["relu4_2"].detach().min()) >= 0.0
    (net(image) - image).abs().mean().backward()
    assert_all_grads(net)
    assert layer_names()[:3] == ["relu1_1", "relu1_2", "relu2_1"] and layer_names()[-1] == "relu4_3"


def test_deepgin_discriminators(batch: tuple) -> None:
    image, mask = batch
    disc = DeepGINDiscriminator(DiscriminatorConfig(ndf=8))
    scores = disc(image * (1 - mask), image)
    assert [tuple(s.shape) for s in scores] == [(2, 1, 16, 16), (2, 1, 8, 8)]  # H/4 at 64, 32
    sum(s.mean() for s in scores).backward()
    assert_all_grads(disc)


def test_sn_patchgan(batch: tuple) -> None:
    image, _ = batch
    disc = SNPatchGAN(DiscriminatorConfig(ndf=8))
    scores = disc(image)
    assert tuple(scores[0].shape) == (2, 1, 4, 4)  # H/16 (16 × 16 for a 256 input)
    scores[0].mean().backward()
    assert_all_grads(disc)
    with torch.no_grad():
        assert tuple(disc(torch.rand(1, 3, 256, 256))[0].shape) == (1, 1, 16, 16)
