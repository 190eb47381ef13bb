"""conv2 channel pruning of an encoder export: a faster, *approximate* descriptor (issue 13).

Where a streamed frame's time goes (``benchmarks/calc_streaming.py``, ``docs/results.md`` §17):
conv2 (64 → 128 channels, 4 × 4 kernel, 32 × 42 outputs: 176 M multiply-adds) is about 85 % of
the network and already runs near the core's multiply-add rate, so the one-core budget can only
be met by doing less of it. A trained encoder uses its conv2 channels very unequally (the metric
objective leaves most of conv3's outputs at 0), so this module keeps the ``k`` conv2 channels
that matter most to conv3 and drops the rest from the ONNX graph:

* :func:`conv2_importance` scores channel ``c`` by the energy of its own contribution to conv3's
  pre-activations, counted only where conv3's ReLU passes (an output at 0 does not care), on
  calibration frames of the *training* side;
* :func:`prune_conv2` removes the dropped channels from ``conv2.weight`` / ``conv2.bias``, from
  the LRN's channel band (``norm2``: the submatrix of the kept channels) and from
  ``conv3.weight``. The result is exactly the encoder with the dropped channels' conv2 outputs
  set to 0 (:func:`masked_forward`, tested), at ``k / 128`` of conv2's cost; the descriptor
  keeps its 1 064 values. Its accuracy cost is measured, not assumed (results §17).

Pruned *after* training the cost is large (tubing r→night 0.692 → 0.540, results §17.1); the
training option ``prune_conv2`` (``tubeloc train descriptor --prune-conv2 K``) prunes at the
start and trains the pruned network (:func:`tubeloc.nn.train._prune_at_start`), which
recovered it (0.699, results §17.5-17.6); export then reads the kept channels from the file.

Not in the source (which runs the full CALC network); our choice for the speed target.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tubeloc.errors import ConfigError, DataError

__all__ = ["CONV2_CHANNELS", "conv2_importance", "keep_top", "masked_forward", "prune_conv2"]

CONV2_CHANNELS = 128  # deep.md §1


def _features(encoder: Any, x: Any, keep: np.ndarray | None = None) -> tuple[Any, Any]:
    """``(conv3 input, conv3 pre-activation)`` of the encoder on ``x`` (torch tensors)."""
    import torch

    h = encoder.lcn(x) if encoder.lcn is not None else x
    h = encoder.norm1(encoder.pool1(torch.relu(encoder.conv1(h))))
    a = torch.relu(encoder.conv2(h))
    if keep is not None:
        mask = torch.zeros(a.shape[1], dtype=a.dtype)
        mask[torch.from_numpy(np.asarray(keep, np.int64))] = 1.0
        a = a * mask.view(1, -1, 1, 1)
    h2 = encoder.norm2(encoder.pool2(a))
    return h2, encoder.conv3(h2)


def masked_forward(encoder: Any, inputs: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The encoder's ``(n, 1064)`` output with every conv2 channel outside ``keep`` set to 0
    after its ReLU (what :func:`prune_conv2`'s graph computes)."""
    import torch

    encoder = encoder.eval()
    with torch.inference_mode():
        _, pre = _features(encoder, torch.from_numpy(inputs), _check_keep(keep))
        return np.asarray(torch.relu(pre).flatten(1).numpy())


def conv2_importance(encoder: Any, inputs: np.ndarray) -> np.ndarray:
    """``(128,) float64``: per conv2 channel, the summed square of its contribution to conv3's
    pre-activations where conv3's output is > 0, over ``inputs`` ``(n, 1, 120, 160)`` in [0, 1].

    Ignores the LRN's coupling of neighbouring channels (its ``α / 5 = 2e-5`` weight makes it
    small); :func:`prune_conv2`'s result is checked against the full model instead.
    """
    import torch

    if inputs.ndim != 4 or inputs.shape[1:] != (1, 120, 160) or len(inputs) == 0:
        raise DataError(f"calibration inputs must be (n, 1, 120, 160), got {inputs.shape}")
    encoder = encoder.eval()
    out = np.zeros(CONV2_CHANNELS, np.float64)
    with torch.inference_mode():
        for start in range(0, len(inputs), 32):
            h2, pre = _features(encoder, torch.from_numpy(inputs[start : start + 32]))
            live = (pre > 0).to(h2.dtype)
            w3 = encoder.conv3.weight
            for c in range(h2.shape[1]):
                part = torch.nn.functional.conv2d(h2[:, c : c + 1], w3[:, c : c + 1])
                out[c] += float(((part * live) ** 2).sum())
    return out


def keep_top(importance: np.ndarray, k: int) -> np.ndarray:
    """The ``k`` most important channels, sorted by index (ties: the lower index)."""
    if not 1 <= k <= len(importance):
        raise ConfigError(f"channels to keep must be in [1, {len(importance)}], got {k}")
    order = np.argsort(-np.asarray(importance, np.float64), kind="stable")
    return np.sort(order[:k]).astype(np.int64)


def _check_keep(keep: np.ndarray) -> np.ndarray:
    keep = np.asarray(keep)
    if (
        keep.ndim != 1
        or len(keep) == 0
        or not np.issubdtype(keep.dtype, np.integer)
        or keep.min() < 0
        or keep.max() >= CONV2_CHANNELS
        or len(np.unique(keep)) != len(keep)
    ):
        raise ConfigError(
            f"keep must be distinct conv2 channel indices in [0, {CONV2_CHANNELS}), got {keep!r}"
        )
    return np.sort(keep).astype(np.int64)


def prune_conv2(model: str | Path | bytes, keep: np.ndarray) -> bytes:
    """The ONNX encoder export ``model`` with only conv2 channels ``keep``; serialized bytes.

    Raises:
        ConfigError: ``keep`` is not a set of channel indices.
        DataError: ``model`` is not a float CALC encoder export (conv2 / norm2 / conv3 not found
            with the shapes of ``deep.md`` §1).
    """
    import onnx
    from onnx import numpy_helper

    keep = _check_keep(keep)
    proto = onnx.load_from_string(model) if isinstance(model, bytes) else onnx.load(str(model))
    graph = proto.graph
    inits = {t.name: t for t in graph.initializer}
    names = ("conv2.weight", "conv2.bias", "conv3.weight")
    if any(n not in inits for n in names):
        raise DataError("not a float CALC encoder export: conv2 / conv3 weights not found")
    arrays = {n: numpy_helper.to_array(inits[n]) for n in names}
    if arrays["conv2.weight"].shape[0] != CONV2_CHANNELS or arrays["conv3.weight"].shape[1] != (
        CONV2_CHANNELS
    ):
        raise DataError(
            f"not a full CALC encoder export: conv2 has {arrays['conv2.weight'].shape[0]} "
            f"channels, expected {CONV2_CHANNELS}"
        )
    new = {
        "conv2.weight": arrays["conv2.weight"][keep],
        "conv2.bias": arrays["conv2.bias"][keep],
        "conv3.weight": arrays["conv3.weight"][:, keep],
    }
    for name, value in new.items():
        inits[name].CopyFrom(numpy_helper.from_array(np.ascontiguousarray(value), name))
    band = _norm2_band(graph)
    band_value = numpy_helper.to_array(band).copy()
    band.CopyFrom(
        numpy_helper.from_array(np.ascontiguousarray(band_value[keep][:, keep]), band.name)
    )
    return bytes(proto.SerializeToString())


def _norm2_band(graph: Any) -> Any:
    """The ``(128, 128, 1, 1)`` band tensor of the second LRN (a Constant or an initializer)."""
    conv = [n for n in graph.node if n.op_type == "Conv" and n.name.startswith("/norm2/")]
    if len(conv) != 1:
        raise DataError("not a CALC encoder export: the second LRN's band convolution not found")
    weight = conv[0].input[1]
    for node in graph.node:
        if node.op_type == "Constant" and node.output[0] == weight:
            for attr in node.attribute:
                if attr.name == "value" and list(attr.t.dims) == [CONV2_CHANNELS] * 2 + [1, 1]:
                    attr.t.name = weight
                    return attr.t
    for init in graph.initializer:
        if init.name == weight and list(init.dims) == [CONV2_CHANNELS] * 2 + [1, 1]:
            return init
    raise DataError("not a CALC encoder export: the second LRN's band has an unexpected shape")
