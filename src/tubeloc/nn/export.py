"""ONNX export of the encoder and a parity check against torch (``deep.md`` §1, issue item 4).

The graph takes ``image: (n, 1, 120, 160) float32`` in [0, 1] (dynamic batch) and returns
``descriptor: (n, 1064) float32`` (not normalized). Exported with the TorchScript-based exporter
(``dynamo=False``: no ``onnxscript`` needed), opset 17.

:func:`quantize_int8` turns such an export into a static int8 model (ONNX Runtime's
``QLinearConv`` for the three encoder convolutions, activation ranges calibrated on real frames
of the *training* side), the ``calc.precision = "int8"`` inference path; :func:`agreement`
says how close it stays to the float model.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "agreement",
    "calibration_inputs",
    "export_onnx",
    "onnx_bytes",
    "parity",
    "quantize_int8",
]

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


def calibration_inputs(specs: list[str], n: int = 64) -> np.ndarray:
    """Up to ``n`` encoder inputs ``(n, 1, 120, 160) float32`` spread over training sources.

    Args:
        specs: training-data specs as ``tubeloc train descriptor --data`` takes them (folders,
            manifests with ranges, ``synth:PRESET``); use the training side, never the test
            places.
        n: how many frames (evenly spaced over all loaded images).
    """
    import cv2

    from tubeloc.nn.calc import INPUT_SIZE
    from tubeloc.nn.data import load_sources

    images = load_sources(list(specs)).images
    pick = np.unique(np.linspace(0, len(images) - 1, num=min(n, len(images))).round().astype(int))
    out = np.empty((len(pick), 1, INPUT_SIZE[1], INPUT_SIZE[0]), np.float32)
    for k, i in enumerate(pick):
        small = cv2.resize(images[i], INPUT_SIZE, interpolation=cv2.INTER_AREA)
        out[k, 0] = small.astype(np.float32) / 255.0
    return out


def quantize_int8(
    model: str | Path | bytes, inputs: np.ndarray, path: str | Path, overwrite: bool = False
) -> Path:
    """Static int8 quantization of an encoder export; written atomically, returns the path.

    Our choices (not in the source, which runs float CALC): ONNX Runtime's QOperator format
    (``QLinearConv``), uint8 activations and int8 per-tensor weights, MinMax calibration on
    ``inputs``, only the three learned convolutions quantized (the LRN stays float). Measured on
    this project's machine (AVX-512 VNNI, one quiet core): 2.66 vs. 3.70 ms per streamed frame
    (0.72x), descriptors within cosine 0.9997 of the float ones on the calibration frames
    (``benchmarks/calc_timing.py``, ``docs/results.md`` §7.1).

    Args:
        model: the float ONNX model (path or bytes).
        inputs: calibration inputs ``(n, 1, 120, 160) float32`` in [0, 1]
            (:func:`calibration_inputs`).
        path: the ``.onnx`` file to write.
        overwrite: replace an existing file.
    """
    import tempfile

    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    from tubeloc.errors import DataError
    from tubeloc.fsutil import check_writable, write_bytes

    check_writable(Path(path), overwrite)
    if inputs.ndim != 4 or inputs.shape[1:] != (1, 120, 160) or len(inputs) == 0:
        raise DataError(f"calibration inputs must be (n, 1, 120, 160), got {inputs.shape}")
    proto = onnx.load_from_string(model) if isinstance(model, bytes) else onnx.load(str(model))
    input_name = proto.graph.input[0].name
    wanted = {"/conv1/Conv", "/conv2/Conv", "/conv3/Conv"}  # the exporter's node names
    convs = [n.name for n in proto.graph.node if n.op_type == "Conv" and n.name in wanted]
    if len(convs) != 3:
        raise DataError(f"not a CALC encoder export: expected conv1-3, found {convs or 'none'}")

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter([{input_name: inputs[k : k + 1]} for k in range(len(inputs))])

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self._it, None)

    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save(proto, str(src))
        quantize_static(
            str(src),
            str(dst),
            Reader(),
            quant_format=QuantFormat.QOperator,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_quantize=convs,
        )
        data = dst.read_bytes()
    return write_bytes(path, data, overwrite=overwrite)


def agreement(fp32: str | Path | bytes, int8: str | Path | bytes, inputs: np.ndarray) -> float:
    """Smallest cosine similarity between the two models' descriptors over ``inputs``."""
    import onnxruntime as ort

    outs = []
    for model in (fp32, int8):
        source = model if isinstance(model, bytes) else str(model)
        session = ort.InferenceSession(source, providers=["CPUExecutionProvider"])
        outs.append(np.asarray(session.run(None, {session.get_inputs()[0].name: inputs})[0]))
    a, b = (o / np.maximum(np.linalg.norm(o, axis=1, keepdims=True), 1e-12) for o in outs)
    return float((a * b).sum(axis=1).min())
