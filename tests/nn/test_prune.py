"""conv2 channel pruning of an encoder export (tubeloc.nn.prune): exact against the masked
network, importance, and its errors."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tubeloc.errors import ConfigError, DataError
from tubeloc.nn.calc import CalcEncoder
from tubeloc.nn.export import onnx_bytes
from tubeloc.nn.prune import conv2_importance, keep_top, masked_forward, prune_conv2


def _run(model: bytes, x: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    return np.asarray(session.run(None, {"image": x})[0])


@pytest.mark.parametrize("norm", ["none", "lcn"])
def test_pruned_graph_is_the_masked_network(norm: str) -> None:
    torch.manual_seed(3)
    encoder = CalcEncoder(norm).eval()
    x = np.random.default_rng(0).random((3, 1, 120, 160), dtype=np.float32)
    model = onnx_bytes(encoder)
    keep = np.sort(np.random.default_rng(1).choice(128, size=40, replace=False))
    got = _run(prune_conv2(model, keep), x)
    want = masked_forward(encoder, x, keep)
    assert got.shape == (3, 1064)
    assert np.abs(got - want).max() < 1e-4 * max(1.0, np.abs(want).max())
    full = _run(prune_conv2(model, np.arange(128)), x)  # every channel kept: the same model
    with torch.inference_mode():
        assert np.abs(full - encoder(torch.from_numpy(x)).numpy()).max() < 1e-4


def test_a_channel_conv3_ignores_scores_zero_and_goes_first() -> None:
    torch.manual_seed(4)
    encoder = CalcEncoder().eval()
    with torch.no_grad():
        encoder.conv3.weight[:, 7] = 0.0
    x = np.random.default_rng(2).random((2, 1, 120, 160), dtype=np.float32)
    importance = conv2_importance(encoder, x)
    assert importance.shape == (128,) and importance[7] == 0.0
    live = int((importance > 0).sum())
    assert 0 < live < 128 and 7 not in keep_top(importance, live)
    assert list(keep_top(np.array([1.0, 3.0, 3.0, 2.0]), 2)) == [1, 2]  # ties: lower index


def test_bad_keep_and_foreign_models_are_one_line_errors() -> None:
    torch.manual_seed(5)
    model = onnx_bytes(CalcEncoder())
    for keep in (np.array([], np.int64), np.array([0, 0]), np.array([128]), np.array([0.5])):
        with pytest.raises(ConfigError, match="keep must be"):
            prune_conv2(model, keep)
    with pytest.raises(ConfigError, match="channels to keep"):
        keep_top(np.ones(128), 0)
    half = prune_conv2(model, np.arange(64))
    with pytest.raises(DataError, match="conv2 has 64 channels"):
        prune_conv2(half, np.arange(10))  # pruned once: not a full export any more
    with pytest.raises(DataError, match="calibration inputs"):
        conv2_importance(CalcEncoder(), np.zeros((2, 1, 60, 80), np.float32))


@pytest.mark.slow
def test_prune_aware_training_keeps_dropped_channels_at_zero_and_exports_them(
    tiny_data, tmp_path
) -> None:

    from tubeloc.cli import main
    from tubeloc.describe.calc import CalcConfig, CalcDescriptor
    from tubeloc.nn.train import TrainConfig, train
    from tubeloc.nn.weights import load_encoder

    config = TrainConfig(
        batch=4,
        epochs=2,
        val_fraction=0.25,
        checkpoint_every=2,
        lr=1e-3,
        max_steps=4,
        objective="metric",
        input_norm="lcn",
        prune_conv2=8,
    )
    first = train(tiny_data, tmp_path / "a", config)
    keep = np.asarray(first.history["conv2_keep"])
    assert len(keep) == 8 and np.all(np.diff(keep) > 0)
    encoder, meta = load_encoder(tmp_path / "a" / "encoder.pt")
    assert meta["conv2_keep"] == keep.tolist()
    drop = np.setdiff1d(np.arange(128), keep)
    w2, w3 = encoder.conv2.weight.detach().numpy(), encoder.conv3.weight.detach().numpy()
    assert np.all(w2[drop] == 0) and np.all(encoder.conv2.bias.detach().numpy()[drop] == 0)
    assert np.all(w3[:, drop] == 0)
    assert np.abs(w2[keep]).sum() > 0  # the kept channels trained (and are not all zero)
    # resumed after an interruption: the same channels, the same weights
    with pytest.raises(RuntimeError):
        train(tiny_data, tmp_path / "b", config, callback=_stop_at(3))
    second = train(tiny_data, tmp_path / "b", config, resume=True)
    assert second.history["conv2_keep"] == keep.tolist()
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # export takes the trained channels (no calibration needed) and is the same function
    out = tmp_path / "k8.onnx"
    argv = ["train", "export", str(tmp_path / "a" / "encoder.pt"), "--out", str(out)]
    assert main([*argv, "--prune-conv2", "8"]) == 0
    x = np.random.default_rng(0).random((2, 1, 120, 160), dtype=np.float32)
    with torch.inference_mode():
        want = encoder(torch.from_numpy(x)).numpy()
    assert np.abs(_run(out.read_bytes(), x) - want).max() < 1e-4 * max(1.0, np.abs(want).max())
    assert main([*argv, "--prune-conv2", "9", "--overwrite"]) == 2  # not the trained K
    # the plug-in runs a user's prune-aware .pt as the pruned graph: same descriptors
    frame = (x[0, 0] * 255).astype(np.uint8)
    desc = CalcDescriptor(CalcConfig(weights=str(tmp_path / "a" / "encoder.pt")))
    ref = CalcDescriptor(CalcConfig(weights=str(tmp_path / "a" / "encoder.pt"), backend="torch"))
    assert np.abs(desc.describe(frame) - ref.describe(frame)).max() < 1e-4
    with pytest.raises(ConfigError, match="prune_conv2"):
        TrainConfig(prune_conv2=129)


def _stop_at(step_at: int):
    def callback(step: int, loss: float) -> None:
        if step == step_at:
            raise RuntimeError("interrupted")

    return callback
