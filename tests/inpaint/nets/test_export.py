"""ONNX export of both generators' test-time graphs, parity with torch (spec inpaint.md §2-§3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tubeloc.errors import ConfigError, OutputExistsError
from tubeloc.inpaint.deep import build, checkpoint_dict
from tubeloc.inpaint.export import export_onnx, run_onnx


@pytest.mark.slow
@pytest.mark.parametrize(("model", "config"), [("deepgin", {"ngf": 8}), ("mdfb", {"width": 0.125})])
def test_onnx_parity(tmp_path: Path, model: str, config: dict) -> None:
    torch.manual_seed(0)
    net = build(model, config)
    weights = tmp_path / "w.pt"
    torch.save(checkpoint_dict(model, net), weights)
    result = export_onnx(model, weights, tmp_path / "g.onnx", size=32)
    assert result["max_abs_diff"] < 1e-4
    # dynamic axes: another batch and size than the export example
    rng = np.random.default_rng(0)
    image = rng.random((2, 3, 48, 64), dtype=np.float32)
    mask = np.zeros((2, 1, 48, 64), dtype=np.float32)
    mask[:, :, 8:30, 10:50] = 1.0
    got = run_onnx(tmp_path / "g.onnx", image, mask)
    net.eval()
    with torch.no_grad():
        expected = net.inpaint(torch.from_numpy(image), torch.from_numpy(mask)).numpy()
    assert np.abs(got - expected).max() < 1e-4
    assert np.array_equal(got[mask.repeat(3, 1) == 0], image[mask.repeat(3, 1) == 0])
    with pytest.raises(OutputExistsError):
        export_onnx(model, weights, tmp_path / "g.onnx", size=32)
    with pytest.raises(ConfigError, match="multiple"):
        export_onnx(model, weights, tmp_path / "h.onnx", size=20)
