"""``load_inpainter``: the contract with tubeloc.inpaint (shapes, dtype, valid pixels exact),
checkpoints that rebuild their architecture, and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tubeloc.errors import ConfigError, DataError
from tubeloc.inpaint.deep import (
    build,
    checkpoint_dict,
    load_inpainter,
    shipped_weights,
)

TINY = {"deepgin": {"ngf": 8}, "mdfb": {"width": 0.125}}


def _save(tmp_path: Path, model: str, config: dict, name: str = "w.pt") -> Path:
    torch.manual_seed(0)
    net = build(model, config)
    path = tmp_path / name
    torch.save(checkpoint_dict(model, net, {"train_size": 64}), path)
    return path


@pytest.mark.parametrize("model", ["deepgin", "mdfb"])
def test_contract(tmp_path: Path, rng: np.random.Generator, model: str) -> None:
    inpainter = load_inpainter(model, _save(tmp_path, model, TINY[model]))
    assert inpainter.name == model and inpainter.native_size == 64
    assert inpainter.multiple == (16 if model == "deepgin" else 8)
    images = rng.random((2, 48, 64, 3), dtype=np.float32)
    masks = np.zeros((2, 48, 64), dtype=bool)
    masks[0, 10:30, 5:40] = True
    masks[1, :, 50:] = True
    out = inpainter(images, masks)
    assert out.shape == images.shape and out.dtype == np.float32
    assert np.array_equal(out[~masks], images[~masks])  # valid pixels bit-identical
    assert not np.array_equal(out[masks], images[masks])
    assert out.min() >= 0.0 and out.max() <= 1.0


def test_contract_rejects_bad_inputs(tmp_path: Path) -> None:
    inpainter = load_inpainter("deepgin", _save(tmp_path, "deepgin", TINY["deepgin"]))
    images = np.zeros((1, 32, 32, 3), np.float32)
    with pytest.raises(ValueError, match="bool"):
        inpainter(images, np.zeros((1, 32, 32), np.uint8))
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        inpainter(images, np.zeros((1, 32, 16), bool))
    with pytest.raises(ValueError, match="multiples of 16"):
        inpainter(np.zeros((1, 40, 32, 3), np.float32), np.zeros((1, 40, 32), bool))


def test_checkpoint_rebuilds_its_architecture(tmp_path: Path) -> None:
    path = _save(tmp_path, "deepgin", {"ngf": 8, "attention": "sa", "back_projection": False})
    inpainter = load_inpainter("deepgin", path)
    assert inpainter.network.config.attention == "sa"
    assert inpainter.network.config.back_projection is False


def test_wrong_architecture_is_a_clear_error(tmp_path: Path) -> None:
    path = _save(tmp_path, "deepgin", {"ngf": 8})
    data = torch.load(path, weights_only=True)
    data["config"]["ngf"] = 16  # weights of ngf 8 under an ngf-16 architecture
    torch.save(data, path)
    with pytest.raises(DataError, match=r"expected shape \(8, 4, 7, 7\), found \(4, 4, 7, 7\)"):
        load_inpainter("deepgin", path)
    with pytest.raises(DataError, match="hold a 'mdfb' model, expected 'deepgin'"):
        load_inpainter("deepgin", _save(tmp_path, "mdfb", TINY["mdfb"], "m.pt"))
    data = torch.load(_save(tmp_path, "mdfb", TINY["mdfb"], "m2.pt"), weights_only=True)
    del data["state_dict"]["decoder.0.conv.conv.weight"]
    torch.save(data, tmp_path / "m2.pt")
    with pytest.raises(DataError, match="1 missing keys"):
        load_inpainter("mdfb", tmp_path / "m2.pt")


def test_missing_and_foreign_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not found"):
        load_inpainter("mdfb", tmp_path / "nope.pt")
    torch.save({"some": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(DataError, match="not a tubeloc inpainting checkpoint"):
        load_inpainter("mdfb", tmp_path / "foreign.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(DataError, match="unreadable"):
        load_inpainter("mdfb", tmp_path / "text.pt")
    with pytest.raises(ConfigError, match="unknown deep inpainter"):
        load_inpainter("lama")


@pytest.mark.parametrize("model", ["deepgin", "mdfb"])
def test_shipped_weights(rng: np.random.Generator, model: str) -> None:
    path = shipped_weights(model)
    assert path.is_file(), f"{path.name} is shipped in src/tubeloc/weights"
    inpainter = load_inpainter(model)
    assert path.stat().st_size < 20 * 2**20
    images = rng.random((1, 64, 64, 3), dtype=np.float32)
    masks = np.zeros((1, 64, 64), dtype=bool)
    masks[0, 20:40, 20:40] = True
    out = inpainter(images, masks)
    assert np.array_equal(out[~masks], images[~masks])


_PROPERTY_NET: dict = {}


@settings(max_examples=6, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    model=st.sampled_from(["deepgin", "mdfb"]),
    ratio=st.floats(0.0, 1.0),
)
def test_valid_pixels_are_returned_exactly(seed: int, model: str, ratio: float) -> None:
    # property: for any image and any mask (even empty or full), valid pixels are the input's
    if model not in _PROPERTY_NET:
        torch.manual_seed(0)
        net = build(model, TINY[model]).eval()
        from tubeloc.inpaint.deep import DeepInpainter

        _PROPERTY_NET[model] = DeepInpainter(model, net, 32, "property test")
    inpainter = _PROPERTY_NET[model]
    rng = np.random.default_rng(seed)
    images = rng.random((1, 32, 32, 3), dtype=np.float32)
    masks = rng.random((1, 32, 32)) < ratio
    out = inpainter(images, masks)
    assert np.array_equal(out[~masks], images[~masks])
    assert np.isfinite(out).all()
