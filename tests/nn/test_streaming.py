"""The one-core streaming graph (tubeloc.nn.streaming): the same function, faster parts."""

from __future__ import annotations

import logging

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from tubeloc.nn.calc import CalcEncoder, InputLCN
from tubeloc.nn.export import onnx_bytes
from tubeloc.nn.streaming import lcn_images, rewrite_pow, streaming_model, strip_input_lcn


def _inputs(n: int = 3) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(4)
    out = np.empty((n, 1, 120, 160), np.float32)
    for k in range(n):
        noise = rng.integers(0, 256, (120, 160), dtype=np.uint8)
        out[k, 0] = cv2.GaussianBlur(noise, (5, 5), 1.5).astype(np.float32) / 255.0
    out[0, 0, :, :40] *= 0.05  # a dark region, where the eps floor matters
    return out


def _run(model: bytes, x: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    return np.asarray(session.run(None, {"image": x})[0])


def test_opencv_lcn_equals_the_networks_lcn() -> None:
    x = _inputs()
    with torch.inference_mode():
        want = InputLCN()(torch.from_numpy(x)).numpy()
    got = lcn_images(x.copy())
    assert np.abs(got - want).max() < 2e-5
    assert got.min() >= 0.0 and got.max() <= 1.0 and np.ptp(got) > 0.5


@pytest.mark.parametrize("input_norm", ["lcn", "none"])
def test_streaming_graph_gives_the_same_descriptors(input_norm: str) -> None:
    torch.manual_seed(6)
    model = onnx_bytes(CalcEncoder(input_norm))
    made = streaming_model(model)
    assert made is not None
    data, outside = made
    assert outside == (input_norm == "lcn")
    ops = [n.op_type for n in onnx.load_from_string(data).graph.node]
    assert "Pow" not in ops and ops.count("Sqrt") >= 4  # both LRNs rewritten
    x = _inputs()
    want = _run(model, x)
    got = _run(data, lcn_images(x.copy()) if outside else x)
    assert np.abs(got - want).max() <= 1e-4 * np.abs(want).max()


def test_int8_export_keeps_its_input_quantization_when_the_lcn_is_cut(tmp_path) -> None:
    from tubeloc.nn.export import quantize_int8

    torch.manual_seed(7)
    fp32 = onnx_bytes(CalcEncoder("lcn"))
    path = quantize_int8(fp32, _inputs(4), tmp_path / "int8.onnx")
    made = streaming_model(path)
    assert made is not None and made[1]
    nodes = onnx.load_from_string(made[0]).graph.node
    first = [n for n in nodes if "image" in n.input]
    assert [n.op_type for n in first] == ["QuantizeLinear"]
    x = _inputs()
    want = _run(path.read_bytes(), x)
    got = _run(made[0], lcn_images(x.copy()))
    unit = [a / np.linalg.norm(a, axis=1, keepdims=True) for a in (want, got)]
    assert (unit[0] * unit[1]).sum(axis=1).min() > 0.999


def test_rewrites_leave_other_graphs_alone() -> None:
    from onnx import TensorProto, helper

    # Pow with another exponent, and a non-LCN node reading the input: nothing is touched
    exponent = helper.make_tensor("e", TensorProto.FLOAT, [], [2.0])
    graph = helper.make_graph(
        [
            helper.make_node("Relu", ["image"], ["/lcn/r"], name="/lcn/Relu"),
            helper.make_node("Add", ["image", "/lcn/r"], ["a"], name="/Add"),
            helper.make_node("Pow", ["a", "e"], ["descriptor"], name="/Pow"),
        ],
        "g",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 4])],
        [helper.make_tensor_value_info("descriptor", TensorProto.FLOAT, [1, 4])],
        [exponent],
    )
    model = helper.make_model(graph)
    assert rewrite_pow(model) == 0
    assert not strip_input_lcn(model)
    assert [n.op_type for n in model.graph.node] == ["Relu", "Add", "Pow"]


def test_plugin_uses_the_streaming_graph_and_falls_back_when_it_disagrees(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from tubeloc.describe import DESCRIPTORS

    rng = np.random.default_rng(8)
    frames = [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(3)]
    plain = DESCRIPTORS.create("calc_random", fast_graph=False).describe_batch(frames)
    fast = DESCRIPTORS.create("calc_random").describe_batch(frames)
    assert np.abs(fast - plain).max() < 1e-5
    one = DESCRIPTORS.create("calc_random")
    assert np.abs(one.describe(frames[1]) - plain[1]).max() < 1e-5  # streaming = batch

    # a rewrite that drops the LCN without saying so is caught on load: the file is used
    import tubeloc.nn.streaming as streaming

    original = streaming.streaming_model
    monkeypatch.setattr(streaming, "streaming_model", lambda m: (original(m)[0], False))
    with caplog.at_level(logging.WARNING, logger="tubeloc.describe.calc"):
        kept = DESCRIPTORS.create("calc_random").describe_batch(frames)
    assert "disagrees" in caplog.text
    assert np.abs(kept - plain).max() < 1e-6
