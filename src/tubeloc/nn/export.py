"""ONNX export of the encoder and a parity check against torch (``deep.md`` §1, issue item 4).

The graph takes ``image: (n, 1, 120, 160) float32`` in [0, 1] (dynamic batch) and returns
``descriptor: (n, 1064) float32`` (not normalized). Exported with the TorchScript-based exporter
(``dynamo=False``: no ``onnxscript`` needed), opset 17.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["export_onnx", "onnx_bytes", "parity"]

OPSET = 17


def onnx_bytes(encoder: Any) -> bytes:
    """The encoder as a serialized ONNX model."""
    import torch

    encoder = encoder.eval().cpu()
    example = torch.zeros(1, 1, 120, 160)
    buffer = io.BytesIO()
    with warnings.catch_warnings():  # the exporter's notes on constant folding, not ours
        warnings.simplefilter("ignore")
        torch.onnx.export(
            encoder,
            (example,),
            buffer,  # type: ignore[arg-type]
            input_names=["image"],
            output_names=["descriptor"],
            dynamic_axes={"image": {0: "n"}, "descriptor": {0: "n"}},
            opset_version=OPSET,
            dynamo=False,
        )
    return buffer.getvalue()


def export_onnx(encoder: Any, path: str | Path, overwrite: bool = False) -> Path:
    """Write the encoder as ONNX atomically; returns the path."""
    from tubeloc.fsutil import write_bytes

    return write_bytes(path, onnx_bytes(encoder), overwrite=overwrite)


def parity(encoder: Any, model: str | Path | bytes, n: int = 4, seed: int = 0) -> float:
    """Largest absolute difference between torch and ONNX Runtime on random inputs.

    Args:
        encoder: the torch encoder.
        model: ONNX file path or bytes.
        n: batch size of the check.
        seed: input seed.

    Returns:
        ``max |torch − onnxruntime|`` over ``(n, 1064)`` outputs.
    """
    import onnxruntime as ort
    import torch

    x = np.random.default_rng(seed).random((n, 1, 120, 160), dtype=np.float32)
    with torch.inference_mode():
        expected = encoder.eval()(torch.from_numpy(x)).numpy()
    source = model if isinstance(model, bytes) else str(model)
    session = ort.InferenceSession(source, providers=["CPUExecutionProvider"])
    got = session.run(None, {session.get_inputs()[0].name: x})[0]
    return float(np.abs(expected - got).max())
