"""The CALC-style network: shapes pinned by the spec, gradients, architecture checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tubeloc.errors import DataError
from tubeloc.nn.calc import (
    DESCRIPTOR_DIM,
    HOG_DIM,
    CalcAutoencoder,
    CalcEncoder,
    check_encoder_state,
)


def test_descriptor_is_1064_and_hog_3648() -> None:
    assert DESCRIPTOR_DIM == 1064 == 4 * 14 * 19
    model = CalcAutoencoder()
    x = torch.rand(2, 1, 120, 160)
    code = model.encoder(x)
    assert code.shape == (2, 1064)
    assert model(x).shape == (2, HOG_DIM) == (2, 3648)


def test_intermediate_sizes_use_ceil_mode_pooling() -> None:
    enc = CalcEncoder()
    x = torch.rand(1, 1, 120, 160)
    a = enc.pool1(torch.relu(enc.conv1(x)))
    assert a.shape[2:] == (31, 41)
    b = enc.pool2(torch.relu(enc.conv2(enc.norm1(a))))
    assert b.shape[2:] == (16, 21)
    assert enc.conv3(b).shape[1:] == (4, 14, 19)


def test_decoder_output_is_a_sigmoid() -> None:
    with torch.no_grad():
        out = CalcAutoencoder()(torch.rand(3, 1, 120, 160))
    assert float(out.min()) > 0.0 and float(out.max()) < 1.0


def test_one_backward_step_reaches_every_parameter() -> None:
    torch.manual_seed(0)
    model = CalcAutoencoder()
    loss = ((model(torch.rand(2, 1, 120, 160)) - torch.rand(2, 3648)) ** 2).sum()
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, name


def test_wrong_architecture_names_expected_and_found_shapes() -> None:
    state = {k: v.clone() for k, v in CalcEncoder().state_dict().items()}
    state["conv2.weight"] = torch.zeros(64, 64, 4, 4)
    with pytest.raises(DataError, match=r"conv2\.weight has shape \(64, 64, 4, 4\), expected"):
        check_encoder_state(state, "w.pt")
    del state["conv3.bias"]
    with pytest.raises(DataError, match=r"missing conv3\.bias"):
        check_encoder_state(state, "w.pt")


def test_lrn_matches_caffe_formula() -> None:
    """b = a / (1 + α/n Σ a²)^β over 5 neighbouring channels (Caffe's ACROSS_CHANNELS)."""
    enc = CalcEncoder()
    a = torch.rand(1, 64, 3, 3) * 40
    got = enc.norm1(a).numpy()
    x = a.numpy()
    sq = np.pad(x**2, ((0, 0), (2, 2), (0, 0), (0, 0)))
    window = sum(sq[:, i : i + 64] for i in range(5))
    want = x / (1.0 + 1e-4 / 5 * window) ** 0.75
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert np.abs(got - x).max() > 1e-3  # the normalization is not a no-op at this scale


def test_channel_lrn_equals_torch_lrn_forward_and_backward() -> None:
    """The banded-convolution LRN is torch's LocalResponseNorm, values and gradients."""
    from tubeloc.nn.calc import ChannelLRN

    torch.manual_seed(0)
    x1 = (torch.rand(2, 128, 5, 6) * 30).requires_grad_()
    x2 = x1.detach().clone().requires_grad_()
    ours = ChannelLRN(128, 5, alpha=1e-4, beta=0.75, k=1.0)
    ref = torch.nn.LocalResponseNorm(5, alpha=1e-4, beta=0.75, k=1.0)
    y1, y2 = ours(x1), ref(x2)
    torch.testing.assert_close(y1, y2, rtol=1e-5, atol=1e-6)
    w = torch.rand_like(y1)
    (y1 * w).sum().backward()
    (y2 * w).sum().backward()
    torch.testing.assert_close(x1.grad, x2.grad, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="odd"):
        ChannelLRN(8, 4)


def test_input_lcn_matches_an_opencv_reference() -> None:
    """InputLCN = clip(0.5 + 0.2 (x − m) / sqrt(v + 1e-3)) with OpenCV's Gaussian blur (σ 8)."""
    import cv2

    from tubeloc.nn.calc import InputLCN

    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160)).astype(np.uint8), (0, 0), 3)
    x = img.astype(np.float32) / 255.0
    m = cv2.GaussianBlur(x, (49, 49), 8)
    v = np.maximum(cv2.GaussianBlur(x * x, (49, 49), 8) - m * m, 0.0)
    ref = np.clip(0.5 + 0.2 * (x - m) / np.sqrt(v + 1e-3), 0.0, 1.0)
    out = InputLCN()(torch.from_numpy(x)[None, None])[0, 0].numpy()
    np.testing.assert_allclose(out, ref, atol=1e-4)
    # a global gain and offset (darker, lower contrast) changes it far less than the image
    dark = InputLCN()(torch.from_numpy(0.3 * x + 0.05)[None, None])[0, 0].numpy()
    assert np.abs(dark - out).mean() < 0.25 * np.abs(x - (0.3 * x + 0.05)).mean()


def test_lcn_encoder_has_the_same_weights_and_says_its_input(tmp_path) -> None:
    from tubeloc.nn.weights import load_encoder, save_encoder

    torch.manual_seed(0)
    plain, lcn = CalcEncoder(), CalcEncoder("lcn")
    assert plain.state_dict().keys() == lcn.state_dict().keys()
    lcn.load_state_dict(plain.state_dict())
    x = torch.rand(2, 1, 120, 160)
    assert lcn(x).shape == (2, DESCRIPTOR_DIM)
    assert not torch.allclose(lcn(x), plain(x))
    path = save_encoder(tmp_path / "e.pt", lcn, {"config": {"input_norm": "lcn"}}, False)
    back, _ = load_encoder(path)
    assert back.input_norm == "lcn"
    torch.testing.assert_close(back(x), lcn(x))
    bad = save_encoder(tmp_path / "b.pt", lcn, {"config": {"input_norm": "zca"}}, False)
    with pytest.raises(DataError, match="input_norm"):
        load_encoder(bad)
    with pytest.raises(ValueError, match="input_norm"):
        CalcEncoder("zca")
