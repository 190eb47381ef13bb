"""ONNX export of the encoder: parity with torch, dynamic batch, the export CLI path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from tubeloc.nn.calc import CalcEncoder
from tubeloc.nn.export import export_onnx, parity


def test_onnx_matches_torch(tmp_path: Path) -> None:
    torch.manual_seed(1)
    encoder = CalcEncoder()
    path = export_onnx(encoder, tmp_path / "enc.onnx")
    assert parity(encoder, path, n=3) < 1e-4
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((5, 1, 120, 160), dtype=np.float32)
    assert session.run(None, {"image": x})[0].shape == (5, 1064)  # dynamic batch


def test_export_refuses_to_overwrite(tmp_path: Path) -> None:
    from tubeloc.errors import OutputExistsError

    target = tmp_path / "enc.onnx"
    target.write_bytes(b"user file")
    with pytest.raises(OutputExistsError):
        export_onnx(CalcEncoder(), target)
    assert target.read_bytes() == b"user file"


def _calibration(n: int = 6) -> np.ndarray:
    """Smooth seeded images (a natural-ish range of activations), ``(n, 1, 120, 160)``."""
    import cv2

    rng = np.random.default_rng(5)
    out = np.empty((n, 1, 120, 160), np.float32)
    for k in range(n):
        noise = rng.integers(0, 256, (120, 160), dtype=np.uint8)
        out[k, 0] = cv2.GaussianBlur(noise, (7, 7), 2).astype(np.float32) / 255.0
    return out


def test_int8_quantization_stays_close_and_is_really_int8(tmp_path: Path) -> None:
    import onnx

    from tubeloc.nn.export import agreement, onnx_bytes, quantize_int8

    torch.manual_seed(2)
    encoder = CalcEncoder()
    fp32 = onnx_bytes(encoder)
    inputs = _calibration()
    path = quantize_int8(fp32, inputs, tmp_path / "int8.onnx")
    ops = [n.op_type for n in onnx.load(str(path)).graph.node]
    assert ops.count("QLinearConv") == 3  # conv1-3; the LRN's band convolutions stay float
    assert ops.count("Conv") == 2
    assert agreement(fp32, path, _calibration(3)) > 0.99
    with pytest.raises(Exception, match="exists"):
        quantize_int8(fp32, inputs, path)  # never overwrites without being told


def test_int8_refuses_bad_inputs_and_foreign_models(tmp_path: Path) -> None:
    from tubeloc.errors import DataError
    from tubeloc.nn.export import onnx_bytes, quantize_int8

    fp32 = onnx_bytes(CalcEncoder())
    with pytest.raises(DataError, match="calibration inputs"):
        quantize_int8(fp32, np.zeros((2, 1, 60, 80), np.float32), tmp_path / "a.onnx")
    conv = torch.nn.Conv2d(1, 2, 3)
    other = tmp_path / "other.onnx"
    torch.onnx.export(conv, (torch.zeros(1, 1, 120, 160),), str(other), dynamo=False)
    with pytest.raises(DataError, match="not a CALC encoder"):
        quantize_int8(other, _calibration(2), tmp_path / "b.onnx")
    assert not (tmp_path / "a.onnx").exists() and not (tmp_path / "b.onnx").exists()


def test_subnormal_weights_are_zeroed_on_save_and_load(tmp_path: Path) -> None:
    """Subnormal weights make CPU inference 20-30x slower; files never carry them."""
    from tubeloc.nn.weights import load_encoder, save_encoder

    torch.manual_seed(4)
    encoder = CalcEncoder()
    with torch.no_grad():
        encoder.conv2.weight[0, 0, 0, 0] = 1e-40  # subnormal in float32
        encoder.conv2.weight[0, 0, 0, 1] = 2e-38  # normal: kept
    before = encoder.conv2.weight.detach().clone()
    path = save_encoder(tmp_path / "enc.pt", encoder, {}, overwrite=False)
    loaded, _ = load_encoder(path)
    w = loaded.conv2.weight.detach()
    assert w[0, 0, 0, 0] == 0 and w[0, 0, 0, 1] == before[0, 0, 0, 1]
    assert torch.equal(w.flatten()[2:], before.flatten()[2:])
    assert encoder.conv2.weight[0, 0, 0, 0] != 0  # the caller's model is left alone
    raw = {"conv2.weight": torch.full((2,), 1e-40)}
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["conv2.weight"][0, 0, 0, 0] = raw["conv2.weight"][0]
    torch.save(payload, tmp_path / "raw.pt")  # a file written by something else
    assert load_encoder(tmp_path / "raw.pt")[0].conv2.weight[0, 0, 0, 0] == 0


def test_onnx_of_an_lcn_encoder_matches_torch(tmp_path: Path) -> None:
    torch.manual_seed(2)
    encoder = CalcEncoder("lcn")
    path = export_onnx(encoder, tmp_path / "lcn.onnx")
    assert parity(encoder, path, n=3) < 1e-4
