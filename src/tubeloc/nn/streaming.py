"""A faster one-core inference graph of an encoder export, the same function (issue 13).

Profiled on one thread (ONNX Runtime 1.32, AVX2, ``docs/results.md`` §17): conv2 takes about
60 % of a streamed frame and runs near the core's peak multiply-add rate, but two cheap parts
of the graph cost far more than their arithmetic:

* the LRN power ``d ** 0.75`` (ONNX ``Pow`` with a fractional exponent: a scalar ``pow`` per
  value) — rewritten as ``sqrt(d) · sqrt(sqrt(d))``, two vectorized ``Sqrt`` and a ``Mul``
  (:func:`rewrite_pow`);
* the input LCN (:class:`tubeloc.nn.calc.InputLCN`): two 49-tap depthwise convolutions, which
  ONNX Runtime runs as generic grouped convolutions — cut from the graph
  (:func:`strip_input_lcn`) and computed before it by OpenCV's separable filter
  (:func:`lcn_images`: the same Gaussian kernel, the same mirrored border).

Both leave the function unchanged up to float rounding; :func:`streaming_model` returns the
rewritten graph and whether the LCN now runs outside it. The plug-in checks the result against
the original graph once, on seeded inputs, and keeps the original when they disagree
(:class:`tubeloc.describe.calc.CalcDescriptor`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["lcn_images", "rewrite_pow", "streaming_model", "strip_input_lcn"]

LCN_PREFIX = "/lcn/"  # the torch exporter's scope of CalcEncoder.lcn


def _gaussian(sigma: float) -> np.ndarray:
    """InputLCN's kernel: ``2 · ceil(3σ) + 1`` taps, normalized in float64, then float32."""
    radius = math.ceil(3.0 * sigma)
    t = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (t / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def lcn_images(
    x: np.ndarray, sigma: float = 8.0, eps: float = 1e-3, gain: float = 0.2
) -> np.ndarray:
    """:class:`tubeloc.nn.calc.InputLCN` in OpenCV, in place on ``(n, 1, h, w) float32``.

    ``y = clip(0.5 + gain · (x − m) / sqrt(v + eps), 0, 1)``, ``m``/``v`` the Gaussian local
    mean/variance (``BORDER_REFLECT_101``, what torch's ``reflect`` padding is). Returns ``x``.
    """
    import cv2

    g = _gaussian(sigma)
    for k in range(len(x)):
        image = x[k, 0]
        mean = cv2.sepFilter2D(image, cv2.CV_32F, g, g, borderType=cv2.BORDER_REFLECT_101)
        sq = cv2.sepFilter2D(image * image, cv2.CV_32F, g, g, borderType=cv2.BORDER_REFLECT_101)
        var = np.maximum(sq - mean * mean, np.float32(0.0))
        var += np.float32(eps)
        np.sqrt(var, out=var)
        image -= mean
        image /= var
        image *= np.float32(gain)
        image += np.float32(0.5)
        np.clip(image, 0.0, 1.0, out=image)
    return x


def _constant_value(graph: Any, name: str) -> np.ndarray | None:
    """The value of tensor ``name`` when it is an initializer or a ``Constant`` node's output."""
    from onnx import numpy_helper

    for init in graph.initializer:
        if init.name == name:
            return np.asarray(numpy_helper.to_array(init))
    for node in graph.node:
        if node.op_type == "Constant" and node.output[0] == name:
            for attr in node.attribute:
                if attr.name == "value":
                    return np.asarray(numpy_helper.to_array(attr.t))
    return None


def rewrite_pow(model: Any) -> int:
    """Replace every ``Pow(d, 0.75)`` by ``Sqrt(d) · Sqrt(Sqrt(d))`` in place; returns how many."""
    from onnx import helper

    graph = model.graph
    nodes = list(graph.node)
    done = 0
    out_nodes = []
    for node in nodes:
        value = _constant_value(graph, node.input[1]) if node.op_type == "Pow" else None
        if value is None or value.size != 1 or float(value.reshape(-1)[0]) != 0.75:
            out_nodes.append(node)
            continue
        base, result = node.input[0], node.output[0]
        s, q = f"{result}__sqrt", f"{result}__sqrt2"
        out_nodes += [
            helper.make_node("Sqrt", [base], [s], name=f"{node.name}__sqrt"),
            helper.make_node("Sqrt", [s], [q], name=f"{node.name}__sqrt2"),
            helper.make_node("Mul", [s, q], [result], name=f"{node.name}__mul"),
        ]
        done += 1
    del graph.node[:]
    graph.node.extend(out_nodes)
    return done


def strip_input_lcn(model: Any) -> bool:
    """Cut the input LCN (the exporter's ``/lcn/`` nodes) out of the graph, in place.

    The nodes that read the LCN's output (conv1, or an int8 export's ``QuantizeLinear`` before
    it) read the graph input instead. Done only when the
    graph has one input, only ``/lcn/`` nodes read it and the LCN has exactly one output read
    elsewhere; returns whether it was cut.
    """
    graph = model.graph
    if len(graph.input) != 1:
        return False
    image = graph.input[0].name
    # an int8 export quantizes the LCN's output in a node of the LCN's scope: that one stays
    is_lcn = [n.name.startswith(LCN_PREFIX) and n.op_type != "QuantizeLinear" for n in graph.node]
    lcn = [n for n, inside in zip(graph.node, is_lcn, strict=True) if inside]
    rest = [n for n, inside in zip(graph.node, is_lcn, strict=True) if not inside]
    if not lcn or any(image in n.input for n in rest):
        return False
    produced = {t for n in lcn for t in n.output}
    crossing = {t for n in rest for t in n.input if t in produced}
    if len(crossing) != 1 or any(o.name in produced for o in graph.output):
        return False
    (cut,) = crossing
    for node in rest:
        for i, name in enumerate(node.input):
            if name == cut:
                node.input[i] = image
    del graph.node[:]
    graph.node.extend(rest)
    return True


def streaming_model(model: str | Path | bytes) -> tuple[bytes, bool] | None:
    """The one-core streaming graph of an encoder export (module docstring).

    Returns:
        ``(serialized model, lcn_outside)``: with ``lcn_outside`` the caller applies
        :func:`lcn_images` to the [0, 1] input first; ``None`` for a model whose weights live
        in external files (left as it is).
    """
    import onnx

    if isinstance(model, bytes):
        proto = onnx.load_from_string(model)
    else:
        proto = onnx.load(str(model), load_external_data=False)
    if any(t.data_location == onnx.TensorProto.EXTERNAL for t in proto.graph.initializer):
        return None
    rewrite_pow(proto)
    outside = strip_input_lcn(proto)
    return proto.SerializeToString(), outside
