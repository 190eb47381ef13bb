"""ONNX export of the encoder: parity with torch, dynamic batch, the export CLI path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
ort = pytest.importorskip("onnxruntime")

from tubeloc.nn.calc import CalcEncoder  # noqa: E402
from tubeloc.nn.export import export_onnx, parity  # noqa: E402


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
