"""Pluggable feature extractors (spec inpaint.md §4): VGG from a user file, the autoencoder EN."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint import features
from tubeloc.inpaint.deep import build, checkpoint_dict


def _torchvision_style_state(arch: str) -> dict:
    layers, _, conv_indices = features._vgg_layers(arch)
    state = {}
    for i in conv_indices:
        state[f"features.{i}.weight"] = torch.randn_like(layers[i].weight) * 0.01
        state[f"features.{i}.bias"] = torch.zeros_like(layers[i].bias)
    state["classifier.0.weight"] = torch.zeros(2, 2)  # ignored
    return state


def test_vgg16_from_a_state_dict_file(tmp_path: Path) -> None:
    state = _torchvision_style_state("vgg16")
    path = tmp_path / "vgg16.pth"
    torch.save(state, path)
    extractor = features.make_extractor("vgg16", path)
    out = extractor(torch.rand(1, 3, 32, 32), ("relu1_1", "relu4_2"))
    assert out["relu1_1"].shape == (1, 64, 32, 32) and out["relu4_2"].shape == (1, 512, 4, 4)
    assert torch.equal(extractor.layers[0].weight, state["features.0.weight"])
    assert "vgg16" in extractor.description
    assert not any(p.requires_grad for p in extractor.parameters())


def test_vgg_refuses_without_a_file_and_on_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs a weights file"):
        features.make_extractor("vgg19", None)
    with pytest.raises(DataError, match="not found"):
        features.make_extractor("vgg19", tmp_path / "missing.pth")
    state = _torchvision_style_state("vgg16")
    torch.save(state, tmp_path / "vgg16.pth")
    with pytest.raises(DataError, match="missing"):  # a VGG-16 file is not a VGG-19
        features.make_extractor("vgg19", tmp_path / "vgg16.pth")
    state["features.0.weight"] = torch.zeros(32, 3, 3, 3)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(DataError, match="expected"):
        features.make_extractor("vgg16", tmp_path / "bad.pth")
    with pytest.raises(ConfigError, match="unknown feature extractor"):
        features.make_extractor("alexnet")


def test_autoencoder_extractor(tmp_path: Path) -> None:
    net = build("autoencoder", {"width": 0.0625})
    path = tmp_path / "ae.pt"
    torch.save(checkpoint_dict("autoencoder", net), path)
    extractor = features.make_extractor("autoencoder", path)
    out = extractor(torch.rand(1, 3, 16, 16), ("relu2_1",))
    assert out["relu2_1"].shape == (1, 8, 8, 8)
    assert "stand-in" in extractor.description
    with pytest.raises(ConfigError, match="relu5_1"):
        extractor(torch.rand(1, 3, 16, 16), ("relu5_1",))
